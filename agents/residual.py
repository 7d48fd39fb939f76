"""Residual reinforcement learning on top of MSMC (``docs/design.md`` §11).

The task itself, u = u_MSMC + s r with r the agent's (optionally low-passed and
rate-limited) action, its observation and reward, is :mod:`agents.residual_env`
(``CableRobotResidual-v0``). This module holds what Stable-Baselines3 needs on top:
:class:`ResidualVecEnv`, an SB3 ``VecEnv`` over that env's native vector env,
:func:`zero_last_layer` (an untrained agent outputs a = 0 and *is* MSMC, step for
step) and :class:`ResidualPolicy`, a trained agent under the shared policy protocol.
Training and evaluation run the same :class:`~agents.residual_env.ResidualCore`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode

from agents.kinds import ALGORITHMS, model_algorithm
from agents.model_files import (
    archive_sizes,
    first_line,
    load_model,
    read_data,
    read_entry,
    saved_shape,
)
from agents.residual_env import (
    FORCE_SCALE,
    LEGACY_CONFIG,
    RESIDUAL_SCALE,
    CableRobotResidualVectorEnv,
    ResidualConfig,
    ResidualCore,
)
from agents.sb3_env import NativeVecEnv
from cable_env.sim.params import PlantParams
from cable_env.task.reward import TaskParams

__all__ = [
    "FORCE_SCALE",
    "RESIDUAL_SCALE",
    "ResidualConfig",
    "ResidualCore",
    "ResidualPolicy",
    "ResidualVecEnv",
    "load_residual_policy",
    "predict_in_blocks",
    "saved_privileged",
    "saved_residual_config",
    "zero_last_layer",
]


def saved_residual_config(model: Any, scale: float | None = None) -> ResidualConfig:
    """The residual task a model was trained on (``model.residual_config``, saved with it).

    Models saved before the residual could be shaped carry only ``residual_scale`` (and
    ``base``): they get :data:`~agents.residual_env.LEGACY_CONFIG` with that scale.
    """
    return _residual_config_of(getattr(model, "residual_config", None), scale)


def _residual_config_of(saved: Any, scale: float | None = None) -> ResidualConfig:
    """:func:`saved_residual_config` of the ``residual_config`` value saved with a model."""
    saved = dict(saved) if isinstance(saved, Mapping) else {}
    values = saved.get("residual", {})
    values = dict(values) if isinstance(values, Mapping) else {}
    if "scale" not in values and "residual_scale" in saved:
        values["scale"] = saved["residual_scale"]
    if scale is not None:
        values["scale"] = scale
    return ResidualConfig.from_mapping(values, LEGACY_CONFIG)


class ResidualVecEnv(NativeVecEnv):
    """Stable-Baselines3 vector env of ``CableRobotResidual-v0`` (:class:`NativeVecEnv`).

    ``config`` (a :class:`ResidualConfig`, or a mapping over the plain
    :data:`~agents.residual_env.LEGACY_CONFIG`) sets the task; ``residual_scale`` is its
    scale unless the mapping has one.
    """

    def __init__(
        self,
        num_envs: int,
        scenario: str | Sequence[str] = "train",
        residual_scale: float = RESIDUAL_SCALE,
        task: TaskParams | None = None,
        config: ResidualConfig | Mapping[str, Any] | None = None,
    ) -> None:
        if isinstance(config, ResidualConfig):
            cfg = config
        else:  # a scale inside ``config`` wins over ``residual_scale``
            cfg = ResidualConfig.from_mapping(
                {"scale": residual_scale, **dict(config or {})}, LEGACY_CONFIG
            )
        super().__init__(
            CableRobotResidualVectorEnv(
                num_envs, scenario, cfg, task, autoreset_mode=AutoresetMode.SAME_STEP
            )
        )

    @property
    def core(self) -> ResidualCore:
        return self.venv.core


def zero_last_layer(model: Any, log_std: float = -1.5) -> None:
    """Make an SB3 SAC/TD3/PPO policy output exactly zero: the agent starts as MSMC.

    SAC's log-std head gets zero weights and bias ``log_std`` (exploration std e^-1.5 ≈
    0.22 of the action range) instead of SB3's default of about 1; with gSDE
    (``use_sde``) its exploration matrix keeps SB3's start (``log_std_init``).
    """
    import torch
    from stable_baselines3 import PPO, SAC, TD3

    with torch.no_grad():
        if isinstance(model, SAC) and model.actor.use_sde:
            # gSDE: mu is Linear + Hardtanh; log_std, the exploration matrix's, is a
            # parameter SB3 starts at policy_kwargs' log_std_init, left as it is
            mu = [m for m in model.actor.mu.modules() if isinstance(m, torch.nn.Linear)][-1]
            mu.weight.zero_()
            mu.bias.zero_()
        elif isinstance(model, SAC):
            for layer in (model.actor.mu, model.actor.log_std):
                layer.weight.zero_()
                layer.bias.zero_()
            model.actor.log_std.bias.fill_(log_std)
        elif isinstance(model, TD3):
            for actor in (model.actor, model.actor_target):
                last = [m for m in actor.mu if isinstance(m, torch.nn.Linear)][-1]
                last.weight.zero_()
                last.bias.zero_()
        elif isinstance(model, PPO):
            model.policy.action_net.weight.zero_()
            model.policy.action_net.bias.zero_()
        else:
            raise TypeError(f"unsupported model type {type(model).__name__}")


INFERENCE_ROWS = 128
"""Robots per network call at evaluation. The network always sees blocks of this many
rows (the last one padded), so a robot's action does not depend on how many robots share
its batch: torch's matrix kernels round differently at different batch sizes, and the
evaluator batches scenarios together. At 8 rows torch 2.13's CPU kernels also rounded a
row by where it sat in its block (odd rows differed from even ones in the last bit, on
the shipped residual models); from 16 rows on no row's position changed its result, and
128 rows cost about as much as 8 on five robots and under a tenth of 8-row blocks on 350
(``tests/test_residual_models.py`` checks the invariance on the shipped models)."""


def predict_in_blocks(model: Any, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
    """``model.predict`` of the rows of ``obs`` (N, k), in blocks of :data:`INFERENCE_ROWS`.

    An SB3 model's policy is put in evaluation mode once per call, not once per block:
    SB3's ``predict`` walks every submodule to set it, which cost more than the network.
    Each block then takes the rest of SB3's ``predict`` (``BasePolicy.predict``): its
    tensor, ``_predict`` without gradients, and the clip into (or, for a squashed policy,
    the unscaling to) the action space; the same actions, bit for bit.
    """
    n, rows = len(obs), INFERENCE_ROWS
    padded = np.concatenate([obs, np.repeat(obs[-1:], -n % rows, axis=0)])
    starts = range(0, len(padded), rows)
    policy = getattr(model, "policy", None)
    if not hasattr(policy, "_predict"):  # not an SB3 model: its own predict
        blocks = [model.predict(padded[i : i + rows], deterministic=deterministic) for i in starts]
        return np.concatenate([b[0] for b in blocks])[:n]
    import torch
    from gymnasium import spaces

    policy.set_training_mode(False)
    space = policy.action_space
    blocks = []
    with torch.no_grad():
        for i in starts:
            tensor, _ = policy.obs_to_tensor(padded[i : i + rows])
            actions = policy._predict(tensor, deterministic=deterministic)
            actions = actions.cpu().numpy().reshape((-1, *space.shape))
            if isinstance(space, spaces.Box):
                if policy.squash_output:
                    actions = policy.unscale_action(actions)
                else:
                    actions = np.clip(actions, space.low, space.high)
            blocks.append(actions)
    return np.concatenate(blocks)[:n]


def saved_privileged(model: Any) -> str | None:
    """How a residual model was trained with privileged inputs (``privileged`` of its
    config: ``critic``, ``teacher``), or None."""
    saved = getattr(model, "residual_config", None)
    return saved.get("privileged") if isinstance(saved, Mapping) else None


class ResidualPolicy:
    """Evaluation policy of a trained residual agent (the shared policy protocol).

    Its actions are the same whatever the batch holds (:data:`INFERENCE_ROWS`).

    A model trained with an asymmetric critic (``privileged: critic``) has observation
    columns for the privileged features that only its critic read: they are fed as NaN,
    so an actor that read them would answer NaN. A teacher (``privileged: teacher``)
    reads them from the plant's ``info``: it is then a privileged policy, for training
    and distillation only (:func:`load_residual_policy` refuses one).
    """

    def __init__(
        self,
        model: Any,
        params: PlantParams,
        dt: float,
        scale: float | None = None,
        name: str = "residual",
        config: ResidualConfig | None = None,
    ) -> None:
        """``config`` defaults to the one saved with ``model``; ``scale`` overrides its scale."""
        self.model = model
        if config is None:
            config = saved_residual_config(model, scale)
        elif scale is not None:
            config = ResidualConfig.from_mapping({"scale": scale}, config)
        self.config = config
        self.core = ResidualCore(params, dt, config)
        self.name = name
        self.num_envs = 0
        self.mode = saved_privileged(model)
        self.privileged = self.mode == "teacher"  # it reads the true wind from ``info``

    def reset(self, num_envs: int | None = None) -> None:
        if num_envs is not None:
            self.num_envs = int(num_envs)
        self.core.reset(self.num_envs)

    @property
    def last_feasible(self) -> np.ndarray:
        return self.core.last_feasible

    def hold(self, ended: np.ndarray) -> None:
        """The evaluator's held robots (episode ended, actions discarded), passed on to a
        base that skips their work (``mpc``)."""
        hold = getattr(self.core.base, "hold", None)
        if callable(hold):
            hold(ended)

    def predict(self, obs, deterministic=True, episode_start=None, info=None) -> np.ndarray:
        obs = np.asarray(obs)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        if len(batch) != self.num_envs:
            self.reset(len(batch))
        aug = self.core.observe(batch, episode_start)
        if self.mode is not None:
            from agents.privileged import privileged_features

            if self.mode == "teacher":
                extra = privileged_features(info)
            else:
                extra = np.full((len(aug), self.model.observation_space.shape[0] - aug.shape[1]),
                                np.nan, dtype=np.float32)  # fmt: skip
            aug = np.concatenate([aug, extra], axis=1)
        action = self.core.act(predict_in_blocks(self.model, aug, deterministic))
        return action[0] if single else action


def algorithm_class(algo: str):
    from stable_baselines3 import PPO, SAC, TD3

    classes = {"sac": SAC, "td3": TD3, "ppo": PPO}
    if algo not in classes:
        raise ValueError(f"unknown algorithm {algo!r}; use one of {', '.join(ALGORITHMS)}")
    return classes[algo]


def load_residual_policy(
    path: str | Path,
    params: PlantParams,
    dt: float,
    scale: float | None = None,
    trust_pickle: bool = False,
) -> ResidualPolicy:
    """Load a residual agent saved by ``train.py``; its residual task is stored with it.

    Nothing in the file is unpickled (:func:`agents.model_files.load_model`) unless
    ``trust_pickle``.
    """
    from agents.residual_env import residual_action_space

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"model file not found: {path}")
    algo = model_algorithm(path)
    data = read_data(path)
    try:
        config = _residual_config_of(data.get("residual_config"), scale)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: the residual task saved with it is invalid ({exc})") from None
    obs_space, act_space = config.observation_space(), residual_action_space()
    saved = data.get("residual_config")
    mode = saved.get("privileged") if isinstance(saved, Mapping) else None
    if mode == "teacher":
        raise ValueError(
            f"{path}: a teacher, whose actor reads the true wind and plant state; it is not "
            "a deployable policy (distil a student from it: python scripts/distill.py)"
        )
    if mode is not None:
        from agents.privileged import widened

        obs_space = widened(obs_space)
    model = load_sb3_model(path, algo, obs_space, act_space, trust_pickle)
    return ResidualPolicy(model, params, dt, config=config)


def load_sb3_model(
    path: Path, algo: str, obs_space: Any, act_space: Any, trust_pickle: bool = False
) -> Any:
    """The SB3 model in ``path`` for these spaces, on the CPU, nothing in it unpickled
    unless ``trust_pickle``; any failure is one ``ValueError`` line naming the file."""
    _check_weights(path)
    check_saved_spaces(path, read_data(path), obs_space, act_space)
    from agents.privileged import policy_class_for

    try:
        return load_model(
            algorithm_class(algo), path, obs_space, act_space, trust_pickle=trust_pickle,
            policy_class=policy_class_for(read_data(path)), device="cpu",
        )  # fmt: skip
    except ValueError as exc:
        if str(exc).startswith(f"{path}: "):  # ours: a refusal that names the file already
            raise
        raise ValueError(f"{path}: cannot load the {algo} model ({first_line(exc)})") from None
    except Exception as exc:  # SB3 and torch raise any type on a damaged file
        raise ValueError(f"{path}: cannot load the {algo} model ({first_line(exc)})") from None


def _check_weights(path: Path) -> None:
    """Each ``*.pth`` entry must be a readable tensor file (torch's own error misleads)."""
    import io

    import torch

    for name in archive_sizes(path):
        if not name.endswith(".pth"):
            continue
        raw = read_entry(path, name)  # its size is checked before it is read
        try:
            torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
        except Exception as exc:  # torch raises several unrelated types here
            raise ValueError(
                f"{path}: {name} inside the model is damaged ({type(exc).__name__})"
            ) from None


def check_saved_spaces(path: Path, data: Mapping[str, Any], obs_space: Any, act_space: Any) -> None:
    """Refuse at load, not at the first predict, a model made for another env.

    The shapes are the ones the file's JSON declares for its spaces (the weights, loaded
    next, must fit them too).
    """
    got_obs = saved_shape(data, "observation_space")
    got_act = saved_shape(data, "action_space")
    expected = (tuple(obs_space.shape), tuple(act_space.shape))
    if None in (got_obs, got_act) or (got_obs, got_act) == expected:
        return
    raise ValueError(
        f"{path}: the model was trained for observations {got_obs} and actions "
        f"{got_act}; the residual agent here has observations {expected[0]} and "
        f"actions {expected[1]}"
    )
