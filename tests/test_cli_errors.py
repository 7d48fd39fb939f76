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
    assert [s.name for s in _scenarios(args, None)[0]] == ["calm", "eog", "a", "b"]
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


# --------------------------------------------------------------- untrusted names and paths
def test_a_scenario_name_cannot_write_outside_the_plot_folder(tmp_path):
    """Security: a scenario named ``../../escaped`` with ``--plot DIR`` writes nothing
    outside DIR (it used to put every figure over one file beside DIR's parent)."""
    import subprocess
    import sys

    work = tmp_path / "work"
    figures = work / "figs" / "here"
    work.mkdir()
    before = set(tmp_path.rglob("*"))
    for name in ("../../escaped", "../../../escaped", "sub/dir", ".hidden"):
        (work / "evil.toml").write_text(SHORT.format(name=name))
        res = subprocess.run(
            [sys.executable, str(ROOT / "evaluate.py"), "--scenario-file", "evil.toml",
             "--seeds", "0", "--plot", str(figures)],
            cwd=work, capture_output=True, text=True, timeout=600,
        )  # fmt: skip
        lines = [line for line in res.stderr.splitlines() if line.strip()]
        assert res.returncode == 2 and len(lines) == 1, res.stderr
        assert lines[0].startswith("error: evil.toml: field 'name': ")
        assert res.stdout == ""
    assert set(tmp_path.rglob("*")) - before == {work / "evil.toml"}


def test_a_derived_file_name_must_stay_in_its_folder(tmp_path):
    from cable_env.bench.figures import plot_scenario
    from cable_env.bench.files import OutputError, file_in

    assert file_in(tmp_path, "wind_gust@10.png") == tmp_path / "wind_gust@10.png"
    for name in ("../x.png", "a/b.png", "..", ".", "", ".hidden.png"):
        with pytest.raises(OutputError, match="is not a file name inside"):
            file_in(tmp_path, name)
    # The figures check every name before drawing, whatever object they are handed.
    with pytest.raises(OutputError, match="is not a file name inside"):
        plot_scenario(tmp_path / "figs", "x/../../y", {})
    assert not (tmp_path / "figs").exists()


def test_scenario_names_that_ladders_and_files_use_are_safe():
    from cable_env.inputs import name_problem
    from cable_env.scenarios import scenario_names

    for name in ("gust@10", "winch-lag@0.05", "mass@12.5", "a:b", "Kaimal_2", *scenario_names()):
        assert name_problem(name) is None, name


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--leaderboard", "--out", ""], "--out '': the path is empty"),
        (["--plot", ""], "--plot '': the path is empty"),
        (["--json", " "], "--json ' ': the path is empty"),
        (["--scenario-file", ""], "--scenario-file '': the path is empty"),
        (["--leaderboard", "--merge", ""], "--merge '': the path is empty"),
        (["--audit", "--json", ""], "--json '': the path is empty"),
    ],
)
def test_an_empty_path_is_refused_not_taken_for_the_current_folder(refuse, tmp_path, argv, needle):
    assert needle in refuse(*argv)
    assert list(tmp_path.iterdir()) == []


def test_a_device_or_fifo_as_scenario_file_is_refused_at_once(refuse, tmp_path):
    import subprocess
    import sys

    # /dev/zero used to be read until the memory ran out.
    assert "/dev/zero: is not a regular file" in refuse("--scenario-file", "/dev/zero")
    fifo = tmp_path / "scenario.toml"
    os.mkfifo(fifo)
    # A FIFO used to hang for ever, waiting for a writer.
    res = subprocess.run(
        [sys.executable, str(ROOT / "evaluate.py"), "--scenario-file", str(fifo)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert res.returncode == 2 and "is not a regular file" in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_a_byte_order_mark_is_no_parse_error(tmp_path):
    from cable_env.scenarios import load_scenario

    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + SHORT.format(name="bom").encode())
    assert load_scenario(path).name == "bom"


def test_the_memory_refusal_quotes_the_limit_it_applies(refuse, tmp_path, monkeypatch):
    from cable_env.bench import cli

    monkeypatch.setattr(cli, "_memory_available", lambda: 10 * 2**30)  # 10 GiB
    (tmp_path / "long.toml").write_text('name = "long"\nduration = 3600.0\n')
    # 360 000 steps × 168 seeds × 160 B ≈ 9.0 GiB: below what is available, above 80 % of it.
    seeds = [str(s) for s in range(168)]
    line = refuse("--scenario-file", "long.toml", "--seeds", *seeds)
    assert "need about 9.0 GiB" in line
    assert "more than the 8.0 GiB a run may use (80 % of the 10.0 GiB available)" in line


def test_ray_missing_is_one_line_before_any_work(refuse, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    line = refuse("--leaderboard", "--ray", "--policies", "msmc")
    assert "--ray needs Ray, which is not installed" in line


def test_scenario_names_equal_but_for_case_are_refused(refuse, tmp_path):
    (tmp_path / "a.toml").write_text(SHORT.format(name="Paper"))
    line = refuse("--scenario", "paper", "--scenario-file", "a.toml")
    assert "'Paper' is given twice" in line and "only in case" in line
