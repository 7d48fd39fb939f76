"""``evaluate.py``'s refusals (:mod:`cable_env.bench.cli`): one ``error: ...`` line and
exit status 2, before any work starts.
"""

from __future__ import annotations

import os

import pytest
from clitools import ROOT, file_mode

# ------------------------------------------------------------------------ evaluate.py
SHORT = 'name = "{name}"\nduration = 1.0\n[wind]\nbase = 3.0\n'


def _evaluate_main():
    import importlib.util

    spec = importlib.util.spec_from_file_location("_evaluate_script", ROOT / "evaluate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


@pytest.fixture
def refuse(tmp_path, monkeypatch, capsys):
    """Run evaluate.py in-process; the evaluation itself must never start."""
    from cable_env.bench import cli

    def no_work(*args, **kwargs):
        raise AssertionError("the evaluation started before the input was checked")

    monkeypatch.setattr(cli, "_run", no_work)
    monkeypatch.chdir(tmp_path)
    main = _evaluate_main()

    def run(*argv: str) -> str:
        try:
            status = main(list(argv))
        except SystemExit as exc:  # argparse's own errors
            status = exc.code
        err = capsys.readouterr().err
        assert status == 2, err
        lines = [line for line in err.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith("error: "), err
        assert not lines[0].lower().startswith("error: error"), err
        return lines[0]

    return run


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--policies", "smc"], "--policies goes with --leaderboard"),
        (["--out", "lb"], "--out goes with --leaderboard"),
        (["--leaderboard", "--json", "r.json"], "--leaderboard does not take --json"),
        (["--leaderboard", "--plot", "figs"], "--leaderboard does not take --plot"),
        (["--leaderboard", "--policy", "smc"], "--leaderboard does not take --policy"),
        (["--preset", "paper", "--policy", "residual"], "no gains for residual"),
        (["--leaderboard", "--preset", "paper"], "needs --policies"),
        (["--leaderboard", "--merge", "r.json", "--preset", "paper"], "--merge takes no --preset"),
        (["--merge", "r.json"], "--merge goes with --leaderboard"),
        (["--ray"], "--ray goes with --leaderboard"),
        (["--seeds", "3", "3", "3"], "--seeds: 3 given more than once"),
        (["--seeds", "1", "--seeds", "1"], "--seeds: 1 given more than once"),
        (["--scenario", "paper", "--scenario", "paper"], "'paper' is given twice"),
        (["--scenario-file", "x.txt"], "scenario file not found: x.txt"),
        (["--scenario-file", "notes.txt"], "notes.txt: invalid TOML"),
        (["--json", "."], "cannot write .: it is a folder"),
        (["--json", "blocker/r.json"], "blocker is not a folder"),
        (["--plot", "blocker"], "cannot write blocker: it exists and is not a folder"),
        (["--leaderboard", "--out", "blocker"], "it exists and is not a folder"),
    ],
)
def test_bad_flags_are_refused_before_any_work(refuse, tmp_path, argv, needle):
    (tmp_path / "blocker").write_text("")
    (tmp_path / "notes.txt").write_text("not toml [\n")
    assert needle in refuse(*argv)


def test_two_files_with_one_name_are_refused(refuse, tmp_path):
    for stem in ("a", "b"):
        (tmp_path / f"{stem}.toml").write_text(SHORT.format(name="same"))
    line = refuse("--scenario-file", "a.toml", "--scenario-file", "b.toml")
    assert "'same' is given twice (a.toml and b.toml)" in line


def test_traces_that_cannot_fit_are_refused(refuse, tmp_path, monkeypatch):
    from cable_env.bench import cli

    monkeypatch.setattr(cli, "_memory_available", lambda: 64 * 2**20)  # 64 MiB
    (tmp_path / "long.toml").write_text('name = "long"\nduration = 3600.0\n')
    # 360 000 steps × 3 seeds × 160 B ≈ 0.16 GiB of traces.
    assert "need about 0.2 GiB" in refuse("--scenario-file", "long.toml", "--seeds", "0", "1", "2")


def test_repeated_flags_accumulate(tmp_path):
    from cable_env.bench.cli import _scenarios, _seeds, build_parser

    for stem in ("a", "b"):
        (tmp_path / f"{stem}.toml").write_text(SHORT.format(name=stem))
    args = build_parser("x").parse_args(
        [
            "--scenario-file", str(tmp_path / "a.toml"),
            "--scenario-file", str(tmp_path / "b.toml"),
            "--scenario", "calm",
            "--scenario", "eog",
            "--seeds", "0",
            "--seeds", "4", "5",
        ]
    )  # fmt: skip
    assert [s.name for s in _scenarios(args, None)] == ["calm", "eog", "a", "b"]
    assert _seeds(args) == [0, 4, 5]


@pytest.mark.slow
def test_outputs_through_symlink_with_the_usual_mode_and_both_files_scored(tmp_path):
    import json
    import subprocess
    import sys

    for stem in ("a", "b"):
        (tmp_path / f"{stem}.toml").write_text(SHORT.format(name=stem))
    (tmp_path / "store").mkdir()
    (tmp_path / "results.json").symlink_to(tmp_path / "store" / "r.json")
    res = subprocess.run(
        [
            sys.executable, str(ROOT / "evaluate.py"),
            "--scenario-file", "a.toml", "--scenario-file", "b.toml",
            "--seeds", "0", "--json", "results.json",
        ],
        cwd=tmp_path, capture_output=True, text=True, timeout=600,
        preexec_fn=lambda: os.umask(0o022),
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "results.json").is_symlink()
    real = tmp_path / "store" / "r.json"
    assert file_mode(real) == 0o644
    assert set(json.loads(real.read_text())["scenarios"]) == {"a", "b"}
