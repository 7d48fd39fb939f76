"""The leaderboard on synthetic results: ranking, ties, markers, md/csv/json agreeing."""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from cable_env.bench.metrics import METRICS
from cable_env.bench.records import PolicyResult, ScenarioResult
from cable_env.bench.reporting import (
    csv_fields,
    leaderboard_doc,
    results_from_leaderboard,
    write_leaderboard,
)
from cable_env.bench.scoring import leave_one_out_from_leaderboard

ROOT = Path(__file__).resolve().parent.parent
SEEDS = [0, 1, 2]
TRACKS = {"calm": "tracking", "gusty": "tracking", "offset": "reaching", "storm": "survival"}
CONTRACT_TRACKING = (
    "rmse_ratio_gmean",
    "rmse_ratio_ci95",
    "tv_ratio_gmean",
    "tv_ratio_ci95",
    "score_iqm",
    "score_iqm_ci95",
    "prob_improvement",
)


def fake_audit(track: str) -> SimpleNamespace:
    """What a result keeps of an audit: its track and its JSON entry."""
    margin = -5.0 if track == "survival" else 3.0
    entry = {
        "min_margin_n": margin,
        "infeasible_fraction": 0.2 if track == "survival" else 0.0,
        "per_seed": {str(s): {"min_margin_n": margin, "infeasible_fraction": 0.0} for s in SEEDS},
    }
    return SimpleNamespace(track=track, to_json=lambda: entry)


def fake_result(rmse: dict[str, list[float]], tv: float, privileged: bool = False) -> PolicyResult:
    """A result whose episodes have the RMSEs given."""
    parts = []
    for name, track in TRACKS.items():
        episodes = []
        for value in rmse[name]:
            m = dict.fromkeys(METRICS, 0.0)
            m.update(
                rmse_m=value,
                tension_tv_n_per_s=tv,
                max_error_m=3 * value,
                settling_time_s=100 * value,
                rmse_after_reach_m=value / 2,
                failure_rate=float(value > 0.5),
            )
            episodes.append(m)
        parts.append(
            ScenarioResult.from_episodes(name, SEEDS, episodes, fake_audit(track), f"hash-{name}")
        )
    return PolicyResult.combine(parts, privileged=privileged)


def with_scenario(result: PolicyResult, name: str, **changes) -> PolicyResult:
    """``result`` with its scenario ``name`` changed."""
    parts = tuple(replace(s, **changes) if s.name == name else s for s in result.scenarios)
    return replace(result, scenarios=parts)


def board() -> dict[str, dict]:
    base = {"calm": [0.002, 0.003, 0.004], "gusty": [0.01, 0.02, 0.03]}
    base |= {"offset": [0.04, 0.05, 0.06], "storm": [0.4, 0.6, 0.8]}

    def scaled(f: float, storm: list[float] | None = None) -> dict[str, list[float]]:
        out = {k: [f * v for v in vals] for k, vals in base.items()}
        if storm is not None:
            out["storm"] = storm
        return out

    return {
        "msmc": fake_result(base, tv=20.0),
        "smc": fake_result(scaled(5.0, [0.6, 0.9, 0.4]), tv=500.0),
        "oracle": fake_result(scaled(0.5, [0.3, 0.2, 0.6]), tv=18.0, privileged=True),
        # Twice as accurate as msmc everywhere, but chattering: the TV ratio shows it.
        "jittery": fake_result(scaled(0.5, [0.3, 0.2, 0.6]), tv=80.0),
        "twin": fake_result(base, tv=20.0),  # msmc's exact copy: a tie in every track
    }


META = {"git_sha": "0123456789abcdef", "seeds": SEEDS, "scenario_hashes": {}, "preset": "tuned"}


def test_the_document_follows_the_contract_and_ranks_within_tracks():
    doc = leaderboard_doc(board(), META)
    assert set(doc) >= {"meta", "scenarios", "policies"}
    assert {n: e["track"] for n, e in doc["scenarios"].items()} == TRACKS
    assert set(doc["scenarios"]["storm"]["audit"]) == {
        "min_margin_n",
        "infeasible_fraction",
        "per_seed",
    }
    for name, entry in doc["policies"].items():
        assert set(entry["tracks"]["tracking"]) >= set(CONTRACT_TRACKING), name
        assert set(entry["tracks"]["reaching"]) >= {"reach_time_s", "rmse_after_reach_m"}
        assert set(entry["tracks"]["survival"]) >= {
            "failure_rate",
            "max_excursion_m",
            "recovery_time_s",
        }
        assert set(entry["per_scenario"]["calm"]["rmse_m"]) == {"mean", "std", "ci95"}
    tracking = {p: e["tracks"]["tracking"] for p, e in doc["policies"].items()}
    assert tracking["jittery"]["rmse_ratio_gmean"] == pytest.approx(0.5)
    assert tracking["jittery"]["tv_ratio_gmean"] == pytest.approx(4.0)
    assert tracking["smc"]["rmse_ratio_gmean"] == pytest.approx(5.0)
    # oracle and jittery tie on the RMSE ratio; the lower TV ratio takes the first rank.
    # msmc and twin are equal in both: the same rank, listed by name.
    assert doc["ranking"]["tracking"] == ["oracle", "jittery", "msmc", "twin", "smc"]
    assert [tracking[p]["rank"] for p in doc["ranking"]["tracking"]] == [1, 2, 3, 3, 5]
    assert tracking["oracle"]["score_iqm"] == pytest.approx(100.0)
    assert tracking["smc"]["score_iqm"] == pytest.approx(0.0)
    assert tracking["msmc"]["score_iqm"] == pytest.approx(100 * 4 / 4.5)
    # Survival: failure rate first (episodes over 0.5 m fail), then the max excursion.
    survival = {p: e["tracks"]["survival"] for p, e in doc["policies"].items()}
    assert survival["smc"]["failure_rate"] == pytest.approx(2 / 3)
    assert survival["oracle"]["failure_rate"] == pytest.approx(1 / 3)
    assert doc["ranking"]["survival"][-1] == "smc"
    assert doc["policies"]["oracle"]["privileged"] is True


def test_md_csv_and_json_agree(tmp_path):
    paths = write_leaderboard(tmp_path, board(), META)
    assert sorted(p.name for p in paths) == sorted(
        ["leaderboard.md", "leaderboard.csv", "leaderboard.json", "index.html", "pareto.png"]
    )
    doc = json.loads((tmp_path / "leaderboard.json").read_text())
    md = (tmp_path / "leaderboard.md").read_text()
    rows = list(csv.DictReader((tmp_path / "leaderboard.csv").open()))
    assert list(rows[0]) == csv_fields(doc)
    assert [r["policy"] for r in rows] == doc["ranking"]["tracking"]
    for r in rows:
        t = doc["policies"][r["policy"]]["tracks"]["tracking"]
        assert float(r["tracking.rmse_ratio_gmean"]) == t["rmse_ratio_gmean"]
        assert float(r["tracking.rmse_ratio_gmean.lo"]) == t["rmse_ratio_ci95"][0]
        assert int(r["tracking.rank"]) == t["rank"]
        assert r["privileged"] == (
            "true" if doc["policies"][r["policy"]]["privileged"] else "false"
        )
        calm = doc["policies"][r["policy"]]["per_scenario"]["calm"]["rmse_m"]["mean"]
        assert float(r["rmse_m[calm]"]) == calm
    # The Markdown leads with the tracking table, then reaching, survival, audit, scenarios.
    heads = [line for line in md.splitlines() if line.startswith("## ")]
    assert [h.split(":")[0] for h in heads[:5]] == [
        "## Tracking track",
        "## Reaching track",
        "## Survival track",
        "## Stress track",
        "## Audit",
    ]
    tracking_table = md.split("## Tracking track")[1].split("## Reaching")[0]
    lines = [line for line in tracking_table.splitlines() if line.startswith("| ")][1:]
    assert [line.split("|")[2].strip() for line in lines] == [
        "oracle †",
        "jittery",
        "msmc",
        "twin",
        "smc",
    ]
    oracle = doc["policies"]["oracle"]["tracks"]["tracking"]
    lo, hi = oracle["rmse_ratio_ci95"]
    assert f"{oracle['rmse_ratio_gmean']:#.3g} ({lo:#.3g}–{hi:#.3g})" in lines[0]
    assert "| storm | survival | -5.0 | 0.200 |" in md
    assert (tmp_path / "pareto.png").stat().st_size > 10_000


def test_results_come_back_from_the_json_unchanged(tmp_path):
    results = board()
    write_leaderboard(tmp_path, results, META)
    doc = json.loads((tmp_path / "leaderboard.json").read_text())
    again = results_from_leaderboard(doc)
    assert leaderboard_doc(again, META)["policies"] == doc["policies"]
    for name, result in results.items():
        assert again[name] == replace(result, policy=name)


def test_results_on_other_seeds_are_refused():
    results = board()
    results["smc"] = with_scenario(results["smc"], "calm", seeds=(7, 8, 9))
    with pytest.raises(ValueError, match="'smc' was scored on other scenarios"):
        leaderboard_doc(results, META)


def test_without_msmc_the_ratios_are_empty_and_nobody_is_ranked_there():
    results = board()
    del results["msmc"]
    doc = leaderboard_doc(results, META)
    t = doc["policies"]["smc"]["tracks"]["tracking"]
    assert t["rmse_ratio_gmean"] is None and t["rank"] is None
    assert doc["policies"]["smc"]["tracks"]["survival"]["rank"] is not None


def test_leave_one_out_on_a_dominated_board():
    # One scenario where a policy is 100× msmc moves its headline by far more than 25 %.
    results = board()
    doc = leaderboard_doc(results, META)
    change = leave_one_out_from_leaderboard(doc)
    assert change["jittery"]["calm"] == pytest.approx(0.0, abs=1e-12)  # 0.5 everywhere
    results["jittery"].scenario("calm").per_seed["rmse_m"] = [0.3, 0.3, 0.4]
    change = leave_one_out_from_leaderboard(leaderboard_doc(results, META))
    assert change["jittery"]["calm"] < -0.25


def _committed_leaderboard() -> dict:
    doc = json.loads((ROOT / "leaderboard" / "leaderboard.json").read_text())
    assert {"meta", "scenarios", "policies"} <= set(doc), "leaderboard.json lacks the §9 layout"
    return doc


def test_the_best_privileged_reference_bounds_every_policy_on_the_tracking_track():
    """The committed leaderboard: on every tracking scenario the best privileged reference
    has a lower mean RMSE than every other policy, and the top of its 95 % interval is
    below their means (so the 100 of the normalised score is a real upper bound)."""
    doc = _committed_leaderboard()
    tracking = [n for n, s in doc["scenarios"].items() if s["track"] == "tracking"]
    assert len(tracking) >= 8  # enough tracking scenarios in the test split
    policies = doc["policies"]
    privileged = [p for p, v in policies.items() if v["privileged"]]
    others = [p for p, v in policies.items() if not v["privileged"]]
    assert privileged and others
    for name in tracking:
        rmse = {p: policies[p]["per_scenario"][name]["rmse_m"] for p in policies}
        best = min(privileged, key=lambda p: rmse[p]["mean"])
        rival = min(others, key=lambda p: rmse[p]["mean"])
        assert rmse[best]["ci95"][1] < rmse[rival]["mean"], (name, best, rival)


def test_no_tracking_scenario_moves_a_headline_by_more_than_a_quarter():
    """The committed leaderboard: leaving out any one tracking scenario changes no policy's
    RMSE ratio by more than 25 % (no scenario dominates the headline)."""
    doc = _committed_leaderboard()
    change = leave_one_out_from_leaderboard(doc)
    worst = {p: max(c.items(), key=lambda kv: abs(kv[1])) for p, c in change.items() if c}
    assert all(abs(v) <= 0.25 for _, v in worst.values()), {
        p: (s, round(v, 3)) for p, (s, v) in worst.items() if abs(v) > 0.25
    }
    assert np.isfinite([v for c in change.values() for v in c.values()]).all()


def test_a_non_finite_episode_metric_names_its_scenario_and_seed():
    from cable_env.bench.evaluation import Rollout, score_episodes

    fine = dict.fromkeys(METRICS, 1.0)
    broken = {**fine, "rmse_m": float("nan")}
    result = Rollout("gusty", [3, 4], [], [fine, broken], np.array([10, 10]))
    with pytest.raises(ValueError, match=r"scenario 'gusty' seed 4: metric rmse_m is nan"):
        score_episodes(result)


def test_the_physics_share_is_the_audits_whatever_the_controller():
    """The env's per-step margin is the audit's (two implementations of one formula), and
    the infeasible share of an episode is the same for every policy."""
    from baselines import make_policy
    from cable_env.bench.audit import audit_scenario
    from cable_env.bench.evaluation import rollout
    from cable_env.scenarios import resolve_scenario

    spec = resolve_scenario("strong-gust")
    audit = audit_scenario(spec, [0])
    assert audit.track == "survival" and audit.per_seed[0].infeasible_fraction > 0
    for name in ("msmc", "smc"):
        policy = make_policy(name, params=spec.nominal, dt=spec.plant.dt)
        env_only = rollout(policy, spec, [0])
        assert env_only.metrics[0]["failure_rate"] == 0.0
        np.testing.assert_allclose(
            env_only.traces[0].reference_margin, audit.per_seed[0].margin_n, atol=1e-6
        )
        with_audit = rollout(policy, spec, [0], audit=audit)
        for r in (env_only, with_audit):
            assert r.metrics[0]["infeasible_fraction"] == pytest.approx(
                audit.per_seed[0].infeasible_fraction
            )


def test_failed_and_blown_up_episodes_are_scored_on_the_board():
    """A policy that fails on one seed of the storm and blows up (NaN) on another still gets
    a finite row: failures, held errors, no crash."""
    from cable_env.bench.evaluation import Rollout, score_episodes
    from cable_env.bench.metrics import EpisodeTrace, episode_metrics

    k = 200

    def episode(lived: int, blow_up: bool) -> dict[str, float]:
        err = np.tile([0.0, 0.0, 0.01], (lived, 1))
        err[-1] = [0.0, 0.0, 0.9]
        if blow_up:  # 0.9 m, then the state went to NaN for the last 20 steps reported
            err[-21] = [0.0, 0.0, 0.9]
            err[-20:] = np.nan
        return episode_metrics(
            EpisodeTrace(
                dt=0.01,
                error=err,
                velocity_error=np.zeros((lived, 3)),
                tensions=np.full((lived, 4), 30.0),
                tensions_cmd=np.full((lived, 4), 30.0),
                previous_cmd=np.full(4, 30.0),
                length_rates=np.zeros((lived, 4)),
                reference_margin=np.full(k, -1.0),
                saturated=np.zeros(lived, dtype=bool),
                rewards=np.zeros(lived),
                failed=not blow_up and lived < k,
                tension_min=5.0,
                tension_max=250.0,
                total_steps=k,
                initial_error=np.zeros(3),
            )
        )

    results = board()
    part = score_episodes(
        Rollout("storm", SEEDS, [], [episode(k, False), episode(50, False), episode(k, True)], [])
    )
    results["fragile"] = with_scenario(
        results["msmc"], "storm", per_seed=part.per_seed, summary=part.summary
    )
    doc = leaderboard_doc(results, META)
    survival = doc["policies"]["fragile"]["tracks"]["survival"]
    assert survival["failure_rate"] == pytest.approx(2 / 3)  # the failure and the blow-up
    # Beyond 10 cm: the last step of the first episode, the failure's held error from
    # step 50 to the end (151 steps), the blow-up's last finite error held (21 steps).
    assert survival["time_beyond_10cm_s"] == pytest.approx((1 + 151 + 21) * 0.01 / 3)
    assert survival["max_excursion_m"] == pytest.approx(0.9)
    assert np.isfinite(doc["policies"]["fragile"]["per_scenario"]["storm"]["rmse_m"]["mean"])


def test_the_committed_leaderboard_was_scored_on_the_scenarios_as_they_are():
    """A scenario edited after the last regeneration changes its hash: regenerate."""
    import cable_env
    from cable_env.bench.evaluation import DEFAULT_SEEDS
    from cable_env.identity import scenario_hash

    doc = json.loads((ROOT / "leaderboard" / "leaderboard.json").read_text())
    hashes = doc["meta"]["scenario_hashes"]
    assert set(hashes) == set(doc["scenarios"])
    for name, digest in hashes.items():
        assert digest == scenario_hash(cable_env.get_scenario(name)), name
    # the README's default: seeds 0-4, the leaderboard's too
    assert DEFAULT_SEEDS == (0, 1, 2, 3, 4) and doc["meta"]["seeds"] == list(DEFAULT_SEEDS)


def _unescaped_pipes(line: str) -> int:
    import re

    return len(re.findall(r"(?<!\\)\|", line))


def test_markdown_escapes_every_name_it_prints(tmp_path):
    from cable_env.bench.reporting import escape_markdown

    evil_policy = "evil|name\nnewline <script>alert(1)</script>"
    evil_scenario = "ca|lm\n# heading"
    results = board()
    results[evil_policy] = results.pop("twin")
    results = {
        p: replace(r, scenarios=tuple(
            replace(s, name=evil_scenario) if s.name == "calm" else s for s in r.scenarios
        ))
        for p, r in results.items()
    }  # fmt: skip
    write_leaderboard(tmp_path, results, META)
    md = (tmp_path / "leaderboard.md").read_text()
    assert "<script>" not in md and "\n# heading" not in md
    assert escape_markdown(evil_policy) in md
    assert escape_markdown(evil_policy) == r"evil\|name newline \<script\>alert\(1\)\</script\>"
    # Every row of every table has as many cells as its header: no name split a row.
    for table in md.split("\n\n"):
        rows = [line for line in table.splitlines() if line.startswith("|")]
        if rows:
            assert {_unescaped_pipes(r) for r in rows} == {_unescaped_pipes(rows[0])}, table
    # The CSV quotes them (its reader gets the names back whole).
    names = [r["policy"] for r in csv.DictReader((tmp_path / "leaderboard.csv").open())]
    assert evil_policy in names


def test_a_failed_write_leaves_the_figure_with_the_old_files(tmp_path, monkeypatch):
    """A full disk while writing the set: pareto.png is part of it and stays old too."""
    import errno

    from cable_env.bench import files

    write_leaderboard(tmp_path, board(), META)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert "pareto.png" in before
    results = board()
    results["newcomer"] = results.pop("jittery")
    stage = files._stage

    def full_disk(target, data, shown):
        if target.name == "leaderboard.csv":
            raise files.OutputError(shown, "No space left on device", errno.ENOSPC)
        return stage(target, data, shown)

    monkeypatch.setattr(files, "_stage", full_disk)
    with pytest.raises(files.OutputError, match="No space left"):
        write_leaderboard(tmp_path, results, META)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
