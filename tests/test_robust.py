"""Edges of the command line and the output files (``docs/design.md`` §10).

Every refused input here gets one ``error: ...`` line and exit status 2, before any work
starts; every output goes through :mod:`cable_env.bench.files`.
"""

from __future__ import annotations

import contextlib
import os
import signal
import stat
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cable_env.bench import files
from cable_env.bench.files import (
    OutputError,
    check_output_dir,
    check_output_file,
    save_via,
    write_atomic,
    write_together,
)


# ------------------------------------------------------------------------ output files
@pytest.fixture
def umask_027():
    old = os.umask(0o027)
    try:
        yield 0o027
    finally:
        os.umask(old)


def _mode(path: Path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_new_file_gets_the_usual_mode_not_0600(tmp_path, umask_027):
    out = write_atomic(tmp_path / "a" / "r.json", "{}\n")
    assert _mode(out) == 0o666 & ~0o027
    assert out.read_text() == "{}\n"


def test_existing_file_keeps_its_mode(tmp_path):
    path = tmp_path / "r.json"
    path.write_text("old")
    os.chmod(path, 0o604)
    write_atomic(path, b"new")
    assert _mode(path) == 0o604
    assert path.read_bytes() == b"new"


def test_symlink_is_written_through_to_its_target(tmp_path):
    real = tmp_path / "store" / "results.json"
    real.parent.mkdir()
    real.write_text("old")
    link = tmp_path / "results.json"
    link.symlink_to(real)
    assert write_atomic(link, "new") == real
    assert link.is_symlink()
    assert real.read_text() == "new"
    # The temporary file was made beside the target, not beside the link.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.json", "store"]
    assert [p.name for p in real.parent.iterdir()] == ["results.json"]


def test_dangling_symlink_creates_its_target(tmp_path):
    link = tmp_path / "out.json"
    link.symlink_to(tmp_path / "made" / "real.json")
    write_atomic(link, "x")
    assert link.is_symlink() and (tmp_path / "made" / "real.json").read_text() == "x"


def test_fifo_is_written_in_place_never_replaced(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()))
    reader.start()
    write_atomic(fifo, "through the pipe")
    reader.join(timeout=10)
    assert got == [b"through the pipe"]
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)


def test_dev_stdout_on_a_pipe_is_written_into_the_pipe():
    import subprocess
    import sys

    code = "from cable_env.bench.files import write_atomic; write_atomic('/dev/stdout', 'hi\\n')"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout == "hi\n"


@pytest.mark.skipif(
    not (os.path.exists("/dev/full") and stat.S_ISCHR(os.stat("/dev/full").st_mode)),
    reason="no /dev/full",
)
def test_full_device_is_one_line_error_and_stays_a_device():
    with pytest.raises(OutputError, match=r"^cannot write /dev/full: No space left on device$"):
        write_atomic("/dev/full", "x")
    assert stat.S_ISCHR(os.stat("/dev/full").st_mode)


def test_folder_as_output_file_is_an_error(tmp_path):
    with pytest.raises(OutputError, match="it is a folder"):
        write_atomic(tmp_path, "x")
    with pytest.raises(OutputError, match="it is a folder"):
        check_output_file(tmp_path)


def test_output_checks_before_the_work(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(OutputError, match="is not a folder"):
        check_output_file(blocker / "r.json")
    with pytest.raises(OutputError, match="not a folder"):
        check_output_dir(blocker)
    check_output_file(tmp_path / "new" / "deeper" / "r.json")
    check_output_dir(tmp_path / "new" / "deeper")
    assert not (tmp_path / "new").exists()  # a check makes nothing


def test_write_together_fails_before_replacing_anything(tmp_path):
    first = tmp_path / "a.md"
    first.write_text("old")
    (tmp_path / "blocker").write_text("")
    with pytest.raises(OutputError):
        write_together({first: "new", tmp_path / "blocker" / "b.csv": "new"})
    assert first.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.md", "blocker"]


def test_write_together_defers_ctrl_c_until_the_whole_set_is_replaced(tmp_path, monkeypatch):
    paths = [tmp_path / n for n in ("leaderboard.md", "leaderboard.csv", "leaderboard.json")]
    for p in paths:
        p.write_text("old")
    real_replace = os.replace
    calls = []

    def replace_then_interrupt(src, dst):
        real_replace(src, dst)
        calls.append(dst)
        if len(calls) == 1:
            signal.raise_signal(signal.SIGINT)  # a Ctrl-C between the renames

    monkeypatch.setattr(files.os, "replace", replace_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        write_together({p: "new" for p in paths})
    assert [p.read_text() for p in paths] == ["new", "new", "new"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in paths)


def test_write_together_refuses_a_fifo_nobody_reads_before_replacing_anything(tmp_path):
    fifo, regular = tmp_path / "pipe", tmp_path / "leaderboard.md"
    os.mkfifo(fifo)
    regular.write_text("old")
    outcome: list[BaseException | None] = []

    def attempt() -> None:
        try:
            write_together({regular: "new", fifo: "into the pipe"})
            outcome.append(None)
        except BaseException as exc:  # handed to the test thread
            outcome.append(exc)

    worker = threading.Thread(target=attempt, daemon=True)
    worker.start()
    worker.join(timeout=10)
    assert not worker.is_alive(), "write_together waited for a reader of the FIFO"
    assert isinstance(outcome[0], OutputError) and "FIFO that nobody reads" in str(outcome[0])
    assert regular.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["leaderboard.md", "pipe"]


def test_write_together_writes_a_read_fifo_before_deferring_the_signals(tmp_path, monkeypatch):
    fifo, regular = tmp_path / "pipe", tmp_path / "leaderboard.md"
    os.mkfifo(fifo)
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()))
    reader.start()
    time.sleep(0.2)  # the reader waits in open(): the FIFO has a reader
    real = files._signals_deferred
    written_before: list[bool] = []

    @contextlib.contextmanager
    def deferred():  # the FIFO is written and closed before the signals are held
        reader.join(timeout=10)
        written_before.append(bool(got) and got[-1] == b"into the pipe")
        with real():
            yield

    monkeypatch.setattr(files, "_signals_deferred", deferred)
    write_together({regular: "new", fifo: "into the pipe"})
    assert written_before == [True] and regular.read_text() == "new"


def test_save_via_keeps_the_suffix_and_the_mode(tmp_path, umask_027):
    seen = []

    def writer(tmp: Path) -> None:
        seen.append(tmp)
        tmp.write_bytes(b"\x89PNG")

    out = save_via(tmp_path / "fig.png", writer)
    assert seen[0].parent == tmp_path and seen[0].suffix == ".png"
    assert out.read_bytes() == b"\x89PNG" and _mode(out) == 0o640
    assert [p.name for p in tmp_path.iterdir()] == ["fig.png"]


def test_save_via_leaves_no_temp_file_when_the_writer_fails(tmp_path):
    def broken(tmp: Path) -> None:
        tmp.write_bytes(b"half")
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError):
        save_via(tmp_path / "m.zip", broken)
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- scenarios
def _scenario_error(data: dict) -> str:
    from cable_env.scenarios import ScenarioError, scenario_from_dict

    with pytest.raises(ScenarioError) as info:
        scenario_from_dict({"name": "s", "duration": 2.0, **data}, source="s.toml")
    message = str(info.value)
    assert message.startswith("s.toml: field '") and "\n" not in message
    return message


@pytest.mark.parametrize(
    ("data", "field", "problem"),
    [
        ({"duration": 1e9}, "duration", "longer than the 3600 s"),
        ({"plant": {"substeps": 100_000_000}}, "plant.substeps", "at most 1000"),
        ({"duration": 0.005}, "plant.dt", "longer than the duration"),
        ({"plant": {"dt": 1e-7}}, "plant.dt", "at most 1000000"),
        ({"name": ""}, "name", "non-empty"),
        ({"name": "   "}, "name", "non-empty"),
        ({"initial_offset": [float("nan"), 0.0, 0.0]}, "initial_offset", "finite"),
        ({"initial_offset": [0.0, float("inf"), 0.0]}, "initial_offset", "finite"),
        # 3 km/s on a 3 m circle: ω = 1000 rad/s.
        ({"trajectory_params": {"omega": 1000.0}}, "trajectory", "at most 10 m/s"),
        # 9 m/s on a 0.2 m circle needs 405 m/s², 2 kN of pull from 1 kN of cables.
        (
            {"trajectory_params": {"radius": 0.2, "omega": 45.0}},
            "trajectory",
            "the four cables pull at most 1000 N",
        ),
        # A 10 ms move of 9 m falls between two 10 ms samples: caught as a jump.
        (
            {
                "duration": 20.0,
                "trajectory": "point_to_point",
                "trajectory_params": {"move_time": 0.01},
            },
            "trajectory",
            "at most 10 m/s",
        ),
        (
            {"trajectory": "point_to_point", "trajectory_params": {"waypoints": "abc"}},
            "trajectory_params.waypoints",
            "expected an array of [x, y, z] points",
        ),
        (
            {
                "trajectory": "point_to_point",
                "trajectory_params": {"waypoints": [[6, 4, 4], [7, "x", 4]]},
            },
            "trajectory_params.waypoints[1]",
            "expected [x, y, z], three finite numbers",
        ),
    ],
)
def test_absurd_scenarios_are_refused_naming_the_field(data, field, problem):
    message = _scenario_error(data)
    assert f"field '{field}'" in message and problem in message


def test_the_paper_reference_is_within_the_bounds():
    from cable_env.scenarios import MAX_REFERENCE_SPEED, get_scenario

    s = get_scenario("paper")
    t = np.linspace(0.0, s.duration, 2001)
    _, qd, _ = s.trajectory(t)
    # Analytic circle: speed r ω, centripetal acceleration r ω².
    r, w = s.trajectory.radius, s.trajectory.omega
    np.testing.assert_allclose(np.linalg.norm(qd[:, :2], axis=1), r * w, rtol=1e-9)
    assert r * w < MAX_REFERENCE_SPEED
    assert s.plant.mass * np.hypot(r * w * w, s.plant.gravity) < 4 * s.plant.tension_max


def test_python_built_scenario_rejects_nan_offset():
    from cable_env.scenarios import Scenario, ScenarioError

    with pytest.raises(ScenarioError, match="initial_offset"):
        Scenario(name="x", initial_offset=(float("nan"), 0.0, 0.0))


@settings(max_examples=30, deadline=None)
@given(duration=st.floats(min_value=3600.001, max_value=1e15))
def test_any_duration_beyond_an_hour_is_refused(duration):
    assert "field 'duration'" in _scenario_error({"duration": duration})


def test_invalid_utf8_and_missing_file_name_the_file(tmp_path):
    from cable_env.scenarios import ScenarioError, load_scenario

    bad = tmp_path / "latin1.toml"
    bad.write_bytes('name = "böe"\n'.encode("latin-1"))
    with pytest.raises(ScenarioError, match=r"latin1\.toml: not UTF-8 text \(byte 9 is 0xf6\)"):
        load_scenario(bad)
    with pytest.raises(ScenarioError, match=r"^scenario file not found: .*absent\.toml$"):
        load_scenario(tmp_path / "absent.toml")


def test_make_with_scenario_none_is_the_default_and_junk_is_one_line():
    import gymnasium as gym

    import cable_env  # noqa: F401  (registers the env)
    from cable_env.scenarios import ScenarioError
    from cable_env.simulation import ScenarioPool

    assert [s.name for s in ScenarioPool(None).entries] == ["paper"]
    env = gym.make("CableRobot-v0", scenario=None)
    try:
        env.reset(seed=0)
        assert env.unwrapped.scenario.name == "paper"
    finally:
        env.close()
    with pytest.raises(ScenarioError, match="got int 5"):
        ScenarioPool(5)


# ------------------------------------------------------------------------ evaluate.py
ROOT = Path(__file__).resolve().parent.parent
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
    assert _mode(real) == 0o644
    assert set(json.loads(real.read_text())["scenarios"]) == {"a", "b"}


# ------------------------------------------------------------------------ saved models
@pytest.fixture(scope="module")
def pendulum_model(tmp_path_factory):
    """A tiny SB3 PPO of another environment (Pendulum: 3 observations, 1 action)."""
    import gymnasium as gym
    from stable_baselines3 import PPO

    path = tmp_path_factory.mktemp("models") / "pendulum.zip"
    env = gym.make("Pendulum-v1")
    PPO("MlpPolicy", env, n_steps=64, batch_size=32, policy_kwargs={"net_arch": [8]}).save(path)
    env.close()
    return path


def _rewrite_entry(src: Path, dst: Path, entry: str, content: bytes) -> Path:
    import zipfile

    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            zout.writestr(item, content if item.filename == entry else zin.read(item.filename))
    return dst


def _load(path: Path):
    from agents.residual import load_residual_policy
    from cable_env.sim.params import PlantParams

    return load_residual_policy(path, PlantParams(), 0.01)


def test_model_of_another_env_is_refused_at_load_naming_both_shapes(pendulum_model):
    with pytest.raises(ValueError) as info:
        _load(pendulum_model)
    message = str(info.value)
    assert "observations (3,) and actions (1,)" in message
    assert "the residual agent here has observations (28,) and actions (3,)" in message


@pytest.mark.parametrize(
    ("entry", "content", "needle"),
    [
        ("policy.pth", b"\x00garbage" * 8, "policy.pth inside the model is damaged"),
        ("data", b"{not json", "malformed model: its 'data' entry is not JSON"),
        ("data", b"[1, 2]", "malformed model: its 'data' entry has no policy_class table"),
        ("data", b"\xff\xfe", "malformed model: its 'data' entry is not JSON"),
    ],
)
def test_damaged_model_is_one_line(pendulum_model, tmp_path, entry, content, needle):
    broken = _rewrite_entry(pendulum_model, tmp_path / "broken.zip", entry, content)
    with pytest.raises(ValueError) as info:
        _load(broken)
    assert needle in str(info.value) and "\n" not in str(info.value)


# -------------------------------------------------------------------------- train.py
@pytest.mark.parametrize(
    ("changes", "needle"),
    [
        ({"hyperparameters": {"n_epoch": 1}}, "'n_epoch' is not an argument of "
         "stable_baselines3.PPO; did you mean n_epochs?"),
        ({"hyperparameters": {"seed": 3}}, "hyperparameters: seed is set by train.py"),
        ({"n_envs": 0}, "n_envs (robots stepped together) must be an integer ≥ 1, got 0"),
        ({"eval_freq": -1}, "eval_freq (steps between validations) must be an integer ≥ 1"),
        ({"checkpoint_freq": 0}, "checkpoint_freq (steps between checkpoints) must be"),
        ({"eval_seeds": [1, 1]}, "eval_seeds must be a list of distinct"),
        ({"hyperparameters": {"n_steps": 10**13}}, "the ppo buffer needs about"),
    ],
)  # fmt: skip
def test_bad_settings_are_refused_before_the_folder_is_made(
    tmp_path, tiny_training_config, changes, needle
):
    from agents.training import TrainArgs, train

    out = tmp_path / "run"
    with pytest.raises(ValueError) as info:
        train(
            TrainArgs(
                "ppo",
                300,
                0,
                out,
                config=tiny_training_config("ppo", name="cfg", **changes),
                progress=False,
            )
        )
    assert needle in str(info.value)
    assert not out.exists()


def test_replay_buffer_estimate_matches_sb3(tmp_path):
    """The memory check's formula against what SB3's ReplayBuffer really allocates."""
    from gymnasium import spaces
    from stable_baselines3.common.buffers import ReplayBuffer

    from agents.runs import buffer_bytes

    obs = spaces.Box(-1, 1, (28,), np.float32)
    act = spaces.Box(-1, 1, (3,), np.float32)
    buf = ReplayBuffer(1000, obs, act, device="cpu", n_envs=1)
    real = sum(
        getattr(buf, name).nbytes
        for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")
    )
    cfg = {"n_envs": 1, "hyperparameters": {"buffer_size": 1000}}
    assert buffer_bytes(cfg, "sac", 28, 3) == real


class _FakeModel:
    """Saves whatever bytes it holds; ``fail`` makes the save die half-way."""

    def __init__(self, payload: bytes, fail: bool = False) -> None:
        self.payload, self.fail = payload, fail

    def save(self, path) -> None:
        Path(path).write_bytes(self.payload[: len(self.payload) // 2])
        if self.fail:
            raise KeyboardInterrupt  # killed during the save
        Path(path).write_bytes(self.payload)


def test_a_save_killed_half_way_leaves_the_old_checkpoint(tmp_path):
    from agents.runs import save_checkpoint

    folder = tmp_path / "checkpoints"
    save_checkpoint(_FakeModel(b"first model"), folder, 100)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(_FakeModel(b"second model", fail=True), folder, 100)
    assert (folder / "ckpt_100_steps.zip").read_bytes() == b"first model"
    assert [p.name for p in folder.iterdir()] == ["ckpt_100_steps.zip"]


def test_ctrl_c_before_training_promises_no_checkpoint(
    tmp_path, tiny_training_config, monkeypatch, capsys
):
    import importlib.util

    import agents.training as training

    def interrupted(*args, **kwargs):
        (Path(args[0].out)).mkdir(parents=True, exist_ok=True)
        (Path(args[0].out) / "config.yaml").write_text("algo: ppo\n")
        raise KeyboardInterrupt

    monkeypatch.setattr(training, "_train", interrupted)
    spec = importlib.util.spec_from_file_location("_train_script", ROOT / "train.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    out = tmp_path / "run"
    status = script.main(
        ["--algo", "ppo", "--timesteps", "300", "--out", str(out), "--config",
         str(tiny_training_config("ppo", name="cfg")), "--no-progress"]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert status == 130
    assert "no checkpoint was written" in err and "--resume" not in err
    assert not out.exists()  # the half-made folder is gone


@pytest.mark.slow
def test_run_folder_belongs_to_one_run(tmp_path, tiny_training_config, capsys):
    import json
    import zipfile

    from stable_baselines3 import PPO

    from agents.runs import NothingToDo, checkpoint_paths
    from agents.training import TrainArgs, train

    out, cfg = tmp_path / "run", tiny_training_config("ppo", name="cfg")
    train(TrainArgs("ppo", 300, 0, out, config=cfg, progress=False))
    done = checkpoint_paths(out / "checkpoints")[0][1]
    assert done >= 300
    # A fresh run into it is refused, naming what is there; nothing changed.
    best = (out / "best.json").read_text()
    with pytest.raises(ValueError, match=r"already holds a run .*--resume.*--overwrite"):
        train(TrainArgs("ppo", 300, 1, out, config=cfg, progress=False))
    assert (out / "best.json").read_text() == best
    # Resume at or below the steps done: nothing to do; another seed: refused.
    for steps in (done, 100):
        with pytest.raises(NothingToDo, match=f"has trained {done} steps"):
            train(TrainArgs("ppo", steps, 0, out, resume=True, progress=False))
    with pytest.raises(ValueError, match="started with --seed 0, not 1"):
        train(TrainArgs("ppo", 900, 1, out, resume=True, progress=False))
    # A truncated newest checkpoint is skipped with a warning; the older one is used.
    newest = checkpoint_paths(out / "checkpoints")[0][0]
    data = newest.read_bytes()
    newest.write_bytes(data[: len(data) // 2])
    capsys.readouterr()
    train(TrainArgs("ppo", 600, 0, out, resume=True, progress=False))
    assert f"warning: skipping unreadable checkpoint {newest}" in capsys.readouterr().err
    assert PPO.load(out / "model.zip", device="cpu").num_timesteps >= 600
    # --overwrite starts clean: no file of the old run survives beside the new args.
    train(TrainArgs("ppo", 300, 1, out, config=cfg, progress=False, overwrite=True))
    assert json.loads((out / "args.json").read_text())["seed"] == 1
    assert json.loads((out / "best.json").read_text())["step"] <= 384
    assert all(s <= 384 for _, s in checkpoint_paths(out / "checkpoints"))
    assert not list(out.glob("args_resume_*.json"))
    assert len((out / "command.txt").read_text().splitlines()) == 1
    with zipfile.ZipFile(out / "model.zip") as z:
        assert z.testzip() is None
    assert _mode(out / "config.yaml") == 0o666 & ~_umask()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@pytest.mark.slow
def test_ctrl_c_during_training_writes_a_checkpoint(tmp_path, tiny_training_config):
    import subprocess
    import sys
    import time

    from agents.runs import readable_checkpoints

    out = tmp_path / "run"
    cfg = tiny_training_config("ppo", name="cfg", checkpoint_freq=10**9)  # no periodic checkpoint
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "train.py"), "--algo", "ppo", "--timesteps", "10000000",
         "--out", str(out), "--config", str(cfg), "--no-progress"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 300
    while not (out / "tb").is_dir() and time.monotonic() < deadline:  # learning has begun
        time.sleep(0.2)
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    found = readable_checkpoints(out / "checkpoints")
    assert len(found) == 1
    path, steps = found[0]
    assert f"interrupted at step {steps}: checkpoint {path} written" in err
    assert "continue with --resume" in err and "Traceback" not in err


def test_resume_falls_back_past_a_truncated_newest_checkpoint(tmp_path, capsys):
    import zipfile

    from agents.runs import readable_checkpoints

    def checkpoint(steps: int) -> Path:
        path = tmp_path / f"ckpt_{steps}_steps.zip"
        with zipfile.ZipFile(path, "w") as z:
            z.writestr("data", '{"policy_class": {}}')
        return path

    checkpoint(100)
    middle = checkpoint(200)
    newest = checkpoint(300)
    newest.write_bytes(newest.read_bytes()[:20])  # what a kill during a save leaves
    (tmp_path / "ckpt_x_steps.zip").write_text("not a checkpoint name")
    assert [s for _, s in readable_checkpoints(tmp_path)] == [200, 100]
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"warning: skipping unreadable checkpoint {newest}")
    middle.write_bytes(b"")
    assert readable_checkpoints(tmp_path)[0][1] == 100


def test_a_merged_builtin_policy_is_privileged_as_the_registry_says():
    from cable_env.bench.board import _builtin_privileged
    from cable_env.bench.policies import make_policy

    assert _builtin_privileged(make_policy, "oracle") is True
    assert _builtin_privileged(make_policy, "mpc-oracle") is True
    assert _builtin_privileged(make_policy, "pid") is False
    assert _builtin_privileged(make_policy, "residual") is False  # needs a model
