"""The evaluator against a scripted policy whose commands are known in advance.

A square wave between two tension levels (with one cable sent to its lower bound, and
beyond it, on a fixed pattern) drives a payload hanging at the frame centre in calm air.
Everything the evaluator reports about tensions is then known without running it: the
commands (the action map of the env docstring), the applied tensions (the exact
first-order winch lag from the analytic static tensions), the total variation, the
saturation and clipping fractions, and the cable energy from the recorded states. The
CLI's ``overall`` entry must pool every episode of every scenario.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cable_env  # also registers CableRobot-v0
from cable_env.bench.evaluation import evaluate, rollout
from cable_env.scenarios import resolve_scenario
from cable_env.sim.params import PlantParams

ROOT = Path(__file__).resolve().parent.parent
P = PlantParams()
DT, TAU = P.dt, P.actuator_tau  # s
STEPS = 100  # a 1 s scenario
HIGH, LOW = 36.0, 26.0  # N, around the 31.09 N that hold the payload at the centre
HALF_PERIOD = 10  # steps per level of the square wave
PULLEYS = np.array([[0.0, 0.0, 10.0], [20.0, 0.0, 10.0], [20.0, 12.0, 10.0], [0.0, 12.0, 10.0]])
CENTRE = np.array([10.0, 6.0, 5.0])
# At the centre all four cables have elevation sin θ = 5/√161: 4 T sin θ = m g.
T_STATIC = P.mass * P.gravity * math.sqrt(161.0) / 20.0

HOVER = (
    'name = "{name}"\nduration = 1.0\ntrajectory = "hover"\n'
    "[trajectory_params]\ncentre = [10.0, 6.0, 5.0]\n[wind]\nbase = {base}\n"
)


def to_action(tension: float) -> float:
    return 2.0 * (tension - P.tension_min) / (P.tension_max - P.tension_min) - 1.0


def scripted_actions(steps: int = STEPS) -> np.ndarray:
    """(steps, 4) float32 actions: the square wave; cable 3 (index 2) at −1 every 8th step
    (its bound, exactly) and at −1.3 four steps later (beyond it: clipped by the env)."""
    k = np.arange(steps)
    level = np.where((k // HALF_PERIOD) % 2 == 0, HIGH, LOW)
    actions = np.repeat(to_action(level)[:, None], 4, axis=1)
    actions[k % 8 == 0, 2] = -1.0
    actions[k % 8 == 4, 2] = -1.3
    return actions.astype(np.float32)


class SquareWave:
    """A policy that ignores its observations and plays :func:`scripted_actions`."""

    def __init__(self) -> None:
        self.actions = scripted_actions()
        self.k = 0

    def reset(self, num_envs: int | None = None) -> None:
        self.n = num_envs or 1
        self.k = 0

    def predict(self, obs, deterministic=True, episode_start=None, info=None):
        action = np.repeat(self.actions[min(self.k, STEPS - 1)][None], len(obs), axis=0)
        self.k += 1
        return action


def expected_commands() -> np.ndarray:
    """Tension mode: T_cmd = T_min + (a + 1)/2 (T_max − T_min), a clipped into [−1, 1]."""
    a = np.clip(scripted_actions().astype(float), -1.0, 1.0)
    return P.tension_min + 0.5 * (a + 1.0) * (P.tension_max - P.tension_min)


def expected_applied(cmd: np.ndarray) -> np.ndarray:
    """T' = (T_cmd − T)/τ from T(0) = the static tensions, exactly over each held step."""
    decay = math.exp(-DT / TAU)
    out, t = np.empty_like(cmd), np.full(4, T_STATIC)
    for k in range(len(cmd)):
        t = cmd[k] + (t - cmd[k]) * decay
        out[k] = t
    return out


@pytest.fixture
def scripted_run(write_toml):
    path = write_toml(HOVER.format(name="still-centre", base=0.0))
    return rollout(SquareWave(), str(path), seeds=[0, 1], record=True)


def test_commanded_and_applied_tensions_are_recorded_apart(scripted_run):
    cmd, applied = expected_commands(), expected_applied(expected_commands())
    assert (scripted_run.steps == STEPS).all()
    for trace in scripted_run.traces:
        np.testing.assert_allclose(trace.previous_cmd, T_STATIC, rtol=1e-12)
        np.testing.assert_allclose(trace.tensions_cmd, cmd, atol=1e-9)
        np.testing.assert_allclose(trace.tensions, applied, atol=1e-9)
        # The lag makes them differ by newtons, so a swap of the two cannot pass.
        assert np.abs(trace.tensions - trace.tensions_cmd).max() > 5.0
    np.testing.assert_allclose(scripted_run.record["tensions_cmd"][:, 0], cmd, atol=1e-9)
    np.testing.assert_allclose(scripted_run.record["tensions"][:, 0], applied, atol=1e-9)


def test_tension_metrics_match_the_hand_count(scripted_run):
    cmd = expected_commands()
    level = np.where((np.arange(-1, STEPS + 1) // HALF_PERIOD) % 2 == 0, HIGH, LOW)
    # Total variation by hand. Cables 1, 2, 4: up from the static tensions, then nine
    # switches of HIGH − LOW. Cable 3 leaves its level for 5 N at k = 0, 4, …, 96 and
    # comes back; of the other switches (k = 10, 20, …, 90) those at k = 20, 40, 60, 80
    # fall on a 5 N step and the rest (k = 10, 30, 50, 70, 90) are plain.
    regular = (HIGH - T_STATIC) + 9 * (HIGH - LOW)
    bound = P.tension_min
    third = (T_STATIC - bound) + (level[2] - bound)
    third += sum((level[k] - bound) + (level[k + 2] - bound) for k in range(4, STEPS, 4))
    third += 5 * (HIGH - LOW)
    jumps = 3 * regular + third
    np.testing.assert_allclose(
        np.abs(np.diff(np.vstack([np.full(4, T_STATIC), cmd]), axis=0)).sum(), jumps, rtol=1e-6
    )
    tv = jumps / (STEPS * DT)
    # Cable 3 at its bound on every 4th step (25 of 400 commands); clipped on 12 steps.
    saturation = 25 / (4 * STEPS)
    clipped = 12 / STEPS
    for m in scripted_run.metrics:
        assert m["tension_tv_n_per_s"] == pytest.approx(tv, rel=1e-6)  # float32 actions
        assert m["saturation_fraction"] == pytest.approx(saturation, abs=1e-12)
        assert m["clipped_fraction"] == pytest.approx(clipped, abs=1e-12)
        assert m["tension_min_n"] == pytest.approx(expected_applied(cmd).min(), abs=1e-9)
        assert m["failure_rate"] == 0.0


def test_cable_energy_is_the_integral_of_tension_times_length_rate(scripted_run):
    rec = scripted_run.record
    for i, m in enumerate(scripted_run.metrics):
        q, qd, tension = rec["q"][:, i], rec["qd"][:, i], rec["tensions"][:, i]
        rel = q[:, None, :] - PULLEYS[None]  # (K, 4, 3): from pulley k to the payload
        length_rate = np.einsum("kcj,kj->kc", rel, qd) / np.linalg.norm(rel, axis=2)
        energy = np.abs(tension * length_rate).sum() * DT
        assert energy > 1e-3  # the square wave moves the payload
        assert m["cable_energy_j"] == pytest.approx(energy, rel=1e-9)


def test_evaluate_pools_overall_over_every_scenario(write_toml):
    calm = write_toml(HOVER.format(name="calm-centre", base=0.0), "calm.toml")
    windy = write_toml(HOVER.format(name="windy-centre", base=6.0), "windy.toml")
    result = evaluate(SquareWave(), [str(calm), str(windy)], seeds=[0, 1])
    values = [v for name in ("calm-centre", "windy-centre") for v in per_seed(result, name)]
    assert len(values) == 4 and result.episodes == 4
    assert abs(values[0] - values[2]) > 1e-3  # the wind changes the error
    assert result.overall["rmse_m"]["mean"] == pytest.approx(np.mean(values), rel=1e-12)
    assert result.overall["rmse_m"]["std"] == pytest.approx(np.std(values, ddof=1), rel=1e-9)
    assert [m["rmse_m"] for m in result.per_episode] == values


def per_seed(result, name: str) -> list[float]:
    data = result if isinstance(result, dict) else result.to_json()
    return list(data["per_seed"][name]["rmse_m"])


def test_evaluate_resolves_each_scenario_once_and_passes_the_object_down(write_toml, monkeypatch):
    from cable_env.bench import audit, evaluation

    path = str(write_toml(HOVER.format(name="still-centre", base=0.0)))
    resolved, seen = [], []
    real = evaluation.resolve_scenario

    def counting(spec):
        resolved.append(spec)
        return real(spec)

    real_wind = audit.wind_series

    def wind(spec, seeds):
        seen.append(spec)
        return real_wind(spec, seeds)

    monkeypatch.setattr(evaluation, "resolve_scenario", counting)
    monkeypatch.setattr(audit, "wind_series", wind)
    real_env = evaluation.CableRobotVectorEnv
    monkeypatch.setattr(
        evaluation,
        "CableRobotVectorEnv",
        lambda n, scenario, **kw: seen.append(scenario) or real_env(n, scenario=scenario, **kw),
    )
    evaluate(SquareWave(), [path], seeds=[0, 1])
    assert resolved == [path]  # once, at the edge
    assert len(seen) == 2 and seen[0] is seen[1]  # the audit and the env get that object
    assert seen[0].name == "still-centre"


def test_cli_json_overall_pools_every_episode_of_every_scenario(tmp_path, write_toml):
    calm = write_toml(HOVER.format(name="calm-centre", base=0.0), "calm.toml")
    windy = write_toml(HOVER.format(name="windy-centre", base=6.0), "windy.toml")
    out = tmp_path / "result.json"
    done = subprocess.run(
        [
            sys.executable,
            str(ROOT / "evaluate.py"),
            "--policy",
            "pd",
            "--scenario-file",
            str(calm),
            str(windy),
            "--seeds",
            "0",
            "1",
            "2",
            "--json",
            str(out),
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(out.read_text())
    values = [v for name in ("calm-centre", "windy-centre") for v in per_seed(result, name)]
    assert len(values) == 6 and result["episodes"] == 6
    for name in ("calm-centre", "windy-centre"):
        own = per_seed(result, name)
        assert result["per_scenario"][name]["rmse_m"]["mean"] == pytest.approx(np.mean(own))
    assert abs(np.mean(values[:3]) - np.mean(values[3:])) > 1e-4
    overall = result["overall"]["rmse_m"]
    assert overall["mean"] == pytest.approx(np.mean(values), rel=1e-12)
    assert overall["std"] == pytest.approx(np.std(values, ddof=1), rel=1e-9)
    assert overall["ci95"][0] <= overall["mean"] <= overall["ci95"][1]


class OwnAllocator(SquareWave):
    """The square wave, declaring that its own allocator clipped on every 5th step."""

    def __init__(self, shape_of: int | None = None) -> None:
        super().__init__()
        self.shape_of = shape_of  # None: one flag per robot

    @property
    def last_feasible(self) -> np.ndarray:
        n = self.n if self.shape_of is None else self.shape_of
        return np.full(n, (self.k - 1) % 5 != 0)


def test_a_policy_own_clipping_counts_as_clipped(write_toml):
    path = str(write_toml(HOVER.format(name="still-centre", base=0.0)))
    own = rollout(OwnAllocator(), path, seeds=[0, 1])
    # the env clips cable 3's −1.3 at k = 4, 12, …, 92 (12 steps); the policy's own
    # allocator clipped at k = 0, 5, …, 95 (20 steps); both at k = 20 and 60
    env_steps, own_steps = set(range(4, STEPS, 8)), set(range(0, STEPS, 5))
    assert len(env_steps | own_steps) == 30
    for m in own.metrics:
        assert m["clipped_fraction"] == pytest.approx(30 / STEPS, abs=1e-12)
        assert m["saturation_fraction"] == pytest.approx(25 / (4 * STEPS), abs=1e-12)
    # A flag of another shape (a policy reset for another batch size) is not read, even
    # one that would broadcast.
    for shape_of in (3, 1):
        other = rollout(OwnAllocator(shape_of=shape_of), path, seeds=[0, 1])
        for m in other.metrics:
            assert m["clipped_fraction"] == pytest.approx(12 / STEPS, abs=1e-12)
    assert other.record == {}  # time series only when asked for


class Preparing(SquareWave):
    def __init__(self, privileged: bool) -> None:
        super().__init__()
        self.privileged = privileged
        self.calls = []

    def prepare(self, spec, seeds, plants=None):
        self.calls.append((spec.name, list(seeds), plants))


def test_only_a_privileged_policy_is_prepared_with_the_true_plants():
    honest, oracle = Preparing(privileged=False), Preparing(privileged=True)
    rollout(honest, "mass-mismatch", seeds=[0])
    assert honest.calls == []
    done = rollout(oracle, "mass-mismatch", seeds=[2, 5])
    ((name, seeds, plants),) = oracle.calls
    assert (name, seeds) == ("mass-mismatch", [2, 5])
    # the episodes' true plants: the scenario's mismatched mass, not the nominal one
    truth = cable_env.get_scenario("mass-mismatch").plant
    assert [p.mass for p in plants] == [truth.mass, truth.mass] != [P.mass, P.mass]
    assert done.seeds == [2, 5]


def test_rollout_refuses_an_empty_seed_list():
    with pytest.raises(ValueError, match="at least one seed"):
        rollout(SquareWave(), "paper", seeds=[])


def test_the_scored_errors_are_reference_minus_state(scripted_run):
    rec = scripted_run.record
    for i, (trace, m) in enumerate(zip(scripted_run.traces, scripted_run.metrics, strict=True)):
        error = rec["q_ref"][:, i] - rec["q"][:, i]
        np.testing.assert_array_equal(trace.error, error)
        np.testing.assert_array_equal(trace.velocity_error, rec["qd_ref"][:, i] - rec["qd"][:, i])
        assert np.abs(error).max() > 1e-3  # the square wave moves the payload off the centre
        assert m["rmse_m"] == pytest.approx(np.sqrt(np.mean(np.sum(error**2, axis=1))))
        # at reset the payload hangs at the hover point: no error yet
        np.testing.assert_array_equal(trace.initial_error, np.zeros(3))


def test_the_error_at_reset_is_the_start_offset(write_toml):
    path = write_toml(
        HOVER.format(name="offset-centre", base=0.0).replace(
            'trajectory = "hover"', 'trajectory = "hover"\ninitial_offset = [0.05, -0.02, 0.0]'
        )
    )
    done = rollout(SquareWave(), str(path), seeds=[0])
    np.testing.assert_allclose(done.traces[0].initial_error, [-0.05, 0.02, 0.0], atol=1e-12)


class Watching(SquareWave):
    """Records what the evaluator hands ``predict``; privileged or not, or undeclared."""

    def __init__(self, privileged: bool | None) -> None:
        super().__init__()
        if privileged is not None:
            self.privileged = privileged
        self.infos, self.starts, self.prepared, self.modes = [], [], False, set()

    def prepare(self, spec, seeds, plants=None):
        self.prepared = True

    def predict(self, obs, deterministic=True, episode_start=None, info=None):
        self.infos.append(info)
        self.starts.append(np.array(episode_start))
        self.modes.add(deterministic)
        return super().predict(obs, deterministic, episode_start, info)


@pytest.mark.parametrize("privileged", [True, False, None])
def test_only_a_privileged_policy_reads_info_and_each_episode_starts_once(write_toml, privileged):
    path = str(write_toml(HOVER.format(name="still-centre", base=0.0)))
    policy = Watching(privileged)
    rollout(policy, path, seeds=[0, 1])
    assert len(policy.infos) == STEPS
    if privileged:
        assert all(isinstance(i, dict) and "wind_force" in i for i in policy.infos)
    else:  # declared honest, or not declared at all: nothing privileged reaches it
        assert all(i is None for i in policy.infos) and not policy.prepared
    assert policy.starts[0].tolist() == [True, True]
    assert not np.any(policy.starts[1:])
    assert policy.modes == {True}  # a stochastic policy is scored on its mean action


def test_evaluate_scores_with_the_audit_it_is_given_or_makes(write_toml):
    from cable_env.bench.audit import ScenarioAudit, SeedAudit, audit_scenario

    path = str(write_toml(HOVER.format(name="still-centre", base=0.0)))
    made = evaluate(SquareWave(), [path], seeds=[0, 1]).scenario("still-centre").describe()
    audit = audit_scenario(resolve_scenario(path), [0, 1])
    assert made["track"] == audit.track == "tracking"
    assert made["audit"] == audit.to_json()
    # a given audit is the one used: here a made-up one that calls the scenario a gale
    gale = [SeedAudit(s, -3.0, 1.0, np.full(STEPS, -3.0)) for s in (0, 1)]
    given = ScenarioAudit("still-centre", (0, 1), tuple(gale), "survival", -3.0, 1.0, 0.0)
    used = evaluate(SquareWave(), [path], seeds=[0, 1], audits={"still-centre": given})
    assert used.scenario("still-centre").track == "survival"
    assert used.scenario("still-centre").summary["infeasible_fraction"]["mean"] == 1.0


def test_an_audit_missing_a_seed_is_named(write_toml):
    from cable_env.bench.audit import audit_scenario

    path = str(write_toml(HOVER.format(name="still-centre", base=0.0)))
    audit = audit_scenario(resolve_scenario(path), [0, 1])
    with pytest.raises(ValueError, match=r"does not cover seed 7$"):
        rollout(SquareWave(), path, seeds=[0, 7, 9], audit=audit)


def test_a_non_finite_metric_of_any_episode_is_refused(write_toml, monkeypatch):
    from cable_env.bench import evaluation

    real = evaluation.episode_metrics
    calls = []

    def second_is_nan(trace):
        m = real(trace)
        calls.append(m)
        return {**m, "rmse_m": float("nan")} if len(calls) == 2 else m

    monkeypatch.setattr(evaluation, "episode_metrics", second_is_nan)
    path = str(write_toml(HOVER.format(name="still-centre", base=0.0)))
    with pytest.raises(ValueError, match=r"scenario 'still-centre' seed 4: metric rmse_m is nan"):
        rollout(SquareWave(), path, seeds=[3, 4])


def test_one_seed_is_enough_to_evaluate(write_toml):
    path = str(write_toml(HOVER.format(name="still-centre", base=0.0)))
    result = evaluate(SquareWave(), [path], seeds=[3])
    assert result.episodes == 1
    assert len(result.scenario("still-centre").per_seed["rmse_m"]) == 1
    assert result.overall["rmse_m"]["std"] == 0.0


def test_a_blow_up_at_the_first_step_scores_the_failure_bound_not_perfect_tracking(write_toml):
    from baselines import make_policy

    # 1e100 m/s: the state is not finite after the first step; it used to score
    # RMSE 0 and max error 0, the error at reset of a start on the reference.
    path = write_toml(HOVER.format(name="storm", base=1e100))
    done = rollout(make_policy("msmc", params=P, dt=DT), str(path), seeds=[0])
    m = done.metrics[0]
    assert m["failure_rate"] == 1.0
    assert m["rmse_m"] == pytest.approx(2.0) and m["max_error_m"] == pytest.approx(2.0)


def test_a_wind_whose_force_overflows_is_one_error_naming_scenario_and_file(write_toml):
    import warnings

    from baselines import make_policy

    path = write_toml(HOVER.format(name="absurd", base=1e300), name="absurd.toml")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # it used to end in numpy overflow warnings
        with pytest.raises(ValueError, match=r"^scenario 'absurd' \(.*absurd\.toml\) seed 0: "):
            evaluate(make_policy("msmc", params=P, dt=DT), [str(path)], seeds=[0])
