"""Training of residual and from-scratch agents with Stable-Baselines3 (``docs/design.md``
§10–11).

``TrainArgs.agent`` (``train.py --agent``) picks the task: ``residual`` (default), a force
residual on a base law in ``CableRobotResidual-v0`` (:mod:`agents.residual_env`), or
``scratch``, the plain SB3 policy on ``CableRobot-v0`` itself (:mod:`agents.scratch`).
Both run through the same machinery below: config checks, the run folder, validation
and model selection, checkpoints and ``--resume``; only the env, the evaluation policy
and the residual's start at zero differ. Every model saved carries what it is and the
exact commands that trained it (:mod:`agents.kinds`).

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

Validation and checkpoints are SB3 callbacks (:class:`ValidationCallback`, an
``EvalCallback``; :class:`RunCheckpointCallback`, a ``CheckpointCallback``), run every
``eval_freq`` and ``checkpoint_freq`` steps rounded up to whole vector steps of
``n_envs`` robots, as SB3 counts its callback calls.

A folder belongs to one run and one process at a time, settings are checked before it is
touched, every file is written atomically, Ctrl-C leaves a checkpoint, and nothing a run
reads back is unpickled (see :mod:`agents.runs`).
"""

from __future__ import annotations

import io
import json
import os
import shlex
import sys
import time
from dataclasses import asdict, dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback

from agents import runs
from agents.kinds import AGENTS, ALGORITHMS, ENV_IDS, INFO_KEY
from agents.model_files import first_line
from agents.privileged import AsymmetricPolicy, PrivilegedVecEnv, privileged_mode, widened
from agents.residual import (
    RESIDUAL_SCALE,
    ResidualPolicy,
    ResidualVecEnv,
    algorithm_class,
    zero_last_layer,
)
from agents.residual_env import LEGACY_CONFIG, ResidualConfig, make_base
from agents.sb3_env import NativeVecEnv
from agents.sb3_settings import sb3_kwargs
from agents.smoothness import CapsConfig, install_caps
from cable_env.bench.evaluation import rollout
from cable_env.bench.files import write_together
from cable_env.bench.provenance import git_sha
from cable_env.bench.reporting import write_atomic
from cable_env.bench.running import FAILED_RMSE
from cable_env.inputs import FolderLock, read_text
from cable_env.scenarios import scenario_names
from cable_env.sim.params import PlantParams
from cable_env.task.reward import TaskParams

__all__ = [
    "ProgressCallback",
    "RunCheckpointCallback",
    "TrainArgs",
    "ValidationCallback",
    "check_fields",
    "checked_run_config",
    "load_config",
    "parse_config",
    "train",
]

# Keys of a config file that are ours; everything under "hyperparameters" goes to SB3.
CONFIG_KEYS = {
    "algo",
    "agent",
    "start_at_hover",
    "n_envs",
    "residual_scale",
    "residual",
    "caps",
    "privileged",
    "selection_tv_ratio",
    "train_scenarios",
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
CONFIG_LIMIT = 2**20  # bytes of a config file: they are about 2 kB
# Settings of the residual task alone: a from-scratch config that sets one is refused,
# and the other way round.
RESIDUAL_ONLY = ("residual_scale", "residual", "privileged")
SCRATCH_ONLY = ("start_at_hover",)


@dataclass
class TrainArgs:
    """What ``train.py`` passes in."""

    algo: str  # sac | td3 | ppo
    timesteps: int  # total environment steps (all robots together)
    seed: int
    out: Path  # run folder
    resume: bool = False  # continue from the last checkpoint in ``out``
    config: Path | None = None  # YAML file; default agents/configs/[scratch_]<algo>.yaml
    progress: bool = True
    overwrite: bool = False  # a fresh run may delete another run's files in ``out``
    agent: str = "residual"  # residual (on a base law) | scratch (CableRobot-v0 itself)


def default_config_name(algo: str, agent: str = "residual") -> str:
    """The shipped config of ``agent`` and ``algo``: ``agents/configs/[scratch_]<algo>.yaml``."""
    return f"{algo}.yaml" if agent == "residual" else f"{agent}_{algo}.yaml"


def check_agent(agent: str) -> str:
    """``agent`` if it is a kind of agent ``train.py`` trains."""
    if agent not in AGENTS:
        raise ValueError(f"unknown agent {agent!r}; use one of {', '.join(AGENTS)}")
    return agent


def load_config(algo: str, path: Path | None = None, agent: str = "residual") -> dict[str, Any]:
    """Read and check a hyperparameter file (safe YAML loader, unknown keys are errors).

    ``path`` None reads the shipped config of ``agent`` and ``algo``
    (:func:`default_config_name`). The file is read with a size cap; an empty path, a
    folder, a FIFO or a device is refused (:func:`cable_env.inputs.read_text`).
    """
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algo!r}; use one of {', '.join(ALGORITHMS)}")
    check_agent(agent)
    if path is None:
        name = default_config_name(algo, agent)
        shipped = resources.files("agents") / "configs" / name
        if not shipped.is_file():
            raise ValueError(
                f"no shipped config for a {agent} {algo} agent (agents/configs/{name}); "
                "give one with --config"
            )
        return parse_config(shipped.read_text("utf-8"), algo, f"agents/configs/{name}", agent)
    return parse_config(read_text(path, "config file", CONFIG_LIMIT), algo, str(path), agent)


def parse_config(text: str, algo: str, where: str, agent: str | None = None) -> dict[str, Any]:
    """The checked settings of a config's YAML ``text``; errors name ``where``."""
    try:
        cfg = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"{where}: invalid YAML ({str(exc).splitlines()[0]})") from None
    return check_fields(cfg, algo, where, agent)


def check_fields(cfg: Any, algo: str, where: str, agent: str | None = None) -> dict[str, Any]:
    """``cfg`` if it is a config mapping of known fields, each block of which checks.

    ``agent`` (``train.py --agent``) must be the config's own ``agent`` (default
    ``residual``) when given. (The SB3 arguments and sizes are checked with the defaults
    filled in, by :func:`checked_run_config`.)
    """
    if not isinstance(cfg, dict):
        raise ValueError(f"{where}: expected a mapping of settings")
    unknown = set(cfg) - CONFIG_KEYS
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {sorted(unknown, key=str)}")
    if cfg.get("algo", algo) != algo:
        raise ValueError(f"{where}: written for {cfg['algo']!r}, not {algo!r}")
    cfg["algo"] = algo
    own = cfg.get("agent", "residual")
    if own not in AGENTS:
        raise ValueError(f"{where}: agent must be one of {', '.join(AGENTS)}, got {own!r}")
    if agent is not None and own != agent:
        raise ValueError(f"{where}: written for a {own} agent, not a {agent} one (--agent)")
    cfg["agent"] = own
    task_params(cfg, where)
    other = SCRATCH_ONLY if own == "residual" else RESIDUAL_ONLY
    given = [k for k in other if k in cfg]
    if given:
        raise ValueError(f"{where}: {', '.join(given)} is not a setting of a {own} agent")
    if own == "residual":
        residual_config(cfg, where)
        if privileged_mode(cfg.get("privileged"), where) == "critic" and algo != "ppo":
            raise ValueError(
                f"{where}: privileged: critic is an asymmetric actor-critic for ppo; "
                f"{algo}'s critic reads the actor's observation"
            )
    elif not isinstance(cfg.get("start_at_hover", False), bool):
        raise ValueError(f"{where}: start_at_hover must be true or false")
    try:
        CapsConfig.from_mapping(cfg.get("caps"))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None
    train_scenarios(cfg, where)
    budget = cfg.get("selection_tv_ratio", 1.1)
    if isinstance(budget, bool) or not isinstance(budget, (int, float)) or not budget > 0:
        raise ValueError(f"{where}: selection_tv_ratio must be a positive number, got {budget!r}")
    return cfg


def task_params(cfg: dict[str, Any], where: str = "config") -> TaskParams:
    """The reward and failure settings of a config's ``task`` block."""
    block = cfg.get("task") or {}
    if not isinstance(block, dict):
        raise ValueError(f"{where}: task must be a mapping of settings, got {block!r}")
    known = [f.name for f in fields(TaskParams)]
    unknown = sorted(set(block) - set(known), key=str)
    if unknown:
        raise ValueError(f"{where}: task: unknown setting(s) {unknown}; known: {known}")
    try:
        return TaskParams(**block)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: task: {exc}") from None


def residual_config(cfg: dict[str, Any], where: str = "config") -> ResidualConfig:
    """The residual task of a config: ``residual_scale`` plus the ``residual`` block."""
    block = cfg.get("residual") or {}
    if not isinstance(block, dict):
        raise ValueError(f"{where}: 'residual' must be a mapping of settings")
    if "scale" in block:
        raise ValueError(f"{where}: set the scale as residual_scale, not residual.scale")
    try:
        config = ResidualConfig.from_mapping(
            {"scale": cfg.get("residual_scale", RESIDUAL_SCALE), **block}, LEGACY_CONFIG
        )
        plant = PlantParams()
        make_base(config.base, plant, plant.dt)  # a base the residual can correct
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None
    return config


def train_scenarios(cfg: dict[str, Any], where: str = "config") -> list[str]:
    """The episodes' scenario pool: ``train_scenarios`` or the whole train split.

    One entry is drawn per episode, uniformly: a name listed twice is drawn twice as often.
    """
    names = cfg.get("train_scenarios")
    if names is None:
        return scenario_names("train")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise ValueError(f"{where}: train_scenarios must be a non-empty list of names")
    outside = sorted(set(names) - set(scenario_names("train")))
    if outside:
        raise ValueError(f"{where}: train_scenarios {outside} are not in the train split")
    return list(names)


def _episode_metrics(policy: Any, cfg: dict[str, Any]) -> np.ndarray:
    """(RMSE m, TV N/s) per (train scenario, validation seed), (K, 2)."""
    rows = []
    for scenario in cfg.get("eval_scenarios") or scenario_names("train"):
        if scenario not in scenario_names("train"):
            raise ValueError(f"validation scenario {scenario!r} is not in the train split")
        result = rollout(policy, scenario, cfg["eval_seeds"])
        rows.extend(
            (FAILED_RMSE if m["failure_rate"] else m["rmse_m"], m["tension_tv_n_per_s"])
            for m in result.metrics
        )
    return np.array(rows)


def msmc_reference(cfg: dict[str, Any], params: PlantParams, dt: float) -> np.ndarray:
    """MSMC's (RMSE, TV) on the validation episodes, the denominators of the ratios."""
    from baselines import make_policy

    return _episode_metrics(make_policy("msmc", params=params, dt=dt), cfg)


def evaluation_policy(model: Any, cfg: dict[str, Any], params: PlantParams, dt: float) -> Any:
    """The policy of ``model`` as the evaluator scores it (residual or from scratch)."""
    if cfg.get("agent", "residual") == "residual":
        return ResidualPolicy(model, params, dt, config=residual_config(cfg))
    from agents.scratch import ScratchPolicy

    return ScratchPolicy(model, cfg["algo"])


def validate(
    model: Any,
    cfg: dict[str, Any],
    params: PlantParams,
    dt: float,
    reference: np.ndarray | None = None,
) -> dict[str, float]:
    """Score the deterministic policy on the train scenarios with the validation seeds.

    Returns the mean RMSE (m), the geometric means over episodes of the RMSE and TV
    ratios to MSMC, and the selection score: the RMSE ratio, multiplied by the square of
    the TV ratio's excess over ``selection_tv_ratio`` (default 1.1) when there is one, so
    a smoother checkpoint wins unless its tracking is clearly worse.
    """
    if reference is None:
        reference = msmc_reference(cfg, params, dt)
    mine = _episode_metrics(evaluation_policy(model, cfg, params, dt), cfg)
    ratios = np.exp(np.mean(np.log(np.maximum(mine, 1e-12) / np.maximum(reference, 1e-12)), 0))
    budget = float(cfg.get("selection_tv_ratio", 1.1))
    score = ratios[0] * max(1.0, ratios[1] / budget) ** 2
    return {
        "rmse_m": float(mine[:, 0].mean()),
        "rmse_ratio": float(ratios[0]),
        "tv_ratio": float(ratios[1]),
        "score": float(score),
    }


def _with_defaults(cfg: dict[str, Any]) -> dict[str, Any]:
    cfg.setdefault("agent", "residual")
    cfg.setdefault("n_envs", 16)
    if cfg["agent"] == "residual":
        cfg.setdefault("residual_scale", RESIDUAL_SCALE)
        cfg.setdefault("initial_log_std", -1.5)
    cfg.setdefault("eval_freq", 50_000)
    cfg.setdefault("eval_seeds", [10_000, 10_001])
    cfg.setdefault("checkpoint_freq", 100_000)
    cfg.setdefault("torch_threads", 2)
    return cfg


def space_sizes(cfg: dict[str, Any], where: str = "config") -> tuple[int, int]:
    """Observation and action sizes of the config's task."""
    if cfg.get("agent", "residual") == "residual":
        space = residual_config(cfg, where).observation_space()
        if cfg.get("privileged"):
            space = widened(space)
        return int(space.shape[0]), 3
    from agents.scratch import scratch_spaces

    obs, act = scratch_spaces()
    return int(obs.shape[0]), int(act.shape[0])


def checked_run_config(cfg: Any, algo: str, where: str, agent: str | None = None) -> dict[str, Any]:
    """A config mapping as a run uses it: with its defaults, every setting checked against
    SB3 and the memory available (what ``train.py`` checks before touching a folder)."""
    cfg = _with_defaults(check_fields(cfg, algo, where, agent))
    obs_size, act_size = space_sizes(cfg, where)
    runs.check_settings(cfg, algo, algorithm_class(algo), obs_size, act_size, where)
    return cfg


def _checked_config(args: TrainArgs) -> dict[str, Any]:
    """The config of a fresh run with its defaults, every setting checked (no file written)."""
    where = (
        str(args.config)
        if args.config
        else f"agents/configs/{default_config_name(args.algo, args.agent)}"
    )
    cfg = load_config(args.algo, args.config, args.agent)
    return checked_run_config(cfg, args.algo, where, args.agent)


def _saved_config(args: TrainArgs, out: Path) -> dict[str, Any]:
    """The run's ``config.yaml``, checked as a fresh run's config is (it may be hand-edited)."""
    path = out / "config.yaml"
    text = read_text(path, "run config", CONFIG_LIMIT)
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"--resume: {path} is unreadable ({str(exc).splitlines()[0]})") from None
    if not isinstance(raw, dict) or "algo" not in raw:
        raise ValueError(f"--resume: {path} is not a run config")
    if raw["algo"] != args.algo:
        raise ValueError(f"--resume: {out} was trained with {raw['algo']}, not {args.algo}")
    if raw.get("agent", "residual") != args.agent:
        raise ValueError(
            f"--resume: {out} trains a {raw.get('agent', 'residual')} agent, not a "
            f"{args.agent} one (--agent)"
        )
    cfg = parse_config(text, args.algo, str(path), args.agent)
    return checked_run_config(cfg, args.algo, str(path), args.agent)


def _resume_plan(args: TrainArgs, out: Path) -> tuple[dict[str, Any], list[tuple[Path, int]]]:
    """The saved config and the readable checkpoints (newest first) of the run to resume.

    Raises:
        ValueError: no run in ``out``, or one of another algorithm, seed or config, a
            config or ``best.json`` that does not check, or no readable checkpoint.
        runs.NothingToDo: the run has already done ``args.timesteps`` steps.
    """
    cfg = _saved_config(args, out)
    recorded = runs.recorded_args(out)
    if recorded.get("seed") is not None and recorded["seed"] != args.seed:
        raise ValueError(
            f"--resume: {out} was started with --seed {recorded['seed']}, not {args.seed}"
        )
    if args.config is not None:
        given = _with_defaults(load_config(args.algo, args.config, args.agent))
        changed = sorted(k for k in set(given) | set(cfg) if given.get(k) != cfg.get(k))
        if changed:
            raise ValueError(
                f"--resume: {args.config} differs from the run's config.yaml in "
                f"{', '.join(changed)}; a resumed run keeps its config (leave out --config)"
            )
    runs.read_best(out / "best.json")  # checked now, not at the first validation
    if not runs.checkpoint_paths(out / "checkpoints"):
        raise ValueError(f"--resume: no checkpoint in {out / 'checkpoints'}")
    candidates = runs.readable_checkpoints(out / "checkpoints")
    if not candidates:
        raise ValueError(f"--resume: every checkpoint in {out / 'checkpoints'} is unreadable")
    done = candidates[0][1]
    if args.timesteps <= done:
        raise runs.NothingToDo(
            f"nothing to do: {out} has trained {done} steps, --timesteps is {args.timesteps}; "
            "give a larger --timesteps to continue it"
        )
    return cfg, candidates


def train(args: TrainArgs) -> Path:
    """Train (or resume) a residual agent; returns the run folder.

    Everything that can be checked is checked before the folder is touched (see
    :mod:`agents.runs`). The folder is held with a :class:`~cable_env.inputs.FolderLock`
    for the whole run, so a second ``train.py`` into it (``--overwrite`` included) is
    refused, naming this process. A fresh run that fails before its first checkpoint
    removes what it wrote (nothing could be resumed from it). Ctrl-C during training
    writes a checkpoint and raises :class:`agents.runs.TrainingInterrupted` naming it.

    Raises:
        ValueError: bad arguments or settings, a folder of another run, nothing to resume.
        cable_env.inputs.LockedError: another live process is writing into the folder.
        agents.runs.NothingToDo: ``--resume`` of a run that already has the steps asked.
    """
    if args.timesteps <= 0:
        raise ValueError(f"--timesteps must be positive, got {args.timesteps}")
    check_agent(args.agent)
    out = Path(args.out)
    if args.resume:
        if not (out / "config.yaml").is_file():
            raise ValueError(f"--resume: no run to continue in {out} (config.yaml missing)")
        with FolderLock(out, "training run"):
            return _train(args, *_resume_plan(args, out))
    cfg = _checked_config(args)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    existed = out.is_dir()
    with FolderLock(out, "training run"):
        runs.claim_folder(out, args.overwrite)
        try:
            return _train(args, cfg, [])
        except BaseException as exc:
            if runs.checkpoint_paths(out / "checkpoints"):
                raise  # --resume continues from the checkpoint
            runs.discard_fresh_run(out, existed)
            if isinstance(exc, runs.TrainingFailed):
                raise runs.TrainingFailed(
                    f"{exc}; no checkpoint had been written, so the run's files were removed"
                ) from None
            raise


class StepSchedule:
    """Due at the first call where the run's step count reaches ``start + k · every``
    (robot-steps; ``start`` is the count when this session's training began).

    SB3's callbacks count calls (vector steps) instead, which would move the steps at
    which a run is validated, and so the model it ships (1 000 000 → 1 000 192 with 64
    robots per vector step).
    """

    def __init__(self, every: int) -> None:
        self.every = int(every)
        self.next = 0

    def start(self, steps: int) -> None:
        self.next = steps + self.every

    def due(self, steps: int) -> bool:
        if self.every <= 0 or steps < self.next:
            return False
        self.next += self.every
        return True


class ValidationCallback(EvalCallback):
    """SB3's ``EvalCallback`` with the project's validation in place of the mean reward.

    Every ``eval_freq`` robot-steps (:class:`StepSchedule`) :func:`validate` scores the
    deterministic policy on held-out train seeds; a lower ``score`` than the best so far
    writes ``best_model.zip`` and ``best.json`` (its
    result and step), atomically. A resumed run starts from the best in ``best.json``.
    SB3's ``best_mean_reward`` and ``last_mean_reward`` hold negated scores, so its
    ``callback_on_new_best`` and ``callback_after_eval`` work as usual.
    """

    def __init__(
        self, cfg: dict[str, Any], params: PlantParams, dt: float, out: Path, env: Any
    ) -> None:
        # ``env`` (the training env) only satisfies EvalCallback: it is never stepped here,
        # validation runs the shared evaluator on the train scenarios.
        super().__init__(
            env, eval_freq=int(cfg["eval_freq"]), best_model_save_path=str(out), verbose=0
        )
        self.schedule = StepSchedule(self.eval_freq)
        self.cfg, self.params, self.dt = cfg, params, dt
        self.best_file = Path(out) / "best.json"
        self.best = runs.read_best(self.best_file)
        if self.best.get("score") is not None:
            self.best_mean_reward = -float(self.best["score"])
        self.reference = msmc_reference(cfg, params, dt)
        self.eval_time = 0.0  # s spent in validation during training

    def validate(self, model: Any) -> dict[str, float]:
        """:func:`validate` of ``model`` against this run's MSMC reference."""
        return validate(model, self.cfg, self.params, self.dt, self.reference)

    def record(self, model: Any, result: dict[str, float], step: int) -> bool:
        """Keep ``model`` as the best if its ``result`` beats the best; whether it did."""
        if self.best.get("score") is not None and not result["score"] < self.best["score"]:
            return False
        best = {**self.best, **result, "step": step}
        # One set: a full disk or a kill leaves the old pair or the new one, never a new
        # model beside the old score (files.write_together).
        buffer = io.BytesIO()
        model.save(buffer)
        write_together(
            {
                Path(self.best_model_save_path) / "best_model.zip": buffer.getvalue(),
                self.best_file: json.dumps(best, indent=2) + "\n",
            }
        )
        self.best = best
        self.best_mean_reward = -result["score"]
        return True

    def _init_callback(self) -> None:
        super()._init_callback()
        self.schedule.start(self.model.num_timesteps)

    def _on_step(self) -> bool:
        if not self.schedule.due(self.model.num_timesteps):
            return True
        t0 = time.perf_counter()
        result = self.validate(self.model)
        self.eval_time += time.perf_counter() - t0
        for key, value in result.items():
            self.logger.record(f"eval/train_seeds_{key}", value)
        self.last_mean_reward = -result["score"]
        going = True
        new_best = self.record(self.model, result, self.num_timesteps)
        if new_best and self.callback_on_new_best is not None:
            going = self.callback_on_new_best.on_step()
        if self.callback is not None:
            going = going and self._on_event()
        return going


class RunCheckpointCallback(CheckpointCallback):
    """SB3's ``CheckpointCallback``, writing through :func:`agents.runs.save_checkpoint`.

    That writes atomically, the replay buffer first, under the names ``--resume`` reads
    (``ckpt_<steps>_steps.zip`` and ``ckpt_<steps>_steps_replay_buffer.npz``).
    """

    def __init__(self, save_freq: int, folder: Path) -> None:
        super().__init__(save_freq, str(folder), name_prefix="ckpt", save_replay_buffer=True)
        self.schedule = StepSchedule(save_freq)  # robot-steps, as validation

    def _init_callback(self) -> None:
        super()._init_callback()
        self.schedule.start(self.model.num_timesteps)

    def _on_step(self) -> bool:
        if self.schedule.due(self.model.num_timesteps):
            runs.save_checkpoint(self.model, Path(self.save_path), self.model.num_timesteps)
        return True


class ProgressCallback(BaseCallback):
    """A tqdm bar of the run's steps on stderr, off when stderr is not a terminal.

    (SB3's ``ProgressBarCallback`` needs ``rich``, not a dependency here, and counts
    only the steps of this session, not those of the run being resumed.)
    """

    def __init__(self, total: int, desc: str) -> None:
        super().__init__()
        self.total, self.desc, self.bar = total, desc, None

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        self.bar = tqdm(
            total=self.total,
            initial=self.model.num_timesteps,
            unit="step",
            desc=self.desc,
            file=sys.stderr,
            disable=None,
        )

    def _on_step(self) -> bool:
        if self.bar is not None:
            self.bar.update(self.model.num_timesteps - self.bar.n)
        return True

    def _on_training_end(self) -> None:
        self.close()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _train(
    args: TrainArgs,
    cfg: dict[str, Any],
    candidates: list[tuple[Path, int]],
) -> Path:
    """The training itself: config and command files, the env, the model, learning."""
    import torch

    out = Path(args.out)
    _record_run(args, cfg, out)
    torch.set_num_threads(int(cfg["torch_threads"]))
    # A resumed run continues with fresh episodes and noise, not a replay of its start.
    seed = args.seed + (candidates[0][1] if args.resume else 0)
    env = _training_env(cfg, seed)
    model = _model(args, cfg, env, candidates)
    # CAPS acts through an optimiser hook, which a saved model does not carry: install it
    # on fresh and resumed models alike.
    install_caps(model, CapsConfig.from_mapping(cfg.get("caps")), seed)
    params, dt = env.venv.nominal_params, env.venv.dt
    validation = ValidationCallback(cfg, params, dt, out, model.get_env())
    wall = _learn(model, args, _callbacks(args, cfg, validation))
    _finish(model, env, validation, out, wall)
    env.close()
    return out


def _finish(
    model: Any, env: NativeVecEnv, validation: ValidationCallback, out: Path, wall: float
) -> None:
    """The last checkpoint, model.zip, the best model if none was validated, profile.json."""
    runs.save_checkpoint(model, out / "checkpoints", model.num_timesteps)
    runs.save_model(model, out / "model.zip")
    if validation.best.get("score") is None:  # no validation yet: the final model is the best
        validation.record(model, validation.validate(model), model.num_timesteps)
    profile = {
        "timesteps": model.num_timesteps,
        "wall_s": round(wall, 2),
        "simulation_s": round(env.env_time, 2),
        "validation_s": round(validation.eval_time, 2),
        "simulation_fraction": round(env.env_time / wall, 4) if wall > 0 else None,
    }
    write_atomic(out / "profile.json", json.dumps(profile, indent=2) + "\n")


def _record_run(args: TrainArgs, cfg: dict[str, Any], out: Path) -> None:
    """config.yaml (a fresh run), args.json (or args_resume_<time>.json), command.txt."""
    if not args.resume:
        out.mkdir(parents=True, exist_ok=True)
        write_atomic(out / "config.yaml", yaml.safe_dump(cfg, sort_keys=False))
    command = _command()
    run_args = {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}
    log_name = "args.json" if not args.resume else f"args_resume_{int(time.time())}.json"
    write_atomic(out / log_name, json.dumps({**run_args, "git_sha": git_sha()}, indent=2) + "\n")
    previous = (out / "command.txt").read_text("utf-8") if (out / "command.txt").is_file() else ""
    write_atomic(out / "command.txt", previous + command + "\n")  # one line per (re)start


def _command() -> str:
    """This process's command line, as ``command.txt`` and the model's record keep it."""
    return " ".join(shlex.quote(a) for a in [os.path.basename(sys.executable), *sys.argv])


def _training_env(cfg: dict[str, Any], seed: int) -> NativeVecEnv:
    """The seeded SB3 vector env of the config's task (residual or from scratch) and
    scenario pool."""
    from stable_baselines3.common.utils import set_random_seed

    set_random_seed(seed)
    task = task_params(cfg)
    n_envs, pool = int(cfg["n_envs"]), train_scenarios(cfg)
    if cfg["agent"] == "residual":
        shaping = residual_config(cfg)
        env: NativeVecEnv = ResidualVecEnv(n_envs, pool, shaping.scale, task, shaping)
        if cfg.get("privileged"):
            env = PrivilegedVecEnv(env.venv)
    else:
        from agents.scratch import ScratchVecEnv

        env = ScratchVecEnv(n_envs, pool, task)
    env.seed(seed)
    return env


def _model(
    args: TrainArgs, cfg: dict[str, Any], env: NativeVecEnv, candidates: list[tuple[Path, int]]
) -> Any:
    """The newest loadable checkpoint (``--resume``) or a fresh model; a fresh residual
    starts as its base law.

    Every model carries its :data:`~agents.kinds.INFO_KEY` record (what it is, the
    commands that trained it; a resumed run adds its command), and a residual its task as
    ``model.residual_config`` (both saved with it).
    """
    from stable_baselines3.common.vec_env import VecMonitor

    cls, venv, tb = algorithm_class(args.algo), VecMonitor(env), str(Path(args.out) / "tb")
    kwargs = sb3_kwargs(cfg, args.algo)
    policy: Any = "MlpPolicy"
    if cfg.get("privileged") == "critic":  # the actor reads the agent's observation alone
        policy = AsymmetricPolicy
        kwargs["policy_kwargs"] = {
            **(kwargs["policy_kwargs"] or {}),
            "actor_inputs": env.actor_inputs,
        }
    if args.resume:
        model, _, _ = runs.load_checkpoint(
            cls, candidates, kwargs, venv, device="cpu", tensorboard_log=tb
        )
        info = dict(getattr(model, INFO_KEY, None) or _agent_info(args, cfg, []))
        info["commands"] = [*info.get("commands", []), _command()]
        setattr(model, INFO_KEY, info)
        return model
    try:
        model = cls(policy, venv, seed=args.seed, device="cpu", verbose=0,
                    tensorboard_log=tb, **kwargs)  # fmt: skip
    except (TypeError, ValueError, AssertionError) as exc:  # what the checks cannot foresee
        where = args.config or f"agents/configs/{default_config_name(args.algo, args.agent)}"
        raise ValueError(
            f"{where}: stable_baselines3.{cls.__name__} refused the settings ({first_line(exc)})"
        ) from None
    setattr(model, INFO_KEY, _agent_info(args, cfg, [_command()]))
    if cfg["agent"] != "residual":
        from agents.scratch import hover_action, set_log_std, start_at_hover

        if cfg.get("start_at_hover"):
            start_at_hover(model, hover_action(env.venv.nominal_params))
        if "initial_log_std" in cfg:
            set_log_std(model, float(cfg["initial_log_std"]))
        return model
    zero_last_layer(model, cfg["initial_log_std"])
    shaping = residual_config(cfg)
    model.residual_config = {
        "residual_scale": shaping.scale,
        "base": shaping.base,
        "residual": asdict(shaping),
    }
    if cfg.get("privileged"):
        model.residual_config["privileged"] = cfg["privileged"]
    return model


def _agent_info(args: TrainArgs, cfg: dict[str, Any], commands: list[str]) -> dict[str, Any]:
    """The :data:`~agents.kinds.INFO_KEY` record of a model of this run."""
    return {
        "agent": cfg["agent"],
        "algo": args.algo,
        "env": ENV_IDS[cfg["agent"]],
        "seed": args.seed,
        "commands": commands,
        "git_sha": git_sha(),
    }


def _callbacks(args: TrainArgs, cfg: dict[str, Any], validation: ValidationCallback):
    """Validation, periodic checkpoints and (with ``args.progress``) a progress bar."""
    from stable_baselines3.common.callbacks import CallbackList

    every = int(cfg["checkpoint_freq"])
    parts = [validation, RunCheckpointCallback(every, Path(args.out) / "checkpoints")]
    if args.progress:
        parts.append(ProgressCallback(args.timesteps, args.algo))
    return CallbackList(parts)


def _learn(model: Any, args: TrainArgs, callbacks: Any) -> float:
    """Train up to ``args.timesteps``; the wall time (s).

    Ctrl-C writes a checkpoint at the step reached (for ``--resume``) and raises
    :class:`agents.runs.TrainingInterrupted`; any other failure of SB3 or torch (a run
    that diverges to NaN) is :class:`agents.runs.TrainingFailed`, one line.
    """
    t0 = time.perf_counter()
    try:
        model.learn(
            total_timesteps=args.timesteps - model.num_timesteps,
            callback=callbacks,
            reset_num_timesteps=not args.resume,
            tb_log_name="run",
        )
    except KeyboardInterrupt:
        # Keep what was learnt. A second Ctrl-C during this save leaves the earlier
        # checkpoints as they were.
        for part in callbacks.callbacks:
            if isinstance(part, ProgressCallback):
                part.close()
        path = runs.save_checkpoint(model, Path(args.out) / "checkpoints", model.num_timesteps)
        raise runs.TrainingInterrupted(path, model.num_timesteps) from None
    except (MemoryError, OSError):
        raise
    except Exception as exc:  # a diverging run (NaN in torch), a callback's failure
        raise runs.TrainingFailed(
            f"training stopped at step {model.num_timesteps}: {first_line(exc)}"
        ) from None
    return time.perf_counter() - t0
