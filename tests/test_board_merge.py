"""Submitting an entry: ``evaluate.py --leaderboard --merge`` (:mod:`cable_env.bench.board`)."""

from __future__ import annotations

import json
import re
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


# ------------------------------------------------- a results file is a claim: checked
ROOT = Path(__file__).resolve().parent.parent
KEPT = ("msmc", "smc", "oracle", "pd")


@pytest.fixture
def small_board(tmp_path: Path) -> tuple[Path, dict]:
    """The committed leaderboard cut to four policies and three scenarios, in tmp_path/lb."""
    doc = json.loads((ROOT / "leaderboard" / "leaderboard.json").read_text())
    keep = sorted(doc["scenarios"])[:3]
    doc["scenarios"] = {s: doc["scenarios"][s] for s in keep}
    doc["meta"]["scenario_hashes"] = {s: doc["meta"]["scenario_hashes"][s] for s in keep}
    doc["meta"]["scenarios"] = keep
    doc["policies"] = {
        p: {**e, "per_seed": {s: e["per_seed"][s] for s in keep}}
        for p, e in doc["policies"].items()
        if p in KEPT
    }
    out = tmp_path / "lb"
    out.mkdir()
    (out / "leaderboard.json").write_text(json.dumps(doc))
    return out, doc


def entry_of(doc: dict, source: str = "pd", name: str = "mine:ctrl") -> dict:
    """A results file with the per-seed values of the board's ``source``."""
    held = doc["policies"][source]
    meta = doc["meta"]
    return {
        "policy": name,
        "scenarios": {s: dict(e) for s, e in doc["scenarios"].items()},
        "per_scenario": held["per_scenario"],
        "per_seed": json.loads(json.dumps(held["per_seed"])),
        "overall": held["overall"],
        "privileged": False,
        "episodes": held["episodes"],
        "meta": {k: meta[k] for k in ("seeds", "scenario_hashes", "preset", "git_sha")},
    }


def merge_file(capsys, out: Path, path: Path) -> tuple[int, list[str], str]:
    status, stdout, err = evaluate_in_process(
        capsys, "--leaderboard", "--merge", str(path), "--out", str(out)
    )
    return status, [line for line in err.splitlines() if line.strip()], stdout


def test_a_merge_recomputes_every_aggregate_from_the_per_seed_values(small_board, capsys):
    out, doc = small_board
    entry = entry_of(doc)
    first = next(iter(entry["per_scenario"]))
    # Forged aggregates: a 1 µm RMSE per scenario and overall, another track and audit.
    entry["per_scenario"][first]["rmse_m"]["mean"] = 1e-6
    entry["overall"]["rmse_m"]["mean"] = 1e-6
    entry["episodes"] = 9999
    entry["scenarios"][first] = {**entry["scenarios"][first], "track": "survival", "audit": {}}
    (out.parent / "entry.json").write_text(json.dumps(entry))
    status, lines, _ = merge_file(capsys, out, out.parent / "entry.json")
    assert status == 0 and lines == [], lines
    merged = json.loads((out / "leaderboard.json").read_text())
    mine, pd = merged["policies"]["mine:ctrl"], merged["policies"]["pd"]
    assert mine["per_scenario"] == pd["per_scenario"] and mine["overall"] == pd["overall"]
    assert mine["episodes"] == pd["episodes"] == 3 * len(doc["meta"]["seeds"])
    for track in ("tracking", "reaching", "survival"):
        assert {k: v for k, v in mine["tracks"][track].items()} == pd["tracks"][track]
    assert merged["scenarios"] == doc["scenarios"]
    assert mine["privileged"] is False


def test_a_registered_privileged_name_stays_privileged_whatever_the_file_says(small_board, capsys):
    out, doc = small_board
    entry = entry_of(doc, source="oracle", name="mpc-oracle")  # "privileged": false
    (out.parent / "entry.json").write_text(json.dumps(entry))
    status, lines, _ = merge_file(capsys, out, out.parent / "entry.json")
    assert status == 0, lines
    merged = json.loads((out / "leaderboard.json").read_text())
    assert merged["policies"]["mpc-oracle"]["privileged"] is True
    assert "| mpc-oracle † |" in (out / "leaderboard.md").read_text()


def _set(path: tuple, value):
    """A change to an entry: ``value`` at the key path ``path`` (``"*"``: every scenario)."""

    def change(entry: dict) -> None:
        targets = [entry]
        for key in path[:-1]:
            targets = [t[k] for t in targets for k in (t if key == "*" else [key])]
        for t in targets:
            if callable(value):
                value(t, path[-1])
            else:
                t[path[-1]] = value

    return change


def _first_seed(value):
    def change(held: dict, key: str) -> None:
        held[key] = [value, *held[key][1:]]

    return change


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        # per-seed values: numbers of the metric's range, nothing else
        (_set(("per_seed", "*", "rmse_m"), _first_seed(0.0)), "is 0.0; a rmse_m is > 0"),
        (_set(("per_seed", "*", "rmse_m"), _first_seed(-0.01)), "is -0.01; a rmse_m is > 0"),
        (_set(("per_seed", "*", "rmse_m"), _first_seed("0.001")), "is a str '0.001', not a"),
        (_set(("per_seed", "*", "rmse_m"), _first_seed(True)), "is a true/false True, not a"),
        (_set(("per_seed", "*", "rmse_m"), _first_seed(1e999)), "Infinity is not a JSON"),
        (_set(("per_seed", "*", "failure_rate"), _first_seed(2.0)), "failure_rate is in [0, 1]"),
        (_set(("per_seed", "*", "bogus"), [1.0]), "unknown metric 'bogus'"),
        (_set(("per_seed", "*", "rmse_m"), [0.01]), "must be a list of 5 numbers"),
        (lambda e: [s.pop("rmse_m") for s in e["per_seed"].values()], "metric 'rmse_m'"),
        # the layout's types (these used to be tracebacks)
        (_set(("meta",), []), "meta is a list, not a JSON object"),
        (_set(("scenarios",), "paper"), "scenarios is a str, not a JSON object"),
        (_set(("meta", "seeds"), [0.0, 1, 2, 3, 4]), "meta.seeds must be a list of non-neg"),
        (_set(("privileged",), "false"), "'privileged' is a str, not true or false"),
        (_set(("provenance",), {"blob": "x" * 20000}), "'provenance' must be a JSON object"),
        # names: safe, and no other policy's in another letter case
        (_set(("policy",), "evil|name\nrow"), "holds '|'"),
        (_set(("policy",), "msmc "), "holds ' '"),
        (_set(("policy",), "MSMC"), "differs from 'msmc' only in letter case"),
        (_set(("policy",), "Mpc-Oracle"), "differs from 'mpc-oracle' only in letter case"),
    ],
)
def test_a_forged_or_malformed_results_file_is_refused_in_one_line(
    small_board, capsys, change, needle
):
    out, doc = small_board
    entry = entry_of(doc)
    change(entry)
    path = out.parent / "entry.json"
    path.write_text(json.dumps(entry))
    before = (out / "leaderboard.json").read_bytes()
    status, lines, stdout = merge_file(capsys, out, path)
    # One line: no RuntimeWarning of a log(0) or an inf either.
    assert status == 2 and len(lines) == 1 and lines[0].startswith("error: "), lines
    assert needle in lines[0], lines[0]
    assert stdout == "" and (out / "leaderboard.json").read_bytes() == before
    assert sorted(p.name for p in out.iterdir()) == [".lock", "leaderboard.json"]


def test_nan_and_oversized_results_files_are_refused(small_board, capsys, monkeypatch):
    from cable_env.bench import submissions

    out, doc = small_board
    path = out.parent / "entry.json"
    text = json.dumps(entry_of(doc))
    first = re.compile(r'"rmse_m": \[[^,\]]+')  # the first seed's RMSE
    path.write_text(first.sub('"rmse_m": [NaN', text, count=1))
    status, lines, _ = merge_file(capsys, out, path)
    assert status == 2 and len(lines) == 1 and "NaN is not a JSON number" in lines[0], lines
    path.write_text(first.sub('"rmse_m": [1e999', text, count=1))  # parses as inf
    status, lines, _ = merge_file(capsys, out, path)
    assert status == 2 and len(lines) == 1 and "is inf; a rmse_m is > 0" in lines[0], lines
    path.write_text(text)
    monkeypatch.setattr(submissions, "RESULTS_FILE_LIMIT", 1000)  # a 200 MB string, in small
    status, lines, _ = merge_file(capsys, out, path)
    assert status == 2 and len(lines) == 1, lines
    assert "larger than the 1000 bytes a results file may have" in lines[0]


def test_a_second_writer_of_a_leaderboard_folder_is_refused_naming_the_first(small_board, capsys):
    import subprocess
    import sys

    out, doc = small_board
    path = out.parent / "entry.json"
    path.write_text(json.dumps(entry_of(doc)))
    before = (out / "leaderboard.json").read_bytes()
    holder = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time\nfrom cable_env.inputs import FolderLock\n"
         f"with FolderLock({str(out)!r}):\n    print('held', flush=True)\n    time.sleep(600)"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        # Two merges at once used to both print "merged" and lose one entry.
        status, lines, _ = merge_file(capsys, out, path)
    finally:
        holder.kill()
        holder.wait()
    assert status == 2 and len(lines) == 1, lines
    assert f"in use by process {holder.pid}" in lines[0]
    assert (out / "leaderboard.json").read_bytes() == before
    status, lines, _ = merge_file(capsys, out, path)  # the holder is gone: the lock is free
    assert status == 0, lines


def test_the_same_scenario_file_in_two_folders_merges(tmp_path, capsys):
    """A scenario's hash is of its physics: a copy elsewhere, described otherwise, agrees."""
    text = 'name = "short"\nduration = 1.0\ndescription = "{d}"\n[wind]\nbase = 3.0\n'
    for folder, description in (("a", "mine"), ("b", "a copy in another folder")):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "short.toml").write_text(text.format(d=description))
    out = tmp_path / "lb"
    common = ("--seeds", "0", "1")
    status, _, err = evaluate_in_process(
        capsys, "--leaderboard", "--policies", "msmc", "smc", "--scenario-file",
        str(tmp_path / "a" / "short.toml"), *common, "--out", str(out),
    )  # fmt: skip
    assert status == 0, err
    status, _, err = evaluate_in_process(
        capsys, "--policy", "pd", "--scenario-file", str(tmp_path / "b" / "short.toml"),
        *common, "--json", str(tmp_path / "pd.json"),
    )  # fmt: skip
    assert status == 0, err
    status, lines, _ = merge_file(capsys, out, tmp_path / "pd.json")
    assert status == 0 and lines == [], lines
    doc = json.loads((out / "leaderboard.json").read_text())
    assert sorted(doc["policies"]) == ["msmc", "pd", "smc"]


def test_a_merge_into_a_folder_without_a_leaderboard_makes_no_folder(tmp_path, capsys):
    (tmp_path / "entry.json").write_text("{}")
    status, lines, _ = merge_file(capsys, tmp_path / "typo", tmp_path / "entry.json")
    assert status == 2 and len(lines) == 1 and "no leaderboard to add to" in lines[0], lines
    assert not (tmp_path / "typo").exists()
