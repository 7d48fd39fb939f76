"""Many scenarios in one vector env: each robot and each scenario's result as if alone.

The evaluator puts every (scenario, seed) of scenarios that share the nominal plant, dt,
substeps and episode length into one env, robot i running the i-th scenario of a
per-robot list. Each robot must then be, bit for bit, the robot of its scenario's own
env with its seed, and each scenario's metrics those of its rollout alone: noisy,
Dryden, Kaimal, ladder-level, mass-mismatched and generator scenarios side by side,
robots that fail early among them, for observation-only and privileged policies.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import cable_env  # noqa: F401  (registers CableRobot-v0)
from cable_env.bench import running
from cable_env.bench.evaluation import _rollout_many, batches, evaluate, rollout
from cable_env.bench.policies import make_policy
from cable_env.preview import wind_series
from cable_env.scenarios import get_scenario, resolve_scenario
from cable_env.vector_env import CableRobotVectorEnv

# A generator's gusts start within [1, d − 3] s and its ramps within [0, d − 6] s: 6 s is
# the shortest episode it can draw; the others are cut to it so that all share one env.
GENERATOR_DURATION = 6.0
LEADERBOARD = Path(__file__).resolve().parent.parent / "leaderboard"
MIXED = (
    "sensor-noise",
    "dryden-moderate",
    "kaimal-crosswind",
    "gust@8",
    "mass@25",
    "random-gusts",
)


def short(names, duration):
    return [dataclasses.replace(get_scenario(n), duration=duration) for n in names]


def build(name, spec):
    return make_policy(name, spec.nominal, spec.plant.dt, true_params=spec.plant)


def per_scenario(name, specs, seeds):
    """Each scenario alone, with a policy built for it (as the leaderboard used to)."""
    return {
        spec.name: evaluate(build(name, spec), [spec], seeds).to_json()["per_seed"][spec.name]
        for spec in specs
    }


def assert_identical(batched, alone):
    """Every metric of every seed equal, exactly (a NaN would be unequal too)."""
    assert batched.keys() == alone.keys()
    for name, metrics in alone.items():
        assert batched[name].keys() == metrics.keys()
        for metric, values in metrics.items():
            assert batched[name][metric] == values, (name, metric)


# ------------------------------------------------------------------------ the env layer
def test_robot_i_of_a_per_robot_env_is_a_single_env_of_scenario_i():
    names = ["sensor-noise", "dryden-moderate", "kaimal-crosswind", "random-gusts", "gust@8"]
    seeds = [3, 0, 7, 5, 3]
    envs = CableRobotVectorEnv(
        len(names), scenario=names, autoreset_mode=AutoresetMode.DISABLED,
        per_robot_scenarios=True,
    )  # fmt: skip
    singles = [gym.make("CableRobot-v0", scenario=n) for n in names]
    vobs, vinfo = envs.reset(seed=seeds)
    for i, env in enumerate(singles):
        obs, info = env.reset(seed=seeds[i])
        np.testing.assert_array_equal(vobs[i], obs)
        assert envs.params[i] == env.unwrapped.params
    rng = np.random.default_rng(0)
    for _ in range(40):
        actions = np.clip(-0.78 + 0.1 * rng.standard_normal((len(names), 4)), -1, 1)
        vobs, vrew, vterm, vtrunc, vinfo = envs.step(actions)
        for i, env in enumerate(singles):
            obs, rew, term, trunc, info = env.step(actions[i])
            np.testing.assert_array_equal(vobs[i], obs)
            assert (vrew[i], vterm[i], vtrunc[i]) == (rew, term, trunc)
            for key in ("q", "qd", "tensions", "wind_velocity", "wind_force"):
                np.testing.assert_array_equal(vinfo[key][i], info[key])


def test_a_per_robot_list_of_another_length_is_refused_in_one_line():
    message = r"^per_robot_scenarios: expected a list of 3 scenarios \(one per robot\), got 2$"
    with pytest.raises(ValueError, match=message):
        CableRobotVectorEnv(3, scenario=["paper", "eog"], per_robot_scenarios=True)
    envs = CableRobotVectorEnv(2, scenario=["paper", "eog"], per_robot_scenarios=True)
    with pytest.raises(ValueError, match=r"expected a list of 2 scenarios .*, got 3$"):
        envs.reset(seed=0, options={"scenario": ["eog", "paper", "eog"]})
    assert envs.scenarios == (None, None)  # refused before anything changed
    envs.reset(seed=0, options={"scenario": ["eog", "paper"]})  # a new assignment
    assert [s.name for s in envs.scenarios] == ["eog", "paper"]


def test_start_positions_are_checked_against_each_robot_s_frame():
    paper = get_scenario("paper")
    narrow = dataclasses.replace(
        paper, name="narrow", plant=dataclasses.replace(paper.plant, frame_length=18.0)
    )
    envs = CableRobotVectorEnv(2, scenario=[paper, narrow], per_robot_scenarios=True)
    inside_both = np.array([[10.0, 6.0, 5.0], [10.0, 6.0, 5.0]])
    envs.reset(seed=0, options={"q0": inside_both})
    outside_narrow = np.array([[10.0, 6.0, 5.0], [19.0, 6.0, 5.0]])
    with pytest.raises(ValueError, match=r"outside the frame \(0, \[18\.0, 12\.0, 10\.0\]\) m"):
        envs.reset(seed=0, options={"q0": outside_narrow})
    # the same start for robot 0 alone (the wide frame) is fine
    envs.reset(seed=0, options={"q0": outside_narrow[::-1].copy()})


def test_wind_series_of_a_per_seed_list_is_each_single_call():
    specs = short(["dryden-moderate", "kaimal-crosswind", "random-gusts", "paper"], 6.0)
    seeds = [3, 0, 5, 3]
    winds, drawn = wind_series(specs, seeds)
    for i, (spec, seed) in enumerate(zip(specs, seeds, strict=True)):
        alone, (one,) = wind_series(spec, [seed])
        np.testing.assert_array_equal(winds[i], alone[0])
        assert drawn[i] == one
    with pytest.raises(
        ValueError, match=r"^wind_series: 4 scenarios for 2 seeds; give one per seed$"
    ):
        wind_series(specs, [0, 1])


# ----------------------------------------------------------------------- the evaluator
@pytest.mark.parametrize("name", ["msmc", "oracle"])
def test_batched_evaluate_equals_every_scenario_alone(name):
    specs = short(MIXED, GENERATOR_DURATION)
    seeds = [0, 4]
    assert batches(specs, len(seeds)) == [list(range(len(specs)))]  # one env
    # one policy built for the first scenario: a privileged one takes every robot's
    # true plant (mass@25's, the generator's draws) from prepare, not from true_params
    batched = evaluate(build(name, specs[0]), specs, seeds).to_json()["per_seed"]
    assert_identical(batched, per_scenario(name, specs, seeds))


def test_batched_mpc_oracle_equals_every_scenario_alone():
    specs = short(["sensor-noise", "kaimal-crosswind", "gust@8", "mass@25"], 0.5)
    batched = evaluate(build("mpc-oracle", specs[0]), specs, [1, 2]).to_json()["per_seed"]
    assert_identical(batched, per_scenario("mpc-oracle", specs, [1, 2]))


def test_each_rollout_of_a_batch_is_the_scenario_s_own_rollout():
    specs = short(["dryden-moderate", "sensor-noise", "strong-gust"], 3.0)
    seeds = [4, 1]  # dryden-moderate cut to 3 s fails seed 4 early
    many = _rollout_many(build("msmc", specs[0]), specs, seeds, True, [None] * len(specs))
    assert many[0].metrics[0]["failure_rate"] == 1.0 and many[0].steps[0] < 300
    for spec, done in zip(specs, many, strict=True):
        alone = rollout(build("msmc", spec), spec, seeds, record=True)
        assert done.scenario == alone.scenario and done.seeds == alone.seeds
        np.testing.assert_array_equal(done.steps, alone.steps)
        assert done.metrics == alone.metrics
        for a, b in zip(done.traces, alone.traces, strict=True):
            np.testing.assert_array_equal(a.error, b.error)
            np.testing.assert_array_equal(a.tensions_cmd, b.tensions_cmd)
            np.testing.assert_array_equal(a.saturated, b.saturated)
        assert done.record.keys() == alone.record.keys()
        for key, series in alone.record.items():
            np.testing.assert_array_equal(done.record[key], series)


def test_scenarios_are_grouped_by_what_an_env_shares_and_cut_into_batches():
    a, b, c, d = short(["paper", "eog", "gust@8", "sensor-noise"], 1.0)
    longer = dataclasses.replace(get_scenario("eog"), name="eog-2s", duration=2.0)
    specs = [a, longer, b, c, d]
    assert batches(specs, 5) == [[0, 2, 3, 4], [1]]
    assert batches(specs, 5, batch=10) == [[0, 2], [3, 4], [1]]
    assert batches(specs, 5, batch=3) == [[0], [2], [3], [4], [1]]  # whole scenarios
    result = evaluate(build("pd", a), specs, [0], batch=2)
    assert [s.name for s in result.scenarios] == [s.name for s in specs]  # their order
    with pytest.raises(ValueError, match=r"^batch must be a positive number of robots, got 0$"):
        evaluate(build("pd", a), specs, [0], batch=0)


class Hostile:
    """A policy that raises if it is ever given a non-finite observation or state (the
    info's; a storm's wind force may overflow from the start), and returns NaN for every
    robot whose observation repeats the one of its previous call (an ended episode's
    held observation: a live robot's never repeats exactly)."""

    def __init__(self, inner):
        self.inner = inner
        self.privileged = bool(getattr(inner, "privileged", False))
        self.previous = None
        self.repeated = 0

    def reset(self, num_envs=None):
        self.inner.reset(num_envs)
        self.previous = None

    def prepare(self, scenario, seeds, plants=None):
        self.inner.prepare(scenario, seeds, plants=plants)

    def predict(self, obs, deterministic=True, episode_start=None, info=None):
        given = [obs, *(info[key] for key in ("q", "qd", "tensions") if info is not None)]
        if not all(np.isfinite(v).all() for v in given):
            raise AssertionError("the policy was given a non-finite observation or state")
        action = np.array(self.inner.predict(obs, deterministic, episode_start, info))
        if self.previous is not None:
            same = (obs == self.previous).all(axis=1)
            action[same] = np.nan
            self.repeated += int(same.sum())
        self.previous = obs.copy()
        return action

    @property
    def last_feasible(self):
        return self.inner.last_feasible


# Calm, then at 0.5 s a gust of 1e100 m/s: the payload is blown out of the frame and its
# state, stepped on after the episode's end (no autoreset), is soon not finite.
STORM = (
    'name = "storm"\nduration = 1.0\ntrajectory = "hover"\n'
    "[trajectory_params]\ncentre = [10.0, 6.0, 5.0]\n"
    "[[wind.gust]]\nstart = 0.5\nperiod = 0.2\namplitude = 1e100\n"
)


@pytest.mark.parametrize("name", ["msmc", "oracle"])
def test_a_diverged_robot_neither_reaches_the_policy_nor_perturbs_the_others(name, write_toml):
    storm = resolve_scenario(str(write_toml(STORM)))
    specs = [*short(["paper"], 1.0), storm, *short(["dryden-moderate"], 1.0)]
    seeds = [0, 1]
    envs = CableRobotVectorEnv(1, scenario=storm, autoreset_mode=AutoresetMode.DISABLED)
    envs.reset(seed=0)
    for _ in range(60):
        *_, info = envs.step(np.zeros((1, 4)))
    assert not np.isfinite(info["q"]).all()  # (its observation reads 0 there)
    policy = Hostile(build(name, specs[0]))
    batched = evaluate(policy, specs, seeds).to_json()["per_seed"]
    assert policy.repeated > 0  # the storm's robots were held, and sent NaN back
    assert batched["storm"]["failure_rate"] == [1.0, 1.0]
    alone = per_scenario(name, [specs[0], specs[2]], seeds)
    assert_identical({k: v for k, v in batched.items() if k != "storm"}, alone)


def test_a_robot_sent_to_the_lower_bounds_does_not_perturb_the_others():
    specs = short(["strong-gust", "paper", "kaimal-crosswind"], 2.0)
    seeds = [0, 3]

    class DropFirst:  # the first scenario's robots (scenario-major) get T_min
        privileged = False

        def __init__(self):
            self.inner = build("msmc", specs[0])

        def reset(self, num_envs=None):
            self.inner.reset(num_envs)

        def predict(self, obs, deterministic=True, episode_start=None, info=None):
            action = np.array(self.inner.predict(obs, deterministic, episode_start, info))
            action[: len(seeds)] = -1.0
            return action

    batched = evaluate(DropFirst(), specs, seeds).to_json()["per_seed"]
    assert batched["strong-gust"]["failure_rate"] == [1.0, 1.0]
    alone = per_scenario("msmc", specs[1:], seeds)
    assert_identical({k: v for k, v in batched.items() if k != "strong-gust"}, alone)


# --------------------------------------------------------------------- the commands
def test_evaluate_policy_builds_one_policy_per_batch_and_counts_its_scenarios():
    specs = short(["paper", "eog", "gust@8"], 0.3)
    built, updates = [], []

    def factory(name, params, dt, **kwargs):
        built.append(kwargs["true_params"])
        return make_policy(name, params, dt, **kwargs)

    class Bar:
        def update(self, n):
            updates.append(n)

    result = running.evaluate_policy("pd", specs, [0, 1], factory, None, "tuned", bar=Bar())
    assert built == [specs[0].plant] and updates == [3]
    assert [s.name for s in result.scenarios] == ["paper", "eog", "gust@8"]


def test_a_failing_batch_names_its_scenarios_and_the_policy(monkeypatch):
    specs = short(["paper", "eog", "gust@8"], 0.3)

    def exploding(policy, group, seeds, **kwargs):
        raise ValueError("the solver gave up")

    monkeypatch.setattr(running, "evaluate", exploding)
    with pytest.raises(
        ValueError, match=r"^scenarios 'paper' … 'gust@8' \(a batch of 3\) \(pd\): the solver"
    ):
        running.evaluate_policy("pd", specs, [0], make_policy, None, "tuned")

    def metric(policy, group, seeds, **kwargs):
        raise ValueError("scenario 'eog' seed 0: metric rmse_m is nan")

    monkeypatch.setattr(running, "evaluate", metric)
    with pytest.raises(ValueError, match=r"^scenario 'eog' \(pd\) seed 0: metric rmse_m is nan$"):
        running.evaluate_policy("pd", specs, [0], make_policy, None, "tuned")


@pytest.mark.parametrize("name", ["mpc", "residual-mpc"])
def test_mpc_skips_every_qp_of_a_held_robot_and_scores_the_same(write_toml, monkeypatch, name):
    """Also as a residual's base: the residual passes the held robots on to its mpc."""
    from baselines.box_qp import DaqpBatch

    storm = resolve_scenario(str(write_toml(STORM)))
    specs = [*short(["paper"], 1.0), storm]
    seeds = [0, 1]
    solved_rows = []
    solve = DaqpBatch.solve

    def counting(self, hess, grad, lo, hi, rows=None):
        solved_rows.extend(np.asarray(rows).tolist())
        return solve(self, hess, grad, lo, hi, rows)

    monkeypatch.setattr(DaqpBatch, "solve", counting)
    work = {}
    model = {"model": str(LEADERBOARD / "residual_mpc_ppo.zip")} if name != "mpc" else {}
    for held in (True, False):
        policy = make_policy(name, specs[0].nominal, specs[0].plant.dt, **model)
        mpc = policy if name == "mpc" else policy.core.base.policy
        if not held:
            policy.hold = None  # the evaluator then does not tell it
        solved_rows.clear()
        runs = _rollout_many(policy, specs, seeds, False, [None] * len(specs))
        steps = np.concatenate([r.steps for r in runs])
        qps = mpc.unconstrained_steps + np.bincount(solved_rows, minlength=len(steps))
        work[held] = runs, steps, qps
    (skipping, steps, qps), (full, _, qps_all) = work[True], work[False]
    assert (steps[2:] < steps[:2]).all()  # the storm's robots failed, the others ran on
    np.testing.assert_array_equal(qps, steps)  # one QP per step lived, none while held
    np.testing.assert_array_equal(qps_all, np.full(4, steps.max()))
    for a, b in zip(skipping, full, strict=True):
        assert a.metrics == b.metrics
        for x, y in zip(a.traces, b.traces, strict=True):
            np.testing.assert_array_equal(x.tensions_cmd, y.tensions_cmd)
