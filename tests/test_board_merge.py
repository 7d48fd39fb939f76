"""Submitting an entry: ``evaluate.py --leaderboard --merge`` (:mod:`cable_env.bench.board`)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from clitools import (
    EVALUATE,
    evaluate_in_process,
    run,
)


# ------------------------------------------------------------------ submitting an entry
def _leaderboard(tmp_path: Path, out: str, *policies: str) -> dict:
    res = run(
        EVALUATE,
        "--leaderboard",
        "--policies",
        *policies,
        "--scenario",
        "paper",
        "eog",
        "--seeds",
        "0",
        "1",
        "--out",
        out,
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr
    return json.loads((tmp_path / out / "leaderboard.json").read_text())


@pytest.mark.slow
def test_a_merged_entry_equals_the_same_policy_run_in_the_leaderboard(tmp_path, capsys):
    scenario = ("--scenario", "paper", "--seeds", "0", "1")
    scored = run(EVALUATE, "--policy", "pid", *scenario, "--json", "pid.json", cwd=tmp_path)
    assert scored.returncode == 0, scored.stderr
    merged, together = tmp_path / "merged", tmp_path / "together"
    for out, policies in ((merged, ["pd"]), (together, ["pd", "pid"])):
        status, _, err = evaluate_in_process(
            capsys, "--leaderboard", "--policies", *policies, *scenario, "--out", str(out)
        )
        assert status == 0, err
    status, _, err = evaluate_in_process(
        capsys, "--leaderboard", "--merge", str(tmp_path / "pid.json"), "--out", str(merged)
    )
    assert status == 0, err
    doc = json.loads((merged / "leaderboard.json").read_text())
    full = json.loads((together / "leaderboard.json").read_text())
    # The aggregates (ratios to msmc, scores, ranks) are recomputed with the new entry.
    assert doc["policies"] == full["policies"]
    assert doc["ranking"] == full["ranking"] and doc["scenarios"] == full["scenarios"]
    assert doc["meta"]["merged"][0]["policy"] == "pid"
    assert doc["policies"]["pid"]["privileged"] is False  # the registry's, not the file's
    assert "pid" in (merged / "leaderboard.md").read_text()
    assert "pid" in (merged / "leaderboard.csv").read_text()

    # Refusals: one line naming the first mismatch, the leaderboard untouched.
    before = (merged / "leaderboard.json").read_bytes()
    entry = json.loads((tmp_path / "pid.json").read_text())
    entry["policy"] = "pid-other"
    cases = {
        "seeds": ({**entry, "meta": {**entry["meta"], "seeds": [0]}}, "seeds [0] differ"),
        "hash": (
            {**entry, "meta": {**entry["meta"], "scenario_hashes": {"paper": "v2-" + "0" * 16}}},
            "scenario 'paper' differs",
        ),
        # a results file of an earlier version: its 16-digit hash is told apart, not compared
        "old-hash": (
            {**entry, "meta": {**entry["meta"], "scenario_hashes": {"paper": "e980134967131421"}}},
            "older scenario identity",
        ),
        "pid": (json.loads((tmp_path / "pid.json").read_text()), "already on the leaderboard"),
        "preset": (
            {**entry, "meta": {**entry["meta"], "preset": "paper"}},
            "scored with --preset paper",
        ),
    }
    for name, (content, needle) in cases.items():
        path = tmp_path / f"bad-{name}.json"
        path.write_text(json.dumps(content))
        status, _, err = evaluate_in_process(
            capsys, "--leaderboard", "--merge", str(path), "--out", str(merged)
        )
        lines = [line for line in err.splitlines() if line.strip()]
        assert status == 2 and len(lines) == 1 and needle in lines[0], err
    assert (merged / "leaderboard.json").read_bytes() == before


def test_a_merged_builtin_policy_is_privileged_as_the_registry_says():
    from cable_env.bench.board import _builtin_privileged
    from cable_env.bench.policies import make_policy

    assert _builtin_privileged(make_policy, "oracle") is True
    assert _builtin_privileged(make_policy, "mpc-oracle") is True
    assert _builtin_privileged(make_policy, "pid") is False
    assert _builtin_privileged(make_policy, "residual") is False  # needs a model
