"""Training of residual agents with Stable-Baselines3 (``DESIGN.md`` §10–11).

A run folder holds everything needed to trust and repeat it::

    DIR/config.yaml        resolved hyperparameters (the YAML file plus overrides)
    DIR/args.json          the command-line arguments
    DIR/command.txt        the exact command
    DIR/model.zip          the final model
    DIR/best_model.zip     the best model on held-out *train* seeds (never the test split)
    DIR/best.json          its validation score and step
    DIR/checkpoints/       periodic checkpoints (and replay buffers), for --resume
    DIR/tb/                TensorBoard logs
    DIR/profile.json       wall time split between simulation and learning

Training draws episodes from the train split (including the seeded random-gust
generator); model selection runs the deterministic policy through the shared evaluator
on the train scenarios with validation seeds disjoint from the training and test seeds.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import sys
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from agents.residual import (
    ALGORITHMS,
    ResidualPolicy,
    ResidualVecEnv,
    algorithm_class,
    zero_last_layer,
)
from cable_env.bench.evaluation import rollout
from cable_env.bench.reporting import git_sha, write_atomic
from cable_env.params import PlantParams, TaskParams
from cable_env.scenarios import scenario_names

__all__ = ["TrainArgs", "load_config", "train"]

# Keys of a config file that are ours; everything under "hyperparameters" goes to SB3.
CONFIG_KEYS = {
    "algo",
    "n_envs",
    "residual_scale",
    "task",
    "hyperparameters",
    "policy_kwargs",
    "initial_log_std",
    "eval_freq",
    "eval_seeds",
    "eval_scenarios",
    "checkpoint_freq",
    "torch_threads",
}


@dataclass
class TrainArgs:
    """What ``train.py`` passes in."""

    algo: str  # sac | td3 | ppo
    timesteps: int  # total environment steps (all robots together)
    seed: int
    out: Path  # run folder
    resume: bool = False  # continue from the last checkpoint in ``out``
    config: Path | None = None  # YAML file; default agents/configs/<algo>.yaml
    progress: bool = True


def load_config(algo: str, path: Path | None = None) -> dict[str, Any]:
    """Read and check a hyperparameter file (safe YAML loader, unknown keys are errors)."""
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algo!r}; use one of {', '.join(ALGORITHMS)}")
    if path is None:
        text = (resources.files("agents") / "configs" / f"{algo}.yaml").read_text("utf-8")
        where = f"agents/configs/{algo}.yaml"
    else:
        try:
            text = Path(path).read_text("utf-8")
        except OSError as exc:
            raise ValueError(f"{path}: cannot read config ({exc.strerror})") from None
        where = str(path)
    try:
        cfg = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"{where}: invalid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(cfg, dict):
        raise ValueError(f"{where}: expected a mapping of settings")
    unknown = set(cfg) - CONFIG_KEYS
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {sorted(unknown)}")
    if cfg.get("algo", algo) != algo:
        raise ValueError(f"{where}: written for {cfg['algo']!r}, not {algo!r}")
    cfg["algo"] = algo
    TaskParams(**cfg.get("task", {}))  # type-checks the task block
    return cfg


def _latest_checkpoint(folder: Path) -> tuple[Path, int] | None:
    best = None
    for p in folder.glob("ckpt_*_steps.zip"):
        m = re.fullmatch(r"ckpt_(\d+)_steps\.zip", p.name)
        if m and (best is None or int(m.group(1)) > best[1]):
            best = (p, int(m.group(1)))
    return best


def validate(model: Any, cfg: dict[str, Any], params: PlantParams, dt: float) -> float:
    """Mean RMSE (m) of the deterministic policy on the train scenarios, validation seeds."""
    policy = ResidualPolicy(model, params, dt, cfg["residual_scale"])
    scores = []
    for scenario in cfg.get("eval_scenarios") or scenario_names("train"):
        if scenario not in scenario_names("train"):
            raise ValueError(f"validation scenario {scenario!r} is not in the train split")
        result = rollout(policy, scenario, cfg["eval_seeds"])
        scores.extend(2.0 if m["failure_rate"] else m["rmse_m"] for m in result.metrics)
    return float(np.mean(scores))


def train(args: TrainArgs) -> Path:
    """Train (or resume) a residual agent; returns the run folder."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecMonitor

    if args.timesteps <= 0:
        raise ValueError(f"--timesteps must be positive, got {args.timesteps}")
    out = Path(args.out)
    ckpt_dir = out / "checkpoints"
    if args.resume:
        if not (out / "config.yaml").is_file():
            raise ValueError(f"--resume: no run to continue in {out} (config.yaml missing)")
        cfg = yaml.safe_load((out / "config.yaml").read_text("utf-8"))
        if cfg["algo"] != args.algo:
            raise ValueError(f"--resume: {out} was trained with {cfg['algo']}, not {args.algo}")
        latest = _latest_checkpoint(ckpt_dir)
        if latest is None:
            raise ValueError(f"--resume: no checkpoint in {ckpt_dir}")
    else:
        if (out / "model.zip").exists() or _latest_checkpoint(ckpt_dir) is not None:
            raise ValueError(f"{out} already holds a run; use --resume or another --out")
        cfg = load_config(args.algo, args.config)
        cfg.setdefault("n_envs", 16)
        cfg.setdefault("residual_scale", 20.0)
        cfg.setdefault("eval_freq", 50_000)
        cfg.setdefault("eval_seeds", [10_000, 10_001])
        cfg.setdefault("checkpoint_freq", 100_000)
        cfg.setdefault("torch_threads", 2)
        cfg.setdefault("initial_log_std", -1.5)
        out.mkdir(parents=True, exist_ok=True)
        write_atomic(out / "config.yaml", yaml.safe_dump(cfg, sort_keys=False))
    command = " ".join(shlex.quote(a) for a in [os.path.basename(sys.executable), *sys.argv])
    run_args = {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}
    log_name = "args.json" if not args.resume else f"args_resume_{int(time.time())}.json"
    write_atomic(out / log_name, json.dumps({**run_args, "git_sha": git_sha()}, indent=2) + "\n")
    with open(out / "command.txt", "a", encoding="utf-8") as f:
        f.write(command + "\n")

    torch.set_num_threads(int(cfg["torch_threads"]))
    # A resumed run continues with fresh episodes and noise, not a replay of its start.
    seed = args.seed + (latest[1] if args.resume else 0)
    set_random_seed(seed)
    task = TaskParams(**cfg.get("task", {}))
    env = ResidualVecEnv(int(cfg["n_envs"]), "train", cfg["residual_scale"], task)
    env.seed(seed)
    venv = VecMonitor(env)
    cls = algorithm_class(args.algo)
    if args.resume:
        path, _ = latest
        model = cls.load(path, env=venv, device="cpu", tensorboard_log=str(out / "tb"))
        buffer = path.with_name(path.stem + "_replay_buffer.pkl")
        if buffer.exists() and hasattr(model, "load_replay_buffer"):
            model.load_replay_buffer(buffer)
    else:
        hyper = dict(cfg.get("hyperparameters", {}))
        if args.algo == "td3" and "action_noise_std" in hyper:
            std = float(hyper.pop("action_noise_std"))
            hyper["action_noise"] = NormalActionNoise(np.zeros(3), std * np.ones(3))
        model = cls(
            "MlpPolicy",
            venv,
            seed=args.seed,
            device="cpu",
            verbose=0,
            tensorboard_log=str(out / "tb"),
            policy_kwargs=cfg.get("policy_kwargs"),
            **hyper,
        )
        zero_last_layer(model, cfg["initial_log_std"])
        model.residual_config = {"residual_scale": cfg["residual_scale"], "base": "msmc"}
    params, dt = env.venv.nominal_params, env.venv.dt
    best_file = out / "best.json"
    best = json.loads(best_file.read_text()) if best_file.exists() else {"rmse_m": None}

    class Periodic(BaseCallback):
        """Validation on held-out train seeds, checkpoints and a progress bar."""

        def __init__(self) -> None:
            super().__init__()
            self.next_eval = model.num_timesteps + cfg["eval_freq"]
            self.next_ckpt = model.num_timesteps + cfg["checkpoint_freq"]
            self.bar = None
            self.eval_time = 0.0

        def _on_training_start(self) -> None:
            if args.progress:
                from tqdm import tqdm

                self.bar = tqdm(
                    total=args.timesteps,
                    initial=model.num_timesteps,
                    unit="step",
                    desc=f"{args.algo}",
                    file=sys.stderr,
                    disable=None,
                )

        def _on_step(self) -> bool:
            n = self.model.num_timesteps
            if self.bar is not None:
                self.bar.update(n - self.bar.n)
            if n >= self.next_eval:
                self.next_eval += cfg["eval_freq"]
                t0 = time.perf_counter()
                score = validate(self.model, cfg, params, dt)
                self.eval_time += time.perf_counter() - t0
                self.logger.record("eval/train_seeds_rmse_m", score)
                if best["rmse_m"] is None or score < best["rmse_m"]:
                    best.update(rmse_m=score, step=n)
                    self.model.save(out / "best_model.zip")
                    write_atomic(best_file, json.dumps(best, indent=2) + "\n")
            if n >= self.next_ckpt:
                self.next_ckpt += cfg["checkpoint_freq"]
                self._checkpoint(n)
            return True

        def _checkpoint(self, n: int) -> None:
            ckpt_dir.mkdir(parents=True, exist_ok=True)
            self.model.save(ckpt_dir / f"ckpt_{n}_steps.zip")
            if hasattr(self.model, "save_replay_buffer"):
                self.model.save_replay_buffer(ckpt_dir / f"ckpt_{n}_steps_replay_buffer.pkl")

        def _on_training_end(self) -> None:
            if self.bar is not None:
                self.bar.close()

    callback = Periodic()
    remaining = args.timesteps - model.num_timesteps
    t0 = time.perf_counter()
    if remaining > 0:
        model.learn(
            total_timesteps=remaining,
            callback=callback,
            reset_num_timesteps=not args.resume,
            tb_log_name="run",
        )
    wall = time.perf_counter() - t0
    callback._checkpoint(model.num_timesteps)
    model.save(out / "model.zip")
    if best["rmse_m"] is None:  # no validation happened yet: the final model is the best
        score = validate(model, cfg, params, dt)
        best.update(rmse_m=score, step=model.num_timesteps)
        model.save(out / "best_model.zip")
        write_atomic(best_file, json.dumps(best, indent=2) + "\n")
    profile = {
        "timesteps": model.num_timesteps,
        "wall_s": round(wall, 2),
        "simulation_s": round(env.env_time, 2),
        "validation_s": round(callback.eval_time, 2),
        "simulation_fraction": round(env.env_time / wall, 4) if wall > 0 else None,
    }
    write_atomic(out / "profile.json", json.dumps(profile, indent=2) + "\n")
    env.close()
    return out
