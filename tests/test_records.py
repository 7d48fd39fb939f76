"""Typed results and the metric declaration: one entry in METRICS reaches every report."""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from cable_env.bench import metrics
from cable_env.bench.metrics import REPORTS, EpisodeTrace, Metric, aggregate, episode_metrics
from cable_env.bench.records import PolicyResult, ScenarioResult
from cable_env.bench.reporting import format_table, leaderboard_doc, write_leaderboard

SEEDS = (0, 1, 2)
TRACKS = {"calm": "tracking", "offset": "reaching", "storm": "survival"}


def trace(level: float, steps: int = 40) -> EpisodeTrace:
    """An episode whose error is ``level`` m along z at every step."""
    return EpisodeTrace(
        dt=0.01,
        error=np.tile([0.0, 0.0, level], (steps, 1)),
        velocity_error=np.zeros((steps, 3)),
        tensions=np.full((steps, 4), 30.0),
        tensions_cmd=np.full((steps, 4), 30.0),
        previous_cmd=np.full(4, 30.0),
        length_rates=np.zeros((steps, 4)),
        reference_margin=np.ones(steps),
        saturated=np.zeros(steps, dtype=bool),
        rewards=np.zeros(steps),
        failed=False,
        tension_min=5.0,
        tension_max=250.0,
    )


def audit(track: str) -> SimpleNamespace:
    entry = {"min_margin_n": 1.0, "infeasible_fraction": 0.0, "per_seed": {}}
    return SimpleNamespace(track=track, to_json=lambda: entry)


def result(scale: float, privileged: bool = False) -> PolicyResult:
    parts = [
        ScenarioResult.from_episodes(
            name,
            SEEDS,
            [episode_metrics(trace(scale * (i + 1) * (j + 1) / 100)) for j in range(len(SEEDS))],
            audit(track),
            f"hash-{name}",
        )
        for i, (name, track) in enumerate(TRACKS.items())
    ]
    return PolicyResult.combine(parts, policy=None, privileged=privileged)


def test_combine_pools_every_episode_in_scenario_order():
    res = result(1.0)
    every = [episode_metrics(trace((i + 1) * (j + 1) / 100)) for i in range(3) for j in range(3)]
    assert res.per_episode == every
    assert res.overall == aggregate(every)
    assert res.episodes == 9
    assert [s.name for s in res.scenarios] == list(TRACKS)
    assert res.scenario("storm").track == "survival"
    with pytest.raises(ValueError, match="distinct scenarios"):
        PolicyResult.combine([res.scenarios[0], res.scenarios[0]])


def test_the_json_comes_back_as_the_same_record():
    res = PolicyResult.combine(result(2.0).scenarios, policy="pd", provenance={"module": "m"})
    doc = json.loads(json.dumps(res.to_json()))
    assert list(doc) == [
        "policy", "scenarios", "per_scenario", "per_seed", "overall", "privileged",
        "provenance", "episodes",
    ]  # fmt: skip
    assert doc["scenarios"]["calm"] == {
        "track": "tracking",
        "audit": audit("tracking").to_json(),
        "episodes": 3,
        "seeds": [0, 1, 2],
        "scenario_hash": "hash-calm",
    }
    assert PolicyResult.from_json(doc) == res
    assert "provenance" not in result(1.0).to_json()  # only a user's policy has one


def test_a_non_finite_metric_names_scenario_and_seed():
    episodes = [{"rmse_m": 1.0}, {"rmse_m": float("inf")}]
    with pytest.raises(ValueError, match=r"scenario 'gusty' seed 8: metric rmse_m is inf"):
        ScenarioResult.from_episodes("gusty", [7, 8], episodes)


def jerk(e) -> float:
    """Σ |third difference of ‖e‖| / dt³: the new metric's computation."""
    return float(np.abs(np.diff(e.norm, n=3)).sum() / e.dt**3)


def test_a_metric_declared_once_reaches_every_report(monkeypatch, tmp_path):
    # One declaration (with its computation) and nothing else: the JSON results, the
    # console table, the Markdown leaderboard and the CSV all show it.
    new = Metric(
        "jerk_m_s3", "m/s³", "Σ |Δ³‖e‖| / dt³", jerk,
        label="jerk", title="Error jerk", display_unit="mm/s³", scale=1000.0, fmt=".4f",
        reports=frozenset(REPORTS),
    )  # fmt: skip
    monkeypatch.setitem(metrics.METRICS, new.key, new)
    # ‖e‖ = 1e-6 √3 k(k+1)(k+2)/6, a cubic: its third difference is 1e-6 √3 at every step
    cubic = replace(
        trace(0.0), error=np.cumsum(np.cumsum(np.cumsum(np.full((40, 3), 1e-6), 0), 0), 0)
    )
    assert episode_metrics(cubic)["jerk_m_s3"] == pytest.approx(37 * 1e-6 * np.sqrt(3) / 0.01**3)

    results = {"msmc": result(1.0), "pd": result(3.0)}
    calm = results["pd"].scenario("calm")
    # JSON: per seed and summarised, for every scenario and overall
    doc = json.loads(json.dumps(results["pd"].to_json()))
    assert doc["per_seed"]["calm"]["jerk_m_s3"] == calm.per_seed["jerk_m_s3"]
    assert set(doc["per_scenario"]["storm"]["jerk_m_s3"]) == {"mean", "std", "ci95"}
    assert "jerk_m_s3" in doc["overall"]
    # console: a column with its header and its scaled mean
    table = format_table(results["pd"]).splitlines()
    assert table[0].rstrip().endswith("jerk [mm/s³]")
    calm_row = next(line for line in table if line.startswith("calm"))
    assert calm_row.split()[-1] == f"{calm.summary['jerk_m_s3']['mean'] * 1000.0:.1f}"
    # leaderboard: the JSON per scenario, a Markdown table, a CSV column per scenario
    meta = {"git_sha": "0" * 12, "seeds": list(SEEDS), "scenario_hashes": {}}
    write_leaderboard(tmp_path, results, meta, doc=leaderboard_doc(results, meta))
    board = json.loads((tmp_path / "leaderboard.json").read_text())
    assert (
        board["policies"]["pd"]["per_scenario"]["offset"]["jerk_m_s3"]["mean"]
        == (results["pd"].scenario("offset").summary["jerk_m_s3"]["mean"])
    )
    md = (tmp_path / "leaderboard.md").read_text()
    section = md.split("## Error jerk [mm/s³] per scenario (mean over seeds)")[1]
    cells = [
        f"{1000 * results[p].scenario('calm').summary['jerk_m_s3']['mean']:.4f}"
        for p in board["ranking"]["tracking"]
    ]
    assert f"| calm | tracking | {' | '.join(cells)} |" in section
    rows = {r["policy"]: r for r in csv.DictReader((tmp_path / "leaderboard.csv").open())}
    for s in TRACKS:
        assert (
            float(rows["pd"][f"jerk_m_s3[{s}]"])
            == (results["pd"].scenario(s).summary["jerk_m_s3"]["mean"])
        )


def test_a_metric_shown_nowhere_is_still_in_the_json(monkeypatch):
    quiet = Metric("peak_z_m", "m", "largest |e_z|", lambda e: float(np.abs(e.error[:, 2]).max()))
    monkeypatch.setitem(metrics.METRICS, quiet.key, quiet)
    res = result(1.0)
    assert res.scenario("storm").per_seed["peak_z_m"] == pytest.approx([0.03, 0.06, 0.09])
    assert "peak_z_m" not in format_table(res)
    with pytest.raises(ValueError, match="unknown report 'html'"):
        Metric("x_m", "m", "x", jerk, reports=frozenset({"html"}))
