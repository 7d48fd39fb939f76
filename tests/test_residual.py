"""The residual task's arithmetic, term by term, against hand-computed values.

:class:`~agents.residual_env.ResidualCore` runs here on a stand-in for MSMC whose
force, estimate and allocation are fixed numbers, so every observation entry, applied
residual, rate penalty and commanded tension below follows from the formulas of the
``agents.residual_env`` docstring alone. The env, vector-env and SB3-adapter tests
compare against the plain plant driven by MSMC.
"""

from __future__ import annotations

import datetime
import io
import json
import math
import re
import time
import zipfile
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from gymnasium.vector import AutoresetMode

from agents import residual as R
from agents.residual_env import (
    DEFAULT_CONFIG,
    DEFAULT_TASK,
    LEGACY_CONFIG,
    CableRobotResidualEnv,
    CableRobotResidualVectorEnv,
    ResidualConfig,
    ResidualCore,
    _config,
    _scenario,
    _task,
    residual_action_space,
)
from baselines import make_policy
from cable_env.scenarios import get_scenario, scenario_names
from cable_env.sim.params import PlantParams
from cable_env.task.observation import observation_space
from cable_env.task.reward import TaskParams
from cable_env.vector_env import CableRobotVectorEnv

P = PlantParams()
DT = 0.01
CONFIGS = Path(__file__).resolve().parent.parent / "agents" / "configs"


class FakeMSMC:
    """MSMC's interface with fixed outputs: u and d̂ per step, a fixed tension action."""

    def __init__(self, params: PlantParams, force: np.ndarray, action: np.ndarray) -> None:
        self.params = params
        self.force = np.asarray(force, dtype=float)
        self.action = np.asarray(action, dtype=np.float32)
        self.steps = 0
        self.starts: list[np.ndarray | None] = []
        self.resets: list[int] = []
        self.allocated: list[tuple[np.ndarray, np.ndarray]] = []
        self.last_estimate = np.zeros((0, 3))
        self.last_feasible = np.array([True, False])
        self.gain = 500.0  # N per step of the estimate below

    def reset(self, num_envs: int | None = None) -> None:
        self.resets.append(num_envs)

    def estimate(self, step: int) -> np.ndarray:
        """d̂ of call ``step`` (1-based), N: different at every step."""
        return self.gain * np.array([[1.0, -2.0, 3.0]]) * step + np.arange(len(self.force))[:, None]

    def desired_force(self, obs, episode_start=None):
        self.steps += 1
        self.starts.append(None if episode_start is None else np.array(episode_start))
        self.last_estimate = self.estimate(self.steps)
        return self.force.copy(), {"position": np.asarray(obs)[:, 6:9] * 10.0}

    def tension_action(self, position, force):
        self.allocated.append((np.array(position), np.array(force)))
        return self.action.copy()


def core_with(config: ResidualConfig, force=None, action=None, n: int = 2) -> ResidualCore:
    """A core for ``n`` robots on :class:`FakeMSMC` (u and the tension action fixed)."""
    force = np.array([[150.0, -2000.0, 30.0], [-40.0, 5.0, 3000.0]])[:n] if force is None else force
    action = np.tile([-1.0, 0.0, 0.5, 1.0], (n, 1)) if action is None else action
    core = ResidualCore(P, DT, config)
    core.base = FakeMSMC(P, force, action)
    core.reset(n)
    return core


def plant_obs(n: int = 2, error=None, rate=None, tensions=None) -> np.ndarray:
    """Plant observations (n, 22): distinct filler values, the named blocks as given."""
    obs = np.tile(np.linspace(-0.9, 1.2, 22), (n, 1))
    if error is not None:
        obs[:, 0:3] = error
    if rate is not None:
        obs[:, 3:6] = rate
    if tensions is not None:
        obs[:, 18:22] = np.asarray(tensions) * 0.01  # observed tensions are T / 100 N
    return obs


# --------------------------------------------------------------------------- config
@pytest.mark.parametrize("name", ["scale", "filter_tau", "rate_limit", "rate_weight", "log_error"])
@pytest.mark.parametrize("bad", [-0.5, math.nan, math.inf, True, "1", None])
def test_every_number_setting_is_checked(name, bad):
    with pytest.raises(ValueError, match=f"^residual {name} must be ") as info:
        ResidualConfig(**{name: bad})
    assert "\n" not in str(info.value) and repr(bad) in str(info.value)


@pytest.mark.parametrize("name", ["filter_tau", "rate_limit", "rate_weight", "log_error"])
def test_number_settings_accept_zero_and_become_floats(name):
    assert getattr(ResidualConfig(**{name: 0}), name) == 0.0
    value = getattr(ResidualConfig(**{name: 3}), name)
    assert type(value) is float and value == 3.0
    assert type(ResidualConfig(scale=2).scale) is float


def test_scale_must_be_positive():
    with pytest.raises(ValueError, match=r"^residual scale must be positive, got 0\.0$"):
        ResidualConfig(scale=0)
    assert ResidualConfig(scale=1e-9).scale == 1e-9


@pytest.mark.parametrize("name", ["previous_residual", "fine_error", "command_lag"])
@pytest.mark.parametrize("bad", [1, 0, "yes", None])
def test_switches_must_be_booleans(name, bad):
    with pytest.raises(ValueError, match=f"^{name} must be true or false, got {bad!r}$"):
        ResidualConfig(**{name: bad})
    assert getattr(ResidualConfig(**{name: True}), name) is True


@pytest.mark.parametrize(("name", "low"), [("history", 0), ("history_stride", 1)])
def test_integer_settings_have_their_lower_bounds(name, low):
    assert getattr(ResidualConfig(**{name: low}), name) == low
    for bad in (low - 1, 2.0, True, "3"):
        with pytest.raises(ValueError, match=f"^residual {name} must be an integer >= {low}, "):
            ResidualConfig(**{name: bad})


def test_from_mapping_overrides_a_base_and_names_unknown_keys():
    assert ResidualConfig.from_mapping(None) == DEFAULT_CONFIG
    assert ResidualConfig.from_mapping({}) == DEFAULT_CONFIG
    assert ResidualConfig.from_mapping({"history": 0}) == replace(DEFAULT_CONFIG, history=0)
    assert ResidualConfig.from_mapping({"scale": 3}, LEGACY_CONFIG) == ResidualConfig(scale=3)
    with pytest.raises(ValueError, match=r"unknown residual setting\(s\) \['a', 'b'\]; known: "):
        ResidualConfig.from_mapping({"b": 1, "a": 2, "scale": 1})


def test_default_task_is_the_one_the_ppo_config_trains():
    """The defaults of CableRobotResidual-v0 are agents/configs/ppo.yaml's task."""
    cfg = yaml.safe_load((CONFIGS / "ppo.yaml").read_text())
    assert ResidualConfig(scale=cfg["residual_scale"], **cfg["residual"]) == DEFAULT_CONFIG
    assert replace(TaskParams(), **cfg["task"]) == DEFAULT_TASK
    assert ResidualConfig(scale=20.0) == LEGACY_CONFIG


@pytest.mark.parametrize("fine", [False, True])
@pytest.mark.parametrize("lag", [False, True])
@pytest.mark.parametrize("previous", [False, True])
@pytest.mark.parametrize("history", [0, 3])
def test_observation_size_and_bounds_follow_the_table(fine, lag, previous, history):
    cfg = ResidualConfig(
        fine_error=fine, command_lag=lag, previous_residual=previous, history=history
    )
    plant = observation_space().high
    high = [10.0] * 6 + list(plant[6:22]) + [10.0] * 6  # e, ė rescaled; u_MSMC, d̂
    high += [10.0] * (6 * fine + 4 * lag) + [1.0] * (3 * previous) + [10.0] * (6 * history)
    space = cfg.observation_space()
    assert cfg.observation_size == len(high) == space.shape[0]
    np.testing.assert_array_equal(space.high, np.array(high, dtype=np.float32))
    np.testing.assert_array_equal(space.low, -space.high)
    assert space.dtype == np.float32


def test_observation_terms_are_named_once_and_give_size_bounds_and_builder():
    import agents.residual_env as E

    names = [t.name for t in E.OBSERVATION_TERMS]
    assert len(names) == len(set(names))
    switches = {f.name for f in fields(ResidualConfig)}
    assert all(t.switch in switches for t in E.OBSERVATION_TERMS if t.switch)
    full = ResidualConfig(fine_error=True, command_lag=True, previous_residual=True, history=2)
    for cfg in (LEGACY_CONFIG, DEFAULT_CONFIG, full):
        terms = cfg.observation_terms()
        widths = [t.width_in(cfg) for t in terms]
        assert all(widths) and sum(widths) == cfg.observation_size
        high = np.concatenate([np.full(w, t.bound) for t, w in zip(terms, widths, strict=True)])
        np.testing.assert_array_equal(cfg.observation_space().high, high.astype(np.float32))
        core = core_with(cfg)
        aug = core.observe(plant_obs(), np.ones(2, dtype=bool))
        assert aug.shape == (2, cfg.observation_size)
    assert [t.name for t in LEGACY_CONFIG.observation_terms()][-2:] == ["base_force", "estimate"]


def test_docstring_table_is_generated_from_the_terms():
    import agents.residual_env as E

    table = E.observation_table()
    assert table in E.__doc__
    assert len(table.splitlines()) == 2 + len(E.OBSERVATION_TERMS)
    # The default config's previous residual follows the fine error: 28 + 6 = 34.
    row = next(line for line in table.splitlines() if "`previous_residual`" in line)
    assert row.startswith("| 34–36 |")
    assert "| — | `command_lag` |" in table  # not observed by default


def test_action_space_is_the_unit_box():
    space = residual_action_space()
    assert space.shape == (3,) and space.dtype == np.float32
    np.testing.assert_array_equal(space.low, -1.0)
    np.testing.assert_array_equal(space.high, 1.0)


# ---------------------------------------------------------------------- observation
def test_every_observation_block_is_scaled_and_clipped_as_documented():
    cfg = ResidualConfig(fine_error=True)
    core = core_with(cfg)
    error = np.array([[0.004, -0.2, 0.0005], [0.2, -0.0031, 0.0]])
    rate = np.array([[0.5, -2.0, 0.03], [-0.04, 3.0, 0.2]])
    obs = plant_obs(error=error, rate=rate)
    aug = core.observe(obs, np.ones(2, dtype=bool))
    assert aug.dtype == np.float32 and aug.shape == (2, 34)
    d_hat = core.base.estimate(1)
    expected = np.hstack(
        [
            np.clip(error * 100.0, -10, 10),  # cm
            np.clip(rate * 10.0, -10, 10),
            obs[:, 6:22],
            np.clip(core.base.force * 0.01, -10, 10),  # u_MSMC in 100 N
            np.clip(d_hat * 0.01, -10, 10),
            np.clip(error * 1000.0, -10, 10),  # mm
            np.clip(rate * 100.0, -10, 10),  # cm/s
        ]
    )
    np.testing.assert_allclose(aug, expected.astype(np.float32), rtol=1e-6, atol=0)
    np.testing.assert_array_equal(core.base_force, core.base.force)
    assert core.base.starts[-1].tolist() == [True, True]


def test_command_lag_is_the_last_command_minus_the_measured_tension():
    cfg = ResidualConfig(command_lag=True)
    core = core_with(cfg)
    tensions = np.array([[5.0, 130.0, 183.5, 255.0], [20.0, 120.0, 190.0, 240.0]])
    obs = plant_obs(tensions=tensions)
    first = core.observe(obs, np.ones(2, dtype=bool))
    np.testing.assert_allclose(first[:, 28:32], 0.0, atol=1e-5)  # nothing commanded yet
    core.act(np.zeros((2, 3)))
    # Actions −1, 0, 0.5, 1 are T_min, the midpoint, three quarters and T_max.
    command = np.array([5.0, 127.5, 188.75, 250.0])
    np.testing.assert_allclose(core._command, np.tile(command, (2, 1)), rtol=1e-12)
    second = core.observe(obs, np.array([False, True]))
    lag = np.clip(command - tensions[0], -10, 10)  # [0, −2.5, 5.25, −5]
    np.testing.assert_allclose(second[0, 28:32], lag, atol=1e-4)
    np.testing.assert_allclose(second[1, 28:32], 0.0, atol=1e-4)  # restarted: none yet
    far = plant_obs(tensions=[[100.0, 100.0, 100.0, 100.0]] * 2)
    np.testing.assert_allclose(core.peek(far)[:, 28:32], np.tile([-10.0, 10, 10, 10], (2, 1)))


def test_observing_a_new_batch_size_restarts_every_robot():
    core = core_with(ResidualConfig(previous_residual=True), n=2)
    core.reset(0)  # as constructed: no robots yet
    core.observe(plant_obs(2))
    assert core.base.starts[-1].tolist() == [True, True]  # first call: all start
    core.act(np.full((2, 3), 0.5))
    core.observe(plant_obs(2))
    assert core.base.starts[-1].tolist() == [False, False]
    np.testing.assert_array_equal(core.residual, 0.5)
    core.base.force = np.zeros((3, 3))
    aug = core.observe(plant_obs(3))
    assert core.num_envs == 3 and core.base.resets[-1] == 3
    assert core.base.starts[-1].tolist() == [True, True, True]
    np.testing.assert_array_equal(aug[:, 28:31], 0.0)
    # a smaller batch restarts too
    core.base.force = np.zeros((1, 3))
    aug = core.observe(plant_obs(1))
    assert core.num_envs == 1 and aug.shape[0] == 1 and core.base.resets[-1] == 1


def test_previous_residual_resets_only_for_restarting_robots():
    core = core_with(ResidualConfig(previous_residual=True))
    core.observe(plant_obs(), np.ones(2, dtype=bool))
    a = np.array([[0.5, -0.25, 1.0], [-1.0, 0.75, 0.125]])
    core.act(a)
    aug = core.observe(plant_obs(), np.array([True, False]))
    np.testing.assert_array_equal(aug[0, 28:31], 0.0)
    np.testing.assert_allclose(aug[1, 28:31], a[1])
    np.testing.assert_array_equal(core.residual[0], 0.0)


@pytest.mark.parametrize(("history", "stride"), [(2, 2), (3, 2), (1, 3), (2, 1)])
def test_history_entries_are_stride_steps_apart_and_repeat_the_first_values(history, stride):
    cfg = ResidualConfig(history=history, history_stride=stride)
    core = core_with(cfg)
    core.base.gain = 10.0  # d̂ stays within the observation's bound of 10 (1000 N)
    seen = []
    restart_at = 5  # robot 1 starts a new episode at step 5
    for t in range(11):
        error = np.array([[0.001 * t, -0.002, 0.0], [0.0, 0.0005 * t, 0.003]])
        start = np.array([t == 0, t in (0, restart_at)])
        aug = core.observe(plant_obs(error=error), start)
        d_hat = np.clip(core.base.estimate(t + 1) * 0.01, -10, 10)
        now = np.hstack([np.clip(error * 100, -10, 10), d_hat])
        seen.append(now)
        assert aug.shape == (2, 28 + 6 * history)
        for k in range(1, history + 1):  # entry k is k·stride steps old
            block = aug[:, 28 + 6 * (k - 1) : 34 + 6 * (k - 1)]
            old0 = seen[max(t - stride * k, 0)][0]
            first1 = restart_at if t >= restart_at else 0
            old1 = seen[max(t - stride * k, first1)][1]
            np.testing.assert_allclose(block[0], old0, rtol=1e-6, err_msg=f"t={t} k={k}")
            np.testing.assert_allclose(block[1], old1, rtol=1e-6, err_msg=f"t={t} k={k}")


def test_peek_reads_a_state_without_advancing_anything():
    cfg = ResidualConfig(history=1, history_stride=1, previous_residual=True, command_lag=True)
    core = core_with(cfg)
    core.observe(plant_obs(error=0.001), np.ones(2, dtype=bool))
    core.act(np.full((2, 3), 0.25))
    ring = core._past.copy()
    peeked = core.peek(plant_obs(error=0.002))
    assert core.base.steps == 1 and core._past.tolist() == ring.tolist()
    np.testing.assert_allclose(peeked[:, 0:3], 0.2, rtol=1e-6)
    np.testing.assert_allclose(peeked[:, 35:41], ring[-1], rtol=1e-6)  # history unmoved
    np.testing.assert_allclose(peeked[:, 32:35], 0.25)
    observed = core.observe(plant_obs(error=0.002))
    np.testing.assert_array_equal(peeked, observed)  # the same state, read twice


# --------------------------------------------------------------------------- action
def test_unshaped_residual_is_the_clipped_action_added_to_the_msmc_force():
    core = core_with(ResidualConfig(scale=7.0, rate_weight=0.5))
    core.observe(plant_obs(), np.ones(2, dtype=bool))
    a = np.array([[0.5, -3.0, 1.0], [2.0, -0.25, 0.0]])
    out = core.act(a)
    r = np.clip(a, -1, 1)
    position, force = core.base.allocated[-1]
    np.testing.assert_array_equal(force, core.base.force + 7.0 * r)
    np.testing.assert_array_equal(position, plant_obs()[:, 6:9] * 10.0)
    np.testing.assert_array_equal(core.residual, r)
    np.testing.assert_allclose(core.penalty, 0.5 * np.abs(r).sum(axis=1), rtol=1e-12)
    np.testing.assert_array_equal(out, core.base.action)
    np.testing.assert_array_equal(core.last_feasible, [True, False])
    b = np.array([[0.25, -1.0, 0.5], [2.0, 0.5, -0.5]])
    core.act(b)
    np.testing.assert_allclose(core.penalty, 0.5 * np.abs(np.clip(b, -1, 1) - r).sum(axis=1))
    one = core_with(ResidualConfig(), n=1)
    one.observe(plant_obs(1))
    one.act(np.array([0.5, 0.25, -0.5]))  # one robot's action, unbatched
    np.testing.assert_array_equal(one.residual, [[0.5, 0.25, -0.5]])


@pytest.mark.parametrize("tau", [0.02, 0.1])
def test_low_pass_is_beta_r_plus_one_minus_beta_a(tau):
    core = core_with(ResidualConfig(filter_tau=tau, rate_weight=2.0))
    assert core.beta == pytest.approx(math.exp(-DT / tau), rel=1e-15)
    core.observe(plant_obs(), np.ones(2, dtype=bool))
    rng = np.random.default_rng(0)
    r = np.zeros((2, 3))
    beta = math.exp(-DT / tau)
    for _ in range(12):
        a = rng.uniform(-1.5, 1.5, (2, 3))
        core.act(a)
        new = beta * r + (1 - beta) * np.clip(a, -1, 1)
        np.testing.assert_allclose(core.residual, new, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(core.penalty, 2.0 * np.abs(new - r).sum(axis=1), rtol=1e-9)
        r = new
        force = core.base.allocated[-1][1]
        np.testing.assert_allclose(force, core.base.force + core.scale * r, rtol=1e-12)


def test_rate_limit_bounds_each_axis_step_after_the_filter():
    core = core_with(ResidualConfig(filter_tau=0.01, rate_limit=5.0))
    assert core.step_limit == pytest.approx(0.05)
    core.observe(plant_obs(), np.ones(2, dtype=bool))
    beta = math.exp(-1.0)
    a = np.array([[1.0, -1.0, 0.02], [-0.5, 0.0, 1.0]])
    r = np.zeros((2, 3))
    for _ in range(8):
        core.act(a)
        low = beta * r + (1 - beta) * a
        r = r + np.clip(low - r, -0.05, 0.05)
        np.testing.assert_allclose(core.residual, r, rtol=1e-12, atol=1e-15)
    # The large axes ramp at exactly 0.05 per step; the small one is the filter's.
    np.testing.assert_allclose(core.residual[0, :2], [0.4, -0.4], rtol=1e-12)
    assert abs(core.residual[0, 2]) < 0.02
    plain = core_with(ResidualConfig(rate_limit=50.0))
    plain.observe(plant_obs(), np.ones(2, dtype=bool))
    plain.act(np.array([[1.0, -0.2, 0.6], [0.0, 0.4, -1.0]]))
    np.testing.assert_allclose(plain.residual, [[0.5, -0.2, 0.5], [0.0, 0.4, -0.5]])


def test_without_shaping_there_is_no_filter_and_no_limit():
    core = core_with(ResidualConfig())
    assert core.beta == 0.0 and core.step_limit == math.inf
    assert core.scale == 20.0 and core.dt == DT and core.num_envs == 2
    assert core.penalty.tolist() == [0.0, 0.0]
    assert np.isnan(core._command).all() and core._past.shape == (0, 2, 6)


def test_reward_terms_are_the_rate_penalty_plus_the_log_error():
    core = core_with(ResidualConfig(rate_weight=1.0, log_error=0.002))
    core.observe(plant_obs(), np.ones(2, dtype=bool))
    core.act(np.array([[0.5, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    error = np.array([0.002, 0.0])
    np.testing.assert_allclose(core.reward_terms(error), [0.5 + math.log(2.0), 0.0], rtol=1e-12)
    plain = core_with(ResidualConfig(rate_weight=1.0))
    plain.observe(plant_obs(), np.ones(2, dtype=bool))
    plain.act(np.array([[0.0, -0.25, 0.0], [0.0, 0.0, 0.0]]))
    np.testing.assert_allclose(plain.reward_terms(np.array([0.5, 1.0])), [0.25, 0.0])


def test_residual_reward_subtracts_the_terms_except_for_restarting_robots():
    core = core_with(ResidualConfig(rate_weight=1.0, log_error=0.002))
    core.observe(plant_obs(), np.ones(2, dtype=bool))
    core.act(np.array([[0.5, 0.0, 0.0], [0.0, -0.5, 0.0]]))
    plant, error = np.array([-1.0, -2.0]), np.array([0.002, 0.004])
    terms = core.reward_terms(error)
    np.testing.assert_array_equal(core.residual_reward(plant, error), plant - terms)
    restarting = np.array([False, True])
    np.testing.assert_array_equal(
        core.residual_reward(plant, error, restarting), [plant[0] - terms[0], plant[1]]
    )


# ------------------------------------------------------------------------ the envs
def test_env_helpers_read_mappings_over_the_defaults():
    assert _config(None) is DEFAULT_CONFIG
    assert _config(LEGACY_CONFIG) is LEGACY_CONFIG
    assert _config({"history": 1}) == replace(DEFAULT_CONFIG, history=1)
    assert _task(None) is DEFAULT_TASK
    assert _task(TaskParams(tv_weight=2.0)) == TaskParams(tv_weight=2.0)
    assert _task({"tv_weight": 3.0}) == TaskParams(tv_weight=3.0)
    assert _scenario("train") == scenario_names("train")
    read = "".join(["tr", "ain"])  # as parsed from a config file: not the interned literal
    assert _scenario(read) == scenario_names("train")
    assert _scenario("paper") == "paper"


def test_single_env_checks_actions_and_reports_its_forces():
    env = CableRobotResidualEnv("paper", config=LEGACY_CONFIG)
    assert env.metadata["render_fps"] == round(1 / env.dt) and env.dt == DT
    assert env.nominal_params == env.plant.nominal_params and env.render_mode is None
    with pytest.raises(TypeError):
        env.reset(0)  # Gymnasium's reset takes seed and options by keyword only
    _, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["residual_force"], np.zeros(3))
    np.testing.assert_array_equal(info["base_force"], env.core.base_force[0])
    with pytest.raises(ValueError, match=r"^action must have shape \(3,\), got \(4,\)$"):
        env.step(np.zeros(4))
    with pytest.raises(ValueError, match=r"^action contains NaN or inf; actions must be finite$"):
        env.step(np.array([0.0, math.inf, 0.0]))
    _, _, _, _, info = env.step(np.array([0.5, -0.25, 2.0], dtype=np.float32))
    np.testing.assert_array_equal(info["residual_force"], [10.0, -5.0, 20.0])
    assert info["base_force"] is not env.core.base_force


def test_vector_env_checks_its_input():
    env = CableRobotResidualVectorEnv(2, scenario="paper", config=LEGACY_CONFIG)
    assert env.num_envs == 2 and env.dt == DT and env.nominal_params == env.plant.nominal_params
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert env.observation_space.shape == (2, 28) and env.action_space.shape == (2, 3)
    with pytest.raises(ValueError, match=r"^reset_mask is not supported"):
        env.reset(seed=0, options={"reset_mask": np.ones(2, dtype=bool)})
    _, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["residual_force"], np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"^actions must have shape \(2, 3\), got \(3,\)$"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match=r"^action contains NaN or inf"):
        env.step(np.array([[0.0, 0.0, 0.0], [math.nan, 0.0, 0.0]]))
    same = CableRobotResidualVectorEnv(1, scenario="paper", autoreset_mode=AutoresetMode.SAME_STEP)
    assert same.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert same.autoreset_mode == AutoresetMode.SAME_STEP


SHORT = [
    replace(get_scenario("dryden-moderate"), duration=0.3),
    replace(get_scenario("paper"), duration=0.47),
]


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_vector_env_reward_terms_and_residual_follow_the_episodes(mode):
    """Against MSMC on the plain vector env (a constant residual only adds s·a)."""
    e0, a = 0.0005, np.array([[0.5, -0.25, 0.0], [-1.0, 0.5, 0.25]])
    plant = CableRobotVectorEnv(2, scenario=SHORT, autoreset_mode=mode)
    msmc = make_policy("msmc", params=plant.nominal_params, dt=plant.dt)
    env = CableRobotResidualVectorEnv(
        2, SHORT, ResidualConfig(log_error=e0), TaskParams(), autoreset_mode=mode
    )
    obs, _ = plant.reset(seed=[1, 2])
    env.reset(seed=[1, 2])
    start = np.ones(2, dtype=bool)
    done = np.zeros(2, dtype=bool)
    ends = 0
    for _ in range(100):
        # The same force on the plain plant: MSMC's, plus s·a, allocated by MSMC.
        force, o = msmc.desired_force(obs, start)
        # Next-step autoreset: the step after an episode's end restarts it, its action unused.
        restarting = done.copy() if mode == AutoresetMode.NEXT_STEP else np.zeros(2, bool)
        tension = msmc.tension_action(o["position"], force + 20.0 * a)
        obs, reward, term, trunc, info = plant.step(tension)
        got, got_reward, *_, got_info = env.step(a.astype(np.float32))
        done = term | trunc
        error = info["error_m"]
        if mode == AutoresetMode.SAME_STEP and done.any():
            error = np.where(done, info["final_info"]["error_m"], error)
            final = info["final_obs"]
            np.testing.assert_allclose(
                got_info["final_obs"][done, 0:3], np.clip(final[done, 0:3] * 100, -10, 10)
            )
            assert got_info["final_obs"].shape == (2, 28)
        expected = reward - np.where(restarting, 0.0, np.log1p(error / e0))
        np.testing.assert_allclose(got_reward, expected, rtol=1e-12, atol=1e-12)
        residual = np.where(restarting[:, None], 0.0, 20.0 * a)
        np.testing.assert_array_equal(got_info["residual_force"], residual)
        np.testing.assert_allclose(got[:, 0:3], np.clip(obs[:, 0:3] * 100, -10, 10), rtol=1e-6)
        start = done if mode == AutoresetMode.SAME_STEP else restarting
        ends += int(done.sum())
    assert ends >= 4


# --------------------------------------------------------------- the SB3 side (residual.py)
def test_saved_config_reads_the_task_saved_with_a_model():
    class Model:
        residual_config = {"residual_scale": 4.0, "residual": {"history": 2}}

    class Bare:
        pass

    class Explicit:
        residual_config = {"residual_scale": 4.0, "residual": {"scale": 6.0}}

    assert R.saved_residual_config(Bare()) == LEGACY_CONFIG
    assert R.saved_residual_config(Model()) == ResidualConfig(scale=4.0, history=2)
    assert R.saved_residual_config(Model(), scale=9.0) == ResidualConfig(scale=9.0, history=2)
    assert R.saved_residual_config(Explicit()).scale == 6.0
    assert R.RESIDUAL_SCALE == 20.0 and R.FORCE_SCALE == 0.01


def test_sb3_adapter_resets_in_the_same_step_and_flags_truncation():
    env = R.ResidualVecEnv(2, SHORT, residual_scale=8.0, task=TaskParams())
    assert env.core.config == ResidualConfig(scale=8.0)
    assert env.venv.autoreset_mode == AutoresetMode.SAME_STEP and env.render_mode is None
    assert R.ResidualVecEnv(1, ["paper"], 8.0, config={"scale": 3.0}).core.scale == 3.0
    assert R.ResidualVecEnv(1, ["paper"], config=DEFAULT_CONFIG).core.config is DEFAULT_CONFIG
    env.seed(4)
    obs = env.reset()
    twin = CableRobotResidualVectorEnv(
        2, SHORT, ResidualConfig(scale=8.0), TaskParams(), autoreset_mode=AutoresetMode.SAME_STEP
    )
    np.testing.assert_array_equal(obs, twin.reset(seed=[4, 5])[0])
    # Stepped before any action: no residual, as a zero action.
    t0 = time.perf_counter()
    first = env.step_wait()[0]
    ends, elapsed = 0, time.perf_counter() - t0
    np.testing.assert_array_equal(first, twin.step(np.zeros((2, 3)))[0])
    for _ in range(50):
        a = np.full((2, 3), 0.25, dtype=np.float32)
        t0 = time.perf_counter()
        env.step_async(a)
        obs, rewards, dones, infos = env.step_wait()
        elapsed += time.perf_counter() - t0
        t_obs, t_rew, term, trunc, t_info = twin.step(a)
        assert rewards.dtype == np.float32
        np.testing.assert_array_equal(rewards, t_rew.astype(np.float32))
        np.testing.assert_array_equal(dones, term | trunc)
        np.testing.assert_array_equal(obs, t_obs)
        for i in range(2):
            if dones[i]:
                ends += 1
                np.testing.assert_array_equal(
                    infos[i]["terminal_observation"], t_info["final_obs"][i]
                )
                assert infos[i]["TimeLimit.truncated"] is bool(trunc[i] and not term[i])
            else:
                assert infos[i] == {}
    assert ends >= 2 and 0.0 < env.env_time <= elapsed  # time spent inside step_wait


def test_sb3_adapter_attribute_interface():
    env = R.ResidualVecEnv(3, ["paper"])
    assert env.get_attr("render_mode") == [None, None, None]
    assert env.get_attr("num_envs", indices=1) == [3]
    assert env.get_attr("num_envs", indices=[0, 2]) == [3, 3]
    env.set_attr("marker", 5)
    assert env.marker == 5
    assert env.env_is_wrapped(object) == [False] * 3
    assert env.env_is_wrapped(object, indices=[1]) == [False]
    with pytest.raises(AttributeError, match="has no per-env method 'render'"):
        env.env_method("render")
    env.close()


def _model(algo: str, config=None):
    from stable_baselines3 import PPO, SAC, TD3

    env = R.ResidualVecEnv(1, ["paper"], config=config)
    kwargs = {"policy_kwargs": {"net_arch": [4]}, "seed": 0, "device": "cpu"}
    if algo == "ppo":
        return PPO("MlpPolicy", env, n_steps=8, batch_size=8, **kwargs)
    return {"sac": SAC, "td3": TD3}[algo]("MlpPolicy", env, buffer_size=10, **kwargs)


def test_zero_last_layer_zeroes_each_algorithms_output_head():
    sac, td3, ppo = _model("sac"), _model("td3"), _model("ppo")
    R.zero_last_layer(sac, log_std=-2.0)
    for layer in (sac.actor.mu, sac.actor.log_std):
        assert not layer.weight.abs().sum()
    assert sac.actor.log_std.bias.tolist() == [-2.0] * 3 and not sac.actor.mu.bias.abs().sum()
    R.zero_last_layer(td3)
    for actor in (td3.actor, td3.actor_target):
        last = actor.mu[-2]  # the last Linear, before the tanh
        assert not last.weight.abs().sum() and not last.bias.abs().sum()
    R.zero_last_layer(ppo)
    assert not ppo.policy.action_net.weight.abs().sum()
    assert not ppo.policy.action_net.bias.abs().sum()
    default = _model("sac")
    R.zero_last_layer(default)
    assert default.actor.log_std.bias.tolist() == [-1.5] * 3
    with pytest.raises(TypeError, match=r"^unsupported model type str$"):
        R.zero_last_layer("sac")


def test_zero_last_layer_starts_sac_and_ppo_with_gsde_at_the_base_law():
    from stable_baselines3 import PPO, SAC

    env = R.ResidualVecEnv(1, ["paper"])
    kwargs = {"seed": 0, "device": "cpu", "use_sde": True}  # SB3 edits policy_kwargs in place
    for model in (SAC("MlpPolicy", env, buffer_size=10, policy_kwargs={"net_arch": [4]}, **kwargs),
                  PPO("MlpPolicy", env, n_steps=8, batch_size=8, policy_kwargs={"net_arch": [4]},
                      **kwargs)):  # fmt: skip
        before = model.policy.log_std.detach().clone() if isinstance(model, PPO) else None
        R.zero_last_layer(model)
        obs = np.random.default_rng(0).normal(size=(5, *env.observation_space.shape))
        action, _ = model.predict(obs.astype(np.float32), deterministic=True)
        assert not np.abs(action).sum()  # the base law, exactly
        if before is not None:  # the exploration matrix keeps SB3's start
            assert model.policy.log_std.detach().equal(before)


class Constant:
    """A model whose deterministic action is fixed; it records what it saw."""

    def __init__(self, action, config=None):
        self.action = np.asarray(action, dtype=np.float32)
        self.seen = []
        if config is not None:
            self.residual_config = config

    def predict(self, obs, deterministic=True):
        self.seen.append((np.array(obs), deterministic))
        return np.tile(self.action, (len(obs), 1)), None


def test_residual_policy_adds_its_model_action_to_msmc():
    model = Constant([0.5, -0.5, 0.0], {"residual_scale": 10.0})
    policy = R.ResidualPolicy(model, P, DT)
    assert policy.privileged is False and policy.name == "residual"
    policy.reset()  # before any robot is known: none
    assert policy.num_envs == 0 and policy.core.num_envs == 0
    assert policy.config == ResidualConfig(scale=10.0)
    assert R.ResidualPolicy(model, P, DT, scale=3.0).config.scale == 3.0
    given = R.ResidualPolicy(model, P, DT, 3.0, "mine", DEFAULT_CONFIG)
    assert given.config == replace(DEFAULT_CONFIG, scale=3.0) and given.name == "mine"
    assert R.ResidualPolicy(model, P, DT, config=DEFAULT_CONFIG).config is DEFAULT_CONFIG
    env = CableRobotVectorEnv(2, scenario="paper")
    obs, _ = env.reset(seed=[0, 1])
    msmc = make_policy("msmc", params=P, dt=DT)
    force, o = msmc.desired_force(obs, np.ones(2, dtype=bool))
    expected = msmc.tension_action(o["position"], force + 10.0 * np.array([0.5, -0.5, 0.0]))
    np.testing.assert_array_equal(policy.predict(obs, deterministic=False), expected)
    assert policy.num_envs == 2 and model.seen[-1][1] is False
    # the network sees one block of INFERENCE_ROWS rows: the two robots, then the last
    # one repeated (a robot's action does not depend on what shares its batch)
    block = model.seen[-1][0]
    assert block.shape == (R.INFERENCE_ROWS, 28)
    np.testing.assert_array_equal(block[2:], np.repeat(block[1:2], R.INFERENCE_ROWS - 2, 0))
    np.testing.assert_array_equal(policy.last_feasible, msmc.last_feasible)
    single = R.ResidualPolicy(Constant([0.0, 0.0, 0.0]), P, DT)
    action = single.predict(obs[0])
    assert action.shape == (4,) and single.num_envs == 1
    assert single.model.seen[-1][1] is True  # deterministic unless asked otherwise
    np.testing.assert_array_equal(action, make_policy("msmc", params=P, dt=DT).predict(obs[0]))
    single.reset(3)
    assert single.num_envs == 3 and single.core.num_envs == 3
    single.reset()
    assert single.num_envs == 3
    single.predict(obs[:2])  # fewer robots than before: a restart for two
    assert single.num_envs == 2 and single.core.num_envs == 2


def test_residual_policy_keeps_its_state_across_steps_of_a_large_batch():
    """Robot counts are compared by value (300 robots: beyond small-integer identity)."""
    tau = 0.05
    policy = R.ResidualPolicy(
        Constant([0.5, 0.0, 0.0]), P, DT, config=ResidualConfig(filter_tau=tau)
    )
    obs, _ = CableRobotVectorEnv(1, scenario="paper").reset(seed=0)
    batch = np.repeat(obs, 300, axis=0)
    policy.predict(batch)
    policy.predict(batch)
    beta = math.exp(-DT / tau)
    np.testing.assert_allclose(policy.core.residual[:, 0], 0.5 * (1 - beta**2), rtol=1e-12)


def test_algorithm_names():
    from stable_baselines3 import PPO, SAC, TD3

    assert [R.algorithm_class(a) for a in R.ALGORITHMS] == [SAC, TD3, PPO]
    with pytest.raises(ValueError, match=r"^unknown algorithm 'dqn'; use one of sac, td3, ppo$"):
        R.algorithm_class("dqn")


def _zip(path, entries: dict[str, bytes]):
    with zipfile.ZipFile(path, "w") as z:
        for name, data in entries.items():
            z.writestr(name, data)
    return path


@pytest.mark.parametrize(
    ("data", "algo"),
    [
        ({"policy_class": {"__module__": "stable_baselines3.sac.policies"}}, "sac"),
        ({"policy_class": {"__module__": "stable_baselines3.td3.policies"}}, "td3"),
        ({"policy_class": {"__module__": "x.ppo"}}, "ppo"),
        ({"policy_class": {"__module__": "common", "k": "ActorCriticPolicy"}}, "ppo"),
    ],
)
def test_model_algorithm_reads_the_policy_module(tmp_path, data, algo):
    assert R.model_algorithm(_zip(tmp_path / "m.zip", {"data": json.dumps(data)})) == algo


@pytest.mark.parametrize(
    ("entries", "needle"),
    [
        (None, "not a Stable-Baselines3 model file"),
        ({"other": b"x"}, "not a Stable-Baselines3 model file"),
        ({"data": b"{nope"}, "malformed model: its 'data' entry is not JSON"),
        ({"data": b"[1, 2]"}, "has no policy_class table"),
        ({"data": b'{"policy_class": 3}'}, "has no policy_class table"),
        ({"data": b'{"policy_class": {"__module__": "a.dqn"}}'}, "cannot tell which algorithm"),
        ({"data": b"{}"}, "cannot tell which algorithm"),
    ],
)
def test_model_algorithm_errors_are_one_line(tmp_path, entries, needle):
    path = tmp_path / "m.zip"
    if entries is None:
        path.write_bytes(b"not a zip")
    else:
        _zip(path, entries)
    with pytest.raises(ValueError, match=f"^{re.escape(str(path))}: ") as info:
        R.model_algorithm(path)
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_first_line_of_an_exception():
    from agents.model_files import first_line

    assert first_line(RuntimeError("Error: bad thing\nmore")) == "RuntimeError: bad thing"
    assert first_line(KeyError()) == "KeyError"
    assert first_line(ValueError("  two\nlines")) == "ValueError: two"
    assert first_line(OSError("error:")) == "OSError"


@pytest.fixture(scope="module")
def saved_ppo(tmp_path_factory):
    model = _model("ppo", config={"history": 1})
    model.residual_config = {"residual_scale": 6.0, "residual": {"history": 1}}
    path = tmp_path_factory.mktemp("m") / "ppo.zip"
    model.save(path)
    return path


def test_load_residual_policy_restores_the_saved_task(saved_ppo, tmp_path):
    policy = R.load_residual_policy(saved_ppo, P, DT)
    assert policy.config == ResidualConfig(scale=6.0, history=1)
    assert R.load_residual_policy(saved_ppo, P, DT, scale=2.0).config.scale == 2.0
    bare = _model("ppo")  # saved without a task: the legacy one at 20 N per unit
    bare.save(tmp_path / "bare.zip")
    assert R.load_residual_policy(tmp_path / "bare.zip", P, DT).config == LEGACY_CONFIG


def test_load_refuses_missing_damaged_and_mismatched_models(tmp_path, saved_ppo):
    with pytest.raises(ValueError, match=r"^model file not found: "):
        R.load_residual_policy(tmp_path / "none.zip", P, DT)
    with zipfile.ZipFile(saved_ppo) as z:
        entries = {n: z.read(n) for n in z.namelist()}
    pth = next(n for n in entries if n.endswith(".pth"))
    broken = _zip(tmp_path / "b.zip", {**entries, pth: b"garbage"})
    with pytest.raises(ValueError, match=f"{pth} inside the model is damaged \\(") as info:
        R.load_residual_policy(broken, P, DT)
    assert str(info.value).startswith(f"{broken}: ")
    bad_data = json.loads(entries["data"])
    del bad_data["observation_space"]  # SB3 refuses to load without it
    unloadable = _zip(tmp_path / "u.zip", {**entries, "data": json.dumps(bad_data)})
    with pytest.raises(ValueError, match="cannot load the ppo model") as info:
        R.load_residual_policy(unloadable, P, DT)
    assert "\n" not in str(info.value)
    # The task saved with the model is one of 34 observations; a 28-entry one is refused.
    legacy = dict(json.loads(entries["data"]))
    legacy["residual_config"] = {"residual_scale": 6.0}
    other = _zip(tmp_path / "o.zip", {**entries, "data": json.dumps(legacy)})
    with pytest.raises(ValueError, match=r"observations \(34,\) and actions \(3,\); the ") as info:
        R.load_residual_policy(other, P, DT)
    assert "observations (28,) and actions (3,)" in str(info.value)
    # And a 28-entry model under a saved task of 34 entries.
    bare = tmp_path / "bare.zip"
    _model("ppo").save(bare)
    with zipfile.ZipFile(bare) as z:
        small = {n: z.read(n) for n in z.namelist()}
    data = dict(json.loads(small["data"]))
    data["residual_config"] = {"residual_scale": 6.0, "residual": {"history": 1}}
    wider = _zip(tmp_path / "w.zip", {**small, "data": json.dumps(data)})
    with pytest.raises(ValueError, match=r"observations \(28,\) and actions \(3,\); the "):
        R.load_residual_policy(wider, P, DT)


def test_weights_check_reads_every_pth_entry(tmp_path):
    import torch

    buf = io.BytesIO()
    torch.save({"w": torch.zeros(2)}, buf)
    good = _zip(tmp_path / "g.zip", {"a.pth": buf.getvalue(), "notes.txt": b"not a tensor"})
    R._check_weights(good)  # the text entry is not a weights file
    bad = _zip(tmp_path / "b.zip", {"a.pth": buf.getvalue(), "z.pth": b"\x00"})
    with pytest.raises(ValueError, match=r"z\.pth inside the model is damaged \(\w+\)$"):
        R._check_weights(bad)
    # A pickle of arbitrary objects is not a weights file: refused, never unpickled.
    other = io.BytesIO()
    torch.save({"when": datetime.date(2000, 1, 1)}, other)
    code = _zip(tmp_path / "c.zip", {"a.pth": other.getvalue()})
    with pytest.raises(ValueError, match=r"a\.pth inside the model is damaged"):
        R._check_weights(code)
