"""A student distilled from a privileged teacher (RMA-style, Kumar et al. 2021; DAgger).

The teacher is a residual PPO agent trained with ``privileged: teacher``
(:mod:`agents.privileged`): its actor reads the true wind force and plant state. The
student is an ordinary residual PPO policy on the same residual task: it reads the
agent's observation only, whose history of tracking error and observer estimate is what
it can infer the wind from. Distillation is DAgger (Ross et al. 2011): the student drives
the training env (the teacher drives the first round), every state visited is labelled
with the teacher's deterministic action, and the student's mean action is regressed on
the growing set of labels by mean squared error. The student starts as the base law (its
last layer zero), and after every round it is validated exactly as ``train.py``
validates (:func:`agents.training.validate`); the best round is kept.

A distillation folder (``--out``) holds::

    DIR/command.txt       the exact command
    DIR/student.zip       the best student so far (a residual PPO model, not privileged)
    DIR/best.json         its validation score and round
    DIR/history.json      every round's validation, and the wall time

Each file is written atomically: a Ctrl-C or a crash leaves the best student so far.
"""

from __future__ import annotations

import json
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from agents.kinds import INFO_KEY, saved_agent
from agents.privileged import PrivilegedVecEnv, widened
from agents.residual import ResidualVecEnv, load_sb3_model, zero_last_layer
from agents.residual_env import residual_action_space
from agents.runs import save_model
from agents.training import (
    msmc_reference,
    residual_config,
    task_params,
    train_scenarios,
    validate,
)
from cable_env.bench.provenance import git_sha
from cable_env.bench.reporting import write_atomic
from cable_env.inputs import FolderLock, read_text

__all__ = ["DistillArgs", "distill"]


@dataclass
class DistillArgs:
    """What ``scripts/distill.py`` passes in."""

    teacher: Path  # the teacher run's folder (its config.yaml and best_model.zip)
    out: Path
    rounds: int = 30  # DAgger rounds
    steps_per_round: int = 256  # vector steps of n_envs robots per round
    epochs: int = 4  # passes over the labels after each round
    batch_size: int = 4096
    learning_rate: float = 1e-3
    max_labels: int = 2_000_000  # the oldest labels are dropped beyond this many
    seed: int = 0
    validate_every: int = 3  # rounds between validations (and the last round)

    def check(self) -> None:
        for name in ("rounds", "steps_per_round", "epochs", "batch_size", "max_labels",
                     "validate_every"):  # fmt: skip
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                flag = "--" + name.replace("_", "-")
                raise ValueError(f"{flag} must be a positive integer, got {value!r}")
        if not self.learning_rate > 0:
            raise ValueError(f"--learning-rate must be positive, got {self.learning_rate!r}")


def _mean_action(policy: Any, obs: Any) -> Any:
    """The Gaussian's mean of an SB3 ``ActorCriticPolicy`` for a tensor of observations."""
    features = policy.extract_features(obs)
    if isinstance(features, tuple):
        features = features[0]
    return policy.action_net(policy.mlp_extractor.forward_actor(features))


def _teacher(folder: Path) -> tuple[dict[str, Any], Any, Path]:
    """The teacher run's config and model (its best), checked to be a PPO teacher."""
    path = folder / "config.yaml"
    try:
        cfg = yaml.safe_load(read_text(path, "teacher config", 2**20))
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: invalid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(cfg, dict) or cfg.get("privileged") != "teacher" or cfg.get("algo") != "ppo":
        raise ValueError(f"{path}: not the run of a PPO teacher (privileged: teacher)")
    model_path = folder / "best_model.zip"
    if not model_path.is_file():
        raise ValueError(f"{model_path}: the teacher run has no best model")
    shaping = residual_config(cfg, str(path))
    model = load_sb3_model(
        model_path, "ppo", widened(shaping.observation_space()), residual_action_space()
    )
    return cfg, model, model_path


def distill(args: DistillArgs) -> Path:
    """Distil the teacher of ``args.teacher`` into a student; returns ``args.out``."""
    import torch
    from stable_baselines3 import PPO

    args.check()
    cfg, teacher, teacher_path = _teacher(Path(args.teacher))
    student_cfg = {k: v for k, v in cfg.items() if k != "privileged"}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with FolderLock(out, "distillation"):
        command = " ".join(shlex.quote(a) for a in ["python", *sys.argv])
        write_atomic(out / "command.txt", command + "\n")
        torch.manual_seed(args.seed)
        torch.set_num_threads(int(cfg.get("torch_threads", 1)))
        shaping = residual_config(student_cfg)
        plain = ResidualVecEnv(
            int(cfg["n_envs"]), train_scenarios(cfg), shaping.scale, task_params(cfg), shaping
        )
        env = PrivilegedVecEnv(plain.venv)
        env.seed(args.seed)
        n = env.actor_inputs
        student = PPO(
            "MlpPolicy", plain, seed=args.seed, device="cpu", verbose=0,
            policy_kwargs=cfg.get("policy_kwargs"),
        )  # fmt: skip
        zero_last_layer(student)
        student.residual_config = {
            "residual_scale": shaping.scale,
            "base": shaping.base,
            "residual": {**teacher.residual_config["residual"]},
        }
        teacher_info = saved_agent(teacher_path)
        setattr(
            student,
            INFO_KEY,
            {
                "agent": "residual",
                "algo": "ppo",
                "env": teacher_info.get("env", "CableRobotResidual-v0"),
                "seed": args.seed,
                "commands": [*teacher_info.get("commands", []), command],
                "git_sha": git_sha(),
                "distilled_from": str(teacher_path),
            },
        )
        params, dt = plain.venv.nominal_params, plain.venv.dt
        reference = msmc_reference(student_cfg, params, dt)
        actor = [*student.policy.mlp_extractor.policy_net.parameters(),
                 *student.policy.action_net.parameters()]  # fmt: skip
        optimiser = torch.optim.Adam(actor, lr=args.learning_rate)
        rng = np.random.default_rng(args.seed)
        inputs, labels = [], []
        best: dict[str, Any] = {}
        history: list[dict[str, Any]] = []
        t0 = time.perf_counter()
        obs = env.reset()
        for round_ in range(1, args.rounds + 1):
            for _ in range(args.steps_per_round):
                with torch.no_grad():
                    target = _mean_action(teacher.policy, torch.as_tensor(obs)).clamp(-1, 1)
                    if round_ == 1:  # the teacher drives first, as DAgger's beta = 1
                        act = target
                    else:
                        act = _mean_action(student.policy, torch.as_tensor(obs[:, :n]))
                inputs.append(obs[:, :n].copy())
                labels.append(target.numpy())
                env.step_async(act.clamp(-1, 1).numpy())
                obs, _, _, _ = env.step_wait()
            x = np.concatenate(inputs)[-args.max_labels :]
            y = np.concatenate(labels)[-args.max_labels :]
            inputs, labels = [x], [y]
            xt, yt = torch.as_tensor(x), torch.as_tensor(y)
            loss_sum, batches = 0.0, 0
            for _ in range(args.epochs):
                order = torch.as_tensor(rng.permutation(len(x)))
                for i in range(0, len(x), args.batch_size):
                    idx = order[i : i + args.batch_size]
                    loss = ((_mean_action(student.policy, xt[idx]) - yt[idx]) ** 2).mean()
                    optimiser.zero_grad()
                    loss.backward()
                    optimiser.step()
                    loss_sum, batches = loss_sum + float(loss.detach()), batches + 1
            entry: dict[str, Any] = {"round": round_, "labels": len(x), "loss": loss_sum / batches}
            if round_ % args.validate_every == 0 or round_ == args.rounds:
                result = validate(student, student_cfg, params, dt, reference)
                entry.update(result)
                if not best or result["score"] < best["score"]:
                    best = {**result, "round": round_}
                    save_model(student, out / "student.zip")
                    write_atomic(out / "best.json", json.dumps(best, indent=2) + "\n")
            entry["wall_s"] = round(time.perf_counter() - t0, 1)
            history.append(entry)
            write_atomic(out / "history.json", json.dumps(history, indent=2) + "\n")
            print(json.dumps(entry), flush=True)
        env.close()
    return out
