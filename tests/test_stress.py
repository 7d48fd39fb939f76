"""The stress track: tolerance, feasibility limit, the headlines, the CLI and the files."""

from __future__ import annotations

import json

import pytest
from clitools import evaluate_in_process
from test_ladders import SHORT

from cable_env.bench import scoring
from cable_env.bench.metrics import METRICS
from cable_env.bench.records import PolicyResult, ScenarioResult
from cable_env.bench.reporting import leaderboard_doc, write_leaderboard
from cable_env.bench.stress import LadderInfo, curves, feasibility, tolerance

LADDER = LadderInfo(
    "lad", "plant.mass", (1.0, 2.0, 3.0, 4.0), tuple(f"lad@{i}" for i in range(1, 5))
)


def test_tolerance_is_the_last_level_of_the_good_prefix():
    rmse = [0.002, 0.004, 0.009, 0.02]
    assert tolerance(LADDER, rmse, [0, 0, 0, 0]) == (3.0, 2)
    # A failure stops it, even with a good RMSE after it; the thresholds are parameters.
    assert tolerance(LADDER, [0.002, 0.002, 0.002, 0.002], [0, 0.2, 0, 0]) == (1.0, 0)
    assert tolerance(LADDER, rmse, [0, 0, 0, 0], rmse_limit_m=0.003) == (1.0, 0)
    assert tolerance(LADDER, rmse, [0, 0, 0, 0], rmse_limit_m=0.05) == (4.0, 3)
    assert tolerance(LADDER, [0.002] * 4, [0, 0.2, 0, 0], failure_limit=0.25) == (4.0, 3)
    # A later good level does not count past a bad one; the mildest failing gives none.
    assert tolerance(LADDER, [0.002, 0.02, 0.002, 0.002], [0] * 4) == (1.0, 0)
    assert tolerance(LADDER, [0.02, 0.002, 0.002, 0.002], [0] * 4) == (None, None)
    assert tolerance(LADDER, [float("nan")] * 4, [0] * 4) == (None, None)


def _audited(margins):
    return {f"lad@{i + 1}": {"audit": {"min_margin_n": m}} for i, m in enumerate(margins)}


def test_feasibility_limit_is_the_highest_feasible_level():
    assert feasibility(LADDER, _audited([5.0, 1.0, -0.1, -3.0])) == (2.0, 1)
    assert feasibility(LADDER, _audited([5.0, 1.0, 0.0, 2.0])) == (4.0, 3)  # all: the last
    assert feasibility(LADDER, _audited([-1.0, -1.0, -1.0, float("nan")])) == (None, None)


def _result(policy, rmse_by_level, fail_by_level, privileged=False):
    parts = []
    for i, (rmse, fail) in enumerate(zip(rmse_by_level, fail_by_level, strict=True)):
        episodes = [
            {**dict.fromkeys(METRICS, 0.0), "rmse_m": r, "failure_rate": f, "recovery_time_s": 0.5}
            for r, f in zip(rmse, fail, strict=True)
        ]
        audit = type("A", (), {"track": "stress", "to_json": lambda self, m=3.0 - 1.5 * i: {
            "min_margin_n": m, "infeasible_fraction": 0.0, "per_seed": {}}})()  # fmt: skip
        parts.append(ScenarioResult.from_episodes(f"lad@{i + 1}", [0, 1], episodes, audit=audit))
    result = PolicyResult.combine(parts, policy=policy, privileged=privileged)
    return result.__class__(**{**result.__dict__, "ladders": (LADDER,)})


def test_curves_and_the_stress_headlines_from_per_seed_values():
    good = _result("good", [[0.001, 0.003]] * 3 + [[0.02, 0.03]], [[0, 0]] * 3 + [[0, 1]])
    bad = _result("bad", [[0.004, 0.004], [0.05, 0.05], [0.06, 0.06], [0.07, 0.07]], [[0, 0]] * 4)
    c = curves(LADDER, good.per_seed())
    assert c["rmse_m"] == pytest.approx([0.002, 0.002, 0.002, 0.025])
    assert c["failure_rate"] == [0.0, 0.0, 0.0, 0.5]
    tracks = {s.name: s.track for s in good.scenarios}
    out = scoring.track_scores(
        {"good": good.per_seed(), "bad": bad.per_seed()},
        tracks,
        {"good": False, "bad": False},
        reference="absent",
        baseline="absent",
        ladders=(LADDER,),
    )
    assert out["good"]["stress"]["tolerance_fraction"] == 0.75
    assert out["bad"]["stress"]["tolerance_fraction"] == 0.25
    assert out["good"]["stress"]["ladders"]["lad"]["tolerance"] == 3.0
    assert out["good"]["stress"]["rank"] == 1 and out["bad"]["stress"]["rank"] == 2
    gmean = (0.002**3 * 0.025) ** 0.25
    assert out["good"]["stress"]["rmse_gmean_m"] == pytest.approx(gmean)


def test_the_leaderboard_files_hold_the_stress_section_and_the_figure(tmp_path):
    results = {
        "msmc": _result("msmc", [[0.001, 0.003]] * 4, [[0, 0]] * 4),
        "smc": _result("smc", [[0.02, 0.03]] * 4, [[0, 0]] * 4),
    }
    meta = {"git_sha": "x", "seeds": [0, 1], "scenario_hashes": {}}
    doc = leaderboard_doc(results, meta)
    assert doc["ladders"]["lad"]["feasibility_limit"] == 3.0  # margins 3, 1.5, 0, −1.5
    assert doc["ladders"]["lad"]["scenarios"] == list(LADDER.scenarios)
    stress = doc["policies"]["msmc"]["tracks"]["stress"]
    assert set(stress["ladders"]["lad"]) >= {
        "tolerance", "tolerance_index", "levels", "rmse_m", "failure_rate"
    }  # fmt: skip
    paths = write_leaderboard(tmp_path, results, meta, doc=doc)
    assert tmp_path / "fragility.png" in paths
    md = (tmp_path / "leaderboard.md").read_text()
    assert "### lad: `plant.mass` from 1 to 4" in md
    assert "| msmc | 4 | 2.0 | 2.0 | 2.0 | 2.0 |" in md
    # The ladder levels stay out of the per-scenario metric tables.
    assert "| lad@1 | stress |" not in md.split("## Audit")[1].split("\n\n", 2)[2]


def test_a_users_ladder_file_runs_from_the_cli_with_tolerance_and_limit(tmp_path, capsys):
    path = tmp_path / "ladder.toml"
    path.write_text(SHORT)
    out_json = tmp_path / "r.json"
    status, out, err = evaluate_in_process(
        capsys, "--policy", "msmc", "--ladder-file", str(path), "--seeds", "0", "--json",
        str(out_json),
    )  # fmt: skip
    assert status == 0, err
    assert "ladder my-gusts (wind.gust[0].amplitude): feasibility limit 6, tolerance" in out
    doc = json.loads(out_json.read_text())
    lad = doc["ladders"]["my-gusts"]
    assert lad["field"] == "wind.gust[0].amplitude" and lad["levels"] == [2.0, 6.0, 40.0]
    assert lad["feasibility_limit"] == 6.0  # a 43 m/s gust is beyond any tension set
    assert (
        lad["tolerance_index"] in (0, 1)
        and lad["tolerance"] == lad["levels"][lad["tolerance_index"]]
    )
    assert set(doc["per_scenario"]) == {"my-gusts@2", "my-gusts@6", "my-gusts@40"}
    assert {e["track"] for e in doc["scenarios"].values()} == {"stress"}
    # The same file as --scenario-file is the same ladder; --audit prints its limit.
    status, out2, err = evaluate_in_process(
        capsys, "--policy", "msmc", "--scenario-file", str(path), "--seeds", "0"
    )
    assert status == 0, err
    assert "ladder my-gusts" in out2
    status, audit_out, err = evaluate_in_process(capsys, "--audit", "--ladder-file", str(path))
    assert status == 0, err
    assert "ladder my-gusts (wind.gust[0].amplitude): feasibility limit 6" in audit_out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--ladder", "nope"], "error: unknown ladder 'nope'; built in: delay"),
        (["--split", "test", "--ladder", "gust"], "error: give --split or --scenario"),
        (["--ladder", "gust", "gust"], "error: ladder name 'gust' is given twice"),
        (["--ladder-file", "missing.toml"], "error: ladder file not found: missing.toml"),
    ],
)
def test_ladder_flags_refuse_bad_input_in_one_line(capsys, argv, message):
    status, _, err = evaluate_in_process(capsys, "--policy", "msmc", *argv)
    assert status == 2
    assert err.startswith(message) and err.count("\n") == 1
