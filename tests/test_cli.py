"""evaluate.py from the outside: tables, files, errors, interruption."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from clitools import evaluate_in_process, one_error_line

import cable_env

ROOT = Path(__file__).resolve().parent.parent
EVALUATE = ROOT / "evaluate.py"


def run(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(EVALUATE), *args], cwd=cwd, capture_output=True, text=True, timeout=600
    )


def test_default_run_prints_the_msmc_table(tmp_path):
    res = run(cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "policy msmc" in res.stdout
    lines = res.stdout.splitlines()
    assert any(line.startswith("paper ") for line in lines)
    assert any(line.startswith("overall ") for line in lines)
    assert "RMSE [mm]" in res.stdout


def test_json_layout_and_same_seeds_same_numbers(tmp_path, monkeypatch, capsys):
    args = ("--policy", "smc", "--scenario", "paper", "crosswind", "--seeds", "0", "1")
    # One run in a fresh interpreter, one in this (used) one: no state of the process counts.
    res = run(*args, "--json", "a.json", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    monkeypatch.chdir(tmp_path)
    status, _, err = evaluate_in_process(capsys, *args, "--json", "b.json")
    assert status == 0, err
    a = json.loads((tmp_path / "a.json").read_text())
    b = json.loads((tmp_path / "b.json").read_text())
    assert a["policy"] == "smc"
    assert set(a["scenarios"]) == {"paper", "crosswind"}
    entry = a["scenarios"]["paper"]
    assert entry["episodes"] == 2 and entry["seeds"] == [0, 1]
    assert entry["track"] == "tracking"
    assert set(entry["audit"]) == {"min_margin_n", "infeasible_fraction", "per_seed"}
    assert set(entry["audit"]["per_seed"]) == {"0", "1"}
    assert len(a["per_seed"]["paper"]["rmse_m"]) == 2
    for metric in (
        "rmse_m",
        "rmse_x_m",
        "max_error_m",
        "iae_m_s",
        "itae_m_s2",
        "vel_rmse_m_s",
        "settling_time_s",
        "tension_tv_n_per_s",
        "tension_hf_fraction",
        "tension_min_n",
        "tension_max_n",
        "saturation_fraction",
        "infeasible_fraction",
        "clipped_fraction",
        "cable_energy_j",
        "failure_rate",
        "return",
    ):
        assert set(a["per_scenario"]["paper"][metric]) == {"mean", "std", "ci95"}
        assert set(a["overall"][metric]) == {"mean", "std", "ci95"}
    meta = a["meta"]
    assert meta["seeds"] == [0, 1] and set(meta["scenario_hashes"]) == {"paper", "crosswind"}
    assert "numpy" in meta["packages"] and meta["git_sha"]
    assert a["scenarios"] == b["scenarios"] and a["overall"] == b["overall"]
    assert a["per_scenario"] == b["per_scenario"]


def test_scenario_file_and_plots(tmp_path, monkeypatch, capsys):
    (tmp_path / "gusty.toml").write_text(
        'name = "gusty"\nduration = 3.0\n[wind]\nbase = 4.0\n[[wind.gust]]\n'
        "start = 1.0\nperiod = 1.0\namplitude = 5.0\n"
    )
    monkeypatch.chdir(tmp_path)
    status, out, err = evaluate_in_process(
        capsys, "--scenario-file", "gusty.toml", "--seeds", "3", "--plot", "figs"
    )
    assert status == 0, err
    assert "gusty" in out
    names = sorted(p.name for p in (tmp_path / "figs").iterdir())
    assert names == sorted(
        f"{k}_gusty.png"
        for k in ("wind", "tracking_position", "tracking_velocity", "error", "tensions", "path3d")
    )
    assert all((tmp_path / "figs" / n).stat().st_size > 10_000 for n in names)


def test_leaderboard_writes_three_files(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    # the paper's scenario cut to its first 5 s (the gust starts at 4 s): every policy
    # runs, and the suite does not pay for 20 s of mpc
    paper = (Path(cable_env.__file__).parent / "scenario_files" / "paper.toml").read_text()
    short = paper.replace('name = "paper"', 'name = "paper-5s"').replace(
        "duration = 20.0", "duration = 5.0"
    )
    assert short.count("5s") == 1 and "duration = 5.0" in short
    (tmp_path / "paper-5s.toml").write_text(short)
    status, _, err = evaluate_in_process(
        capsys, "--leaderboard", "--scenario-file", "paper-5s.toml", "--seeds", "0",
        "--out", "lb",
    )  # fmt: skip
    assert status == 0, err
    status, subset, err = evaluate_in_process(
        capsys, "--leaderboard", "--scenario", "eog", "--seeds", "0", "--policies", "pd", "smc",
        "--out", "lb2",
    )  # fmt: skip
    assert status == 0, err
    doc2 = json.loads((tmp_path / "lb2" / "leaderboard.json").read_text())
    # msmc joins as the reference of the ratios (eog is a tracking scenario).
    assert set(doc2["policies"]) == {"pd", "smc", "msmc"}
    assert "added the reference policies msmc" in subset
    md = (tmp_path / "lb" / "leaderboard.md").read_text()
    csv = (tmp_path / "lb" / "leaderboard.csv").read_text().splitlines()
    doc = json.loads((tmp_path / "lb" / "leaderboard.json").read_text())
    assert doc["scenarios"]["paper-5s"]["track"] == "tracking"
    tracking = doc["ranking"]["tracking"]
    assert set(tracking) >= {"msmc", "smc", "pd", "pid", "ctc", "oracle"}
    ratios = [doc["policies"][p]["tracks"]["tracking"]["rmse_ratio_gmean"] for p in tracking]
    shown = [float(f"{r:.3g}") for r in ratios]  # ranked at the precision shown
    assert shown == sorted(shown) and doc["policies"]["msmc"]["tracks"]["tracking"][
        "rmse_ratio_gmean"
    ] == pytest.approx(1.0)
    assert len(csv) == len(tracking) + 1 and csv[0].startswith("policy,privileged,tracking.rank")
    assert "| 1 |" in md and doc["meta"]["episodes_per_policy"] == 1
    assert (tmp_path / "lb" / "pareto.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("--policy", "lqr"), "unknown policy 'lqr'"),
        (("--scenario", "hurricane"), "unknown scenario 'hurricane'"),
        (("--scenario-file", "broken.toml"), "invalid TOML"),
        (("--scenario-file", "absent.toml"), "scenario file not found: absent.toml"),
        (("--policy", "residual", "--model", "absent.zip"), "absent.zip"),
        (("--policy", "residual"), "needs --model"),
        (("--seeds", "1", "x"), "invalid int value"),
        (("--seeds", "-3"), "non-negative"),
        (("--split", "validation"), "invalid choice"),
    ],
)
def test_bad_input_is_one_line_and_no_traceback(tmp_path, monkeypatch, capsys, args, needle):
    (tmp_path / "broken.toml").write_text('name = "x"\n[wind\n')
    monkeypatch.chdir(tmp_path)
    try:  # in this process: an uncaught exception fails the test as a traceback would
        status, _, err = evaluate_in_process(capsys, *args)
    except SystemExit as exc:  # argparse's own errors
        status, err = exc.code, capsys.readouterr().err
    assert status != 0
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("error:") and needle in lines[0]


def test_bad_input_from_the_shell_is_one_line(tmp_path):
    """The refusals above from a fresh interpreter: nothing else reaches its stderr."""
    for args, needle in ((("--scenario", "hurricane"), "hurricane"), (("--seeds", "x"), "'x'")):
        assert needle in one_error_line(run(*args, cwd=tmp_path))


def test_interrupted_leaderboard_leaves_earlier_files_intact(tmp_path):
    out = tmp_path / "lb"
    out.mkdir()
    old = {
        name: f"old {name}\n" for name in ("leaderboard.md", "leaderboard.csv", "leaderboard.json")
    }
    for name, text in old.items():
        (out / name).write_text(text)
    proc = subprocess.Popen(
        [sys.executable, str(EVALUATE), "--leaderboard", "--policies", "msmc", "pd", "--out", "lb"],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    # The line printed as the work starts (however slow the imports on a busy machine),
    # then a moment: inside the run, which takes tens of seconds.
    assert "added the reference policies smc" in proc.stdout.readline()
    time.sleep(1.0)
    os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    # (.lock: the folder's writer lock, free again once the run ended)
    assert sorted(p.name for p in out.iterdir() if p.name != ".lock") == sorted(old)
    for name, text in old.items():
        assert (out / name).read_text() == text


# A controller that fills stderr (a pipe nobody reads yet), then presses Ctrl-C itself: the
# "interrupted" line then blocks, and the test presses Ctrl-C a second time meanwhile.
SECOND_CTRL_C = """
import os, pathlib, signal
import numpy as np

class Interrupts:
    def __init__(self, params, dt):
        self.calls = 0
    def reset(self, num_envs=None):
        pass
    def predict(self, obs, deterministic=True, episode_start=None, info=None):
        self.calls += 1
        if self.calls == 3:  # inside the run (the probe makes the first call)
            os.set_blocking(2, False)
            try:
                while True:
                    os.write(2, b" " * 4096)
            except BlockingIOError:
                pass
            os.set_blocking(2, True)
            pathlib.Path("stderr-full").touch()
            os.kill(os.getpid(), signal.SIGINT)
        return np.zeros((*np.shape(obs)[:-1], 4))
"""


def test_a_second_ctrl_c_still_exits_with_130(tmp_path):
    (tmp_path / "interrupts.py").write_text(SECOND_CTRL_C)
    (tmp_path / "short.toml").write_text('name = "short"\nduration = 1.0\n')
    proc = subprocess.Popen(
        [sys.executable, str(EVALUATE), "--policy", "interrupts:Interrupts",
         "--scenario-file", "short.toml", "--seeds", "0"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    deadline = time.monotonic() + 300
    while not (tmp_path / "stderr-full").exists():
        assert proc.poll() is None and time.monotonic() < deadline, "the run ended early"
        time.sleep(0.1)
    time.sleep(2.0)  # the first Ctrl-C is being handled: its message waits for the pipe
    os.kill(proc.pid, signal.SIGINT)  # the second Ctrl-C
    _, err = proc.communicate(timeout=120)
    # It used to end by the signal (status -2) with a traceback.
    assert proc.returncode == 130, err[-2000:]
    assert err.strip().splitlines()[-1] == b"interrupted: files written before stay as they were"
    assert b"Traceback" not in err
