"""The audit: the wind preview and the reference's margin against the environment, tracks."""

from __future__ import annotations

import dataclasses
import functools
import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import cable_env
from cable_env import ScenarioError
from cable_env.bench.audit import (
    REACH_OFFSET_M,
    SeedAudit,
    assign_track,
    audit_scenario,
    format_audit_table,
)
from cable_env.bench.cli import build_parser, run_evaluate
from cable_env.bench.scoring import TRACK_NAMES
from cable_env.preview import wind_series
from cable_env.scenarios import Scenario, resolve_scenario
from cable_env.sim.allocation import distribute_tensions
from cable_env.task.observation import decode_observation

ROOT = Path(__file__).resolve().parent.parent
KP, KD = 25.0, 10.0  # 1/s², 1/s: a critically damped 5 rad/s loop

PAPER_WIND = """
[wind]
base = {base}
[[wind.gust]]
start = 4.0
period = 3.0
amplitude = 6.0
[wind.random]
amplitude = 1.0
omega = 2.0
"""


def _tracking_action(env, obs: np.ndarray, info: dict) -> np.ndarray:
    """Feedforward of the reference and the last wind force, plus PD, allocated exactly.

    A privileged controller of the test's own, independent of the baselines: it keeps
    the payload alive in every audited scenario, which is all these tests need of it.
    """
    p = env.params
    o = decode_observation(obs)
    acc = o["ref_acceleration"] + KP * o["error"] + KD * o["error_rate"]
    force = p.mass * acc - info["wind_force"]
    force[2] += p.weight
    t = distribute_tensions(info["q"], force, p).tensions[0]
    return (2.0 * (t - p.tension_min) / (p.tension_max - p.tension_min) - 1.0).astype(np.float32)


@functools.cache
def _rollout(scenario: str, seed: int) -> dict:
    env = gym.make("CableRobot-v0", scenario=scenario).unwrapped
    obs, info = env.reset(seed=seed)
    rec = {k: [] for k in ("wind", "margin", "feasible", "saturated")}
    rec["wind"].append(info["wind_velocity"].copy())
    rec["reset_margin"] = info["reference_margin_n"]
    while True:
        obs, _, terminated, truncated, info = env.step(_tracking_action(env, obs, info))
        rec["wind"].append(info["wind_velocity"].copy())
        rec["margin"].append(info["reference_margin_n"])
        rec["feasible"].append(info["feasible"])
        rec["saturated"].append(info["saturated"])
        if terminated or truncated:
            break
    out = {k: np.array(v) for k, v in rec.items()}
    out["terminated"] = terminated
    out["scenario"] = env.scenario
    return out


# A gusty scenario, a survival one, a turbulent one and the per-reset generator.
ROLLOUTS = [("paper", 0), ("strong-gust", 1), ("kaimal", 2), ("random-gusts", 3)]


@pytest.mark.parametrize(("scenario", "seed"), ROLLOUTS)
def test_wind_series_is_the_wind_the_env_blows(scenario, seed):
    rec = _rollout(scenario, seed)
    assert not rec["terminated"]  # the whole episode is compared
    winds, drawn = wind_series(scenario, [seed + 1, seed])
    assert winds.shape == (2, rec["scenario"].steps + 1, 3)
    np.testing.assert_array_equal(winds[1], rec["wind"])
    assert drawn[1] == rec["scenario"]
    assert not np.array_equal(winds[0], winds[1])  # another seed, another draw


@pytest.mark.parametrize(("scenario", "seed"), ROLLOUTS)
def test_audit_margin_is_the_env_reference_margin(scenario, seed):
    rec = _rollout(scenario, seed)
    audit = audit_scenario(resolve_scenario(scenario), [seed])
    margin = audit.per_seed[0].margin_n
    assert margin.shape == rec["margin"].shape == (rec["scenario"].steps,)
    np.testing.assert_allclose(margin, rec["margin"], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(rec["feasible"], rec["margin"] >= 0)
    assert audit.per_seed[0].min_margin_n == pytest.approx(rec["margin"].min())
    assert audit.per_seed[0].infeasible_fraction == pytest.approx(np.mean(rec["margin"] < 0))


def test_rollouts_cover_both_signs_and_saturation_is_separate():
    assert _rollout("paper", 0)["margin"].min() > 0
    strong = _rollout("strong-gust", 1)
    assert strong["margin"].min() < 0 and strong["feasible"].mean() < 1
    # The controller's actions stay in [−1, 1]: nothing clipped, whatever the physics says.
    assert not strong["saturated"].any()
    env = gym.make("CableRobot-v0", scenario="paper").unwrapped
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1.5, -0.78, -0.78, -0.78], dtype=np.float32))
    assert info["saturated"] and info["feasible"]


def test_reset_reports_the_margin_at_t0():
    rec = _rollout("paper", 0)
    winds, drawn = wind_series("paper", [0])
    from cable_env.preview import reference_wrench
    from cable_env.sim.capacity import capacity_margin

    q, f = reference_wrench(drawn[0], np.zeros(1), winds[0, :1])
    assert rec["reset_margin"] == pytest.approx(capacity_margin(q, f, drawn[0].plant)[0])


def _write(tmp_path: Path, name: str, body: str, offset=(0.0, 0.0, 0.0)) -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(
        f'name = "{name}"\ntrajectory = "circle"\ninitial_offset = {list(offset)}\n{body}',
        encoding="utf-8",
    )
    return path


def test_tracks_from_the_physics(tmp_path):
    gale = audit_scenario(
        resolve_scenario(_write(tmp_path, "gale", PAPER_WIND.format(base=60.0))), [0, 1]
    )
    assert gale.track == "survival"
    assert gale.min_margin_n < -100 and gale.infeasible_fraction > 0.9
    assert audit_scenario(resolve_scenario("paper"), [0, 1, 2]).track == "tracking"
    wind = PAPER_WIND.format(base=5.0)
    off = audit_scenario(resolve_scenario(_write(tmp_path, "off", wind, (0.05, 0.0, 0.0))), [0])
    assert off.track == "reaching" and off.initial_offset_m == pytest.approx(0.05)
    near = audit_scenario(resolve_scenario(_write(tmp_path, "near", wind, (0.005, 0.0, 0.0))), [0])
    assert near.track == "tracking" and near.initial_offset_m < REACH_OFFSET_M
    # An off start does not rescue an infeasible reference.
    windy_off = audit_scenario(
        resolve_scenario(
            _write(tmp_path, "windy-off", PAPER_WIND.format(base=60.0), (0.5, 0.0, 0.0))
        ),
        [0],
    )
    assert windy_off.track == "survival"


def test_assign_track_rules():
    ok = SeedAudit(seed=0, min_margin_n=3.0, infeasible_fraction=0.0, margin_n=np.full(10, 3.0))
    dip = np.full(10, 3.0)
    dip[7] = -1e-3
    bad = SeedAudit(seed=1, min_margin_n=-1e-3, infeasible_fraction=0.1, margin_n=dip)
    nan = SeedAudit(seed=2, min_margin_n=np.nan, infeasible_fraction=0.0, margin_n=dip * np.nan)
    assert assign_track([ok], 0.0) == "tracking"
    assert assign_track([ok], 0.02) == "reaching"
    assert assign_track([ok, bad], 0.0) == "survival"
    assert assign_track([ok, bad], 0.5) == "survival"
    assert assign_track([ok, nan], 0.0) == "survival"
    with pytest.raises(ValueError, match="no seeds"):
        assign_track([], 0.0)


def test_every_registered_scenario_gets_a_track_and_none_can_be_set(write_toml):
    for name in cable_env.scenario_names():
        audit = audit_scenario(resolve_scenario(name), [0, 1])
        assert audit.track in TRACK_NAMES, name
        assert len(audit.per_seed) == 2
    assert "track" not in {f.name for f in dataclasses.fields(Scenario)}
    path = write_toml('name = "x"\ntrack = "tracking"\n')
    with pytest.raises(ScenarioError, match="'track': unknown field"):
        cable_env.load_scenario(path)


def test_generator_audits_the_scenario_each_seed_draws():
    audit = audit_scenario(resolve_scenario("random-gusts"), [0, 1, 2])
    _, drawn = wind_series("random-gusts", [0, 1, 2])
    assert len({d.wind for d in drawn}) == 3  # a new draw per seed
    for s, d in zip(audit.per_seed, drawn, strict=True):
        assert s.margin_n.shape == (d.steps,)


def test_json_layout_and_bad_seeds():
    audit = audit_scenario(resolve_scenario("crosswind"), [0, 4])
    data = json.loads(json.dumps(audit.to_json()))
    assert set(data) == {"min_margin_n", "infeasible_fraction", "per_seed"}
    assert set(data["per_seed"]) == {"0", "4"}
    assert set(data["per_seed"]["4"]) == {"min_margin_n", "infeasible_fraction"}
    assert data["min_margin_n"] == min(s["min_margin_n"] for s in data["per_seed"].values())
    table = format_audit_table([audit])
    assert table.splitlines()[0].startswith("| scenario | track |") and "`crosswind`" in table
    with pytest.raises(ValueError, match="duplicate seeds"):
        audit_scenario(resolve_scenario("paper"), [1, 1])
    with pytest.raises(ValueError, match="non-negative"):
        audit_scenario(resolve_scenario("paper"), [-1])
    # a name is resolved at the edge, once: the audit takes the resolved scenario only
    with pytest.raises(TypeError, match="resolved scenario"):
        audit_scenario("paper", [0])


def _cli(*argv: str) -> int:
    """evaluate.py's own code path in process; the audit needs no policy factory."""
    return run_evaluate(build_parser("evaluate").parse_args(list(argv)), None, [])


def test_cli_audit_prints_and_writes(tmp_path, capsys):
    out = tmp_path / "audit.json"
    argv = ["--audit", "--scenario", "paper", "strong-gust", "--seeds", "0", "1"]
    assert _cli(*argv, "--json", str(out)) == 0
    text = capsys.readouterr().out
    assert "| `paper` | tracking |" in text and "| `strong-gust` | survival |" in text
    data = json.loads(out.read_text())
    assert data["scenarios"]["strong-gust"]["track"] == "survival"
    assert set(data["scenarios"]["paper"]["audit"]["per_seed"]) == {"0", "1"}
    assert data["meta"]["seeds"] == [0, 1]


@pytest.mark.parametrize(
    "extra",
    [
        ["--policy", "msmc"],
        ["--leaderboard"],
        ["--model", "m.zip"],
        ["--plot", "figs"],
        ["--merge", "r.json"],
        ["--ray"],
    ],
)
def test_cli_audit_refuses_policy_flags(extra, capsys):
    assert _cli("--audit", *extra) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --audit") and extra[0] in err and "\n" not in err


def test_evaluate_py_audit_exits_2_on_a_policy_flag(tmp_path):
    res = subprocess.run(
        [sys.executable, str(ROOT / "evaluate.py"), "--audit", "--policy", "smc"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 2 and res.stderr.count("\n") == 1
    assert res.stderr.startswith("error: --audit")


def _seed_audit(seed: int, margins: list[float]) -> SeedAudit:
    m = np.asarray(margins, dtype=float)
    return SeedAudit(seed, float(m.min()), float(np.mean(m < 0)), m)


def _scenario_audit(name: str, per_seed: list[SeedAudit], offset: float = 0.0):
    from cable_env.bench.audit import ScenarioAudit

    return ScenarioAudit(
        scenario=name,
        seeds=tuple(s.seed for s in per_seed),
        per_seed=tuple(per_seed),
        track=assign_track(per_seed, offset),
        min_margin_n=min(s.min_margin_n for s in per_seed),
        infeasible_fraction=float(np.mean([s.infeasible_fraction for s in per_seed])),
        initial_offset_m=offset,
    )


def test_audit_table_written_out_by_hand():
    calm = _scenario_audit("calm", [_seed_audit(0, [3.0, 2.5]), _seed_audit(1, [4.0, 1.25])])
    # seed 1 of the gale: 1 of 8 steps below zero -> 12.5 %
    gale = _scenario_audit(
        "gale",
        [_seed_audit(0, [5.0] * 8), _seed_audit(1, [5.0] * 7 + [-0.5])],
        offset=0.5,
    )
    assert format_audit_table([calm, gale]).splitlines() == [
        "| scenario | track | min margin [N] | infeasible | start offset [m] | seed 0 | seed 1 |",
        "|---|---|---:|---:|---:|---:|---:|",
        "| `calm` | tracking | 1.25 | 0.000 | 0.00 | 2.50 | 1.25 |",
        "| `gale` | survival | -0.50 | 0.062 | 0.50 | 5.00 | -0.50 (12.5 %) |",
    ]
    # Scenarios audited on different seeds share one "per seed" column.
    other = _scenario_audit("other", [_seed_audit(3, [2.0])])
    assert format_audit_table([calm, other]).splitlines() == [
        "| scenario | track | min margin [N] | infeasible | start offset [m] | per seed |",
        "|---|---|---:|---:|---:|---:|",
        "| `calm` | tracking | 1.25 | 0.000 | 0.00 | 0: 2.50, 1: 1.25 |",
        "| `other` | tracking | 2.00 | 0.000 | 0.00 | 3: 2.00 |",
    ]
    # a superset of the first row's seeds is not "the same seeds" either
    wider = _scenario_audit("wider", [_seed_audit(s, [1.0]) for s in (0, 1, 2)])
    assert "per seed" in format_audit_table([calm, wider]).splitlines()[0]
    assert "per seed" in format_audit_table([wider, calm]).splitlines()[0]
    with pytest.raises(ValueError, match="no audits"):
        format_audit_table([])


def test_audit_aggregates_are_the_per_step_margins(tmp_path):
    # 60 m/s: infeasible for part of the episode on every seed; fractions by counting.
    gale = audit_scenario(
        resolve_scenario(_write(tmp_path, "gale", PAPER_WIND.format(base=60.0))), [0, 3]
    )
    for s in gale.per_seed:
        assert s.min_margin_n == np.min(s.margin_n)
        assert s.infeasible_fraction == np.count_nonzero(s.margin_n < 0) / len(s.margin_n)
    assert gale.min_margin_n == min(np.min(s.margin_n) for s in gale.per_seed)
    fractions = [np.count_nonzero(s.margin_n < 0) / len(s.margin_n) for s in gale.per_seed]
    assert gale.infeasible_fraction == pytest.approx(np.mean(fractions))
    assert gale.seeds == (0, 3) and [s.seed for s in gale.per_seed] == [0, 3]
    doc = gale.to_json()
    assert doc["per_seed"]["3"]["min_margin_n"] == gale.per_seed[1].min_margin_n
    assert doc["per_seed"]["0"]["infeasible_fraction"] == gale.per_seed[0].infeasible_fraction
    assert doc["infeasible_fraction"] == gale.infeasible_fraction


def test_track_boundaries_are_the_documented_ones():
    # "negative at any step" is survival; a margin of exactly 0 N is feasible, and a
    # small positive one is too. "More than 1 cm off" is reaching; exactly 1 cm is not.
    zero = SeedAudit(seed=0, min_margin_n=0.0, infeasible_fraction=0.0, margin_n=np.zeros(5))
    thin = SeedAudit(seed=1, min_margin_n=0.5, infeasible_fraction=0.0, margin_n=np.full(5, 0.5))
    assert assign_track([zero, thin], 0.0) == "tracking"
    assert assign_track([thin], REACH_OFFSET_M) == "tracking"
    assert assign_track([thin], np.nextafter(REACH_OFFSET_M, 1.0)) == "reaching"


def test_audit_counts_negative_steps_not_zero_ones(monkeypatch):
    import cable_env.bench.audit as audit_module

    def margins(q_d, force, plant):
        m = np.full(len(q_d), 2.0)
        m[::4] = 0.0  # on the boundary: feasible
        m[1::10] = -0.25
        return m

    monkeypatch.setattr(audit_module, "capacity_margin", margins)
    a = audit_scenario(resolve_scenario("paper"), [0])
    steps = len(a.per_seed[0].margin_n)
    negative = len(range(1, steps, 10))
    assert a.per_seed[0].infeasible_fraction == negative / steps
    assert a.min_margin_n == -0.25 and a.track == "survival"


def test_audits_are_frozen():
    ok = SeedAudit(seed=0, min_margin_n=3.0, infeasible_fraction=0.0, margin_n=np.ones(2))
    with pytest.raises(dataclasses.FrozenInstanceError):
        ok.min_margin_n = -1.0
    whole = _scenario_audit("calm", [ok])
    with pytest.raises(dataclasses.FrozenInstanceError):
        whole.track = "survival"
