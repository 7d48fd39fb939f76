"""``train.py``'s run folders (:mod:`agents.training`, :mod:`agents.runs`): settings checked
before the folder is made, checkpoints that survive a kill or Ctrl-C, resume.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from clitools import ROOT, file_mode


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
        ({"task": {"bogus": 1}}, "task: unknown setting(s) ['bogus']; known: ['error_scale'"),
        ({"task": [1]}, "task must be a mapping of settings, got [1]"),
        ({"task": {"max_error": "far"}}, "task: TaskParams.max_error: must be a non-negative"),
        ({"hyperparameters": {"learning_rate": "fast"}},
         "hyperparameters: learning_rate must be a finite number, got 'fast'"),
        ({"hyperparameters": {"gamma": 5}}, "hyperparameters: gamma must be in [0, 1], got 5"),
        ({"privileged": "actor"}, "privileged must be one of critic, teacher, got 'actor'"),
        ({"residual": {"base": "mpc-oracle"}}, "residual base 'mpc-oracle' is privileged"),
        ({"hyperparameters": {"n_epochs": 2.5}}, "n_epochs must be an integer, got 2.5"),
        ({"hyperparameters": {"normalize_advantage": 1}}, "must be true or false, got 1"),
        ({"hyperparameters": {"rollout_buffer_class": "x"}}, "takes a Python object"),
        ({"policy_kwargs": {"net_arch": [-5]}}, "net_arch must be a list of layer widths"),
        ({"policy_kwargs": {"net_arch": {"pi": [8], "qf": [8]}}}, "mapping of such lists by pi"),
        ({"policy_kwargs": {"activation_fn": "relu"}},
         "policy_kwargs: activation_fn takes a Python object, which a config file cannot give"),
        ({"policy_kwargs": {"log_std_int": -1}}, "policy_kwargs: 'log_std_int' is not an argument "
         "of stable_baselines3.common.policies.ActorCriticPolicy; did you mean log_std_init?"),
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
    assert str(info.value).startswith(str(tmp_path / "cfg.yaml"))
    assert not out.exists()


def _train_script():
    import importlib.util

    spec = importlib.util.spec_from_file_location("_train_script", ROOT / "train.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    return script.main


def _one_error(capsys, main, *argv: str) -> str:
    capsys.readouterr()
    try:
        status = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse's refusals
        status = exc.code
    err = capsys.readouterr().err
    assert status == 2 and err.startswith("error: ") and err.count("\n") == 1, err
    return err.strip()


def test_unreadable_config_and_output_paths_are_one_line(
    tmp_path, tiny_training_config, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    main = _train_script()
    run = ("--algo", "ppo", "--timesteps", "300", "--no-progress")
    cfg = tiny_training_config("ppo", name="cfg")
    assert _one_error(capsys, main, *run, "--out", "", "--config", cfg) == (
        "error: --out: the path is empty"
    )
    assert _one_error(capsys, main, *run, "--out", "r", "--config", "") == (
        "error: --config: the path is empty"
    )
    err = _one_error(capsys, main, *run, "--out", "r", "--config", "/dev/zero")
    assert err == "error: /dev/zero: is not a regular file (a FIFO, socket or device); refused"
    os.mkfifo(tmp_path / "fifo.yaml")  # nobody writes it: reading would wait forever
    err = _one_error(capsys, main, *run, "--out", "r", "--config", tmp_path / "fifo.yaml")
    assert "fifo.yaml: is not a regular file" in err
    (tmp_path / "big.yaml").write_bytes(b"#" * (2**20 + 1))
    assert "than the 1048576 bytes a config file may have" in _one_error(
        capsys, main, *run, "--out", "r", "--config", tmp_path / "big.yaml"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.yaml", "cfg.yaml", "fifo.yaml"]


def _hold_lock(folder: Path):
    """Another process holding ``folder``'s lock, as a live train.py does."""
    import subprocess
    import sys

    code = (
        "import sys, time\nfrom cable_env.inputs import FolderLock\n"
        "with FolderLock(sys.argv[1]):\n    print('held', flush=True)\n    time.sleep(120)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code, str(folder)], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_a_live_run_folder_is_refused_naming_its_process(tmp_path, tiny_training_config, capsys):
    out = tmp_path / "run"
    (out / "checkpoints").mkdir(parents=True)
    cfg = tiny_training_config("ppo", name="cfg")
    (out / "config.yaml").write_text(cfg.read_text())
    (out / "checkpoints" / "ckpt_100_steps.zip").write_bytes(b"the live run's")
    holder = _hold_lock(out)
    try:
        main = _train_script()
        run = ("--algo", "ppo", "--timesteps", "300", "--out", out, "--no-progress")
        for extra in (("--config", cfg, "--overwrite"), ("--resume",), ("--config", cfg)):
            err = _one_error(capsys, main, *run, *extra)
            assert f"{out}: training run is in use by process {holder.pid}" in err, err
        assert (out / "checkpoints" / "ckpt_100_steps.zip").read_bytes() == b"the live run's"
        assert sorted(p.name for p in out.iterdir()) == [".lock", "checkpoints", "config.yaml"]
    finally:
        holder.kill()
        holder.wait()


def _resumable(tmp_path: Path, cfg_file: Path, config: str | None = None) -> Path:
    """A run folder as --resume finds it (its checkpoints are not reached by the checks)."""
    out = tmp_path / "run"
    out.mkdir()
    (out / "config.yaml").write_text(config or cfg_file.read_text())
    (out / "args.json").write_text('{"seed": 0}')
    return out


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (("config.yaml", "n_envs: 2", "n_envs: [4]"),
         "config.yaml: n_envs (robots stepped together) must be an integer ≥ 1, got [4]"),
        (("config.yaml", "n_envs: 2", "n_envs: 2\ntask: {bogus: 1}"), "task: unknown setting"),
        (("best.json", "", '{"score": "x", "step": 10}'),
         "best.json: has score 'x', not a finite number; restore it, or delete it"),
        (("best.json", "", '{"score": 0.5, "step": -1}'), "best.json: has step -1"),
        (("best.json", "", "{torn"), "best.json: unreadable (Expecting property name"),
    ],
)  # fmt: skip
def test_resume_checks_the_files_a_user_may_have_edited(
    tmp_path, tiny_training_config, edit, needle
):
    from agents.training import TrainArgs, train

    cfg = tiny_training_config("ppo", name="cfg")
    out = _resumable(tmp_path, cfg)
    name, old, new = edit
    text = (out / name).read_text() if (out / name).exists() else ""
    (out / name).write_text(text.replace(old, new) if old else new)
    with pytest.raises(ValueError) as info:
        train(TrainArgs("ppo", 900, 0, out, resume=True, progress=False))
    assert needle in str(info.value) and str(out / name) in str(info.value)


def test_a_run_that_fails_before_its_first_checkpoint_leaves_nothing(
    tmp_path, tiny_training_config, monkeypatch
):
    """A diverging run (gamma 5 used to get this far) leaves no folder that a fresh run
    refuses and --resume cannot use."""
    from stable_baselines3.common.callbacks import BaseCallback

    import agents.training as training
    from agents.runs import TrainingFailed, claim_folder

    class Diverges(BaseCallback):
        def _on_step(self) -> bool:
            raise RuntimeError("Expected parameter loc to satisfy the constraint Real()")

    monkeypatch.setattr(training, "_callbacks", lambda *args: Diverges())
    out = tmp_path / "run"
    cfg = tiny_training_config("ppo", name="cfg")
    with pytest.raises(TrainingFailed) as info:
        training.train(training.TrainArgs("ppo", 300, 0, out, config=cfg, progress=False))
    assert str(info.value).startswith("training stopped at step ")
    assert "RuntimeError: Expected parameter loc" in str(info.value)
    assert str(info.value).endswith(
        "no checkpoint had been written, so the run's files were removed"
    )
    assert not out.exists()
    claim_folder(out, overwrite=False)  # a fresh run may start there


class _BytesModel:
    """Saves ``payload`` into whatever SB3's save() is given (a path or a file)."""

    def __init__(self, payload: bytes) -> None:
        self.payload = payload

    def save(self, target) -> None:
        if hasattr(target, "write"):
            target.write(self.payload)
        else:
            Path(target).write_bytes(self.payload)


def test_best_model_and_its_score_are_written_as_one_set(tmp_path):
    from types import SimpleNamespace

    from agents.training import ValidationCallback
    from cable_env.bench.files import OutputError

    (tmp_path / "best_model.zip").write_bytes(b"old model")
    best = {"score": 1.0, "step": 100}
    callback = SimpleNamespace(
        best=dict(best), best_model_save_path=str(tmp_path), best_file=tmp_path / "best.json",
        best_mean_reward=-1.0,
    )  # fmt: skip
    (tmp_path / "best.json").symlink_to("/dev/full")  # its write fails: the disk is full
    with pytest.raises(OutputError, match=r"best\.json: No space left"):
        ValidationCallback.record(callback, _BytesModel(b"new model"), {"score": 0.5}, 200)
    assert (tmp_path / "best_model.zip").read_bytes() == b"old model"
    assert callback.best == best
    (tmp_path / "best.json").unlink()
    assert ValidationCallback.record(callback, _BytesModel(b"new model"), {"score": 0.5}, 200)
    assert (tmp_path / "best_model.zip").read_bytes() == b"new model"
    assert json.loads((tmp_path / "best.json").read_text()) == {"score": 0.5, "step": 200}


def test_checkpoints_and_replay_buffers_load_back_without_pickles(tmp_path, monkeypatch, capsys):
    import base64
    import pickle
    import zipfile

    from stable_baselines3 import SAC
    from stable_baselines3.common import save_util

    from agents.residual import ResidualVecEnv
    from agents.runs import load_checkpoint, save_checkpoint
    from agents.sb3_settings import sb3_kwargs

    cfg = {"hyperparameters": {"buffer_size": 64, "learning_starts": 8, "batch_size": 8},
           "policy_kwargs": {"net_arch": [8]}}  # fmt: skip
    env = ResidualVecEnv(2, "calm")
    model = SAC("MlpPolicy", env, device="cpu", seed=0, **sb3_kwargs(cfg, "sac"))
    model.learn(40)
    path = save_checkpoint(model, tmp_path, model.num_timesteps)
    assert sorted(p.suffix for p in tmp_path.iterdir()) == [".npz", ".zip"]

    class NoPickle:
        @staticmethod
        def loads(*args, **kwargs):
            raise AssertionError("a pickle in the checkpoint was read")

    monkeypatch.setattr(save_util, "cloudpickle", NoPickle)
    kwargs = sb3_kwargs(cfg, "sac")
    loaded, _, steps = load_checkpoint(SAC, [(path, 40)], kwargs, env, device="cpu")
    assert steps == 40 and loaded.num_timesteps == model.num_timesteps
    for name in ("observations", "actions", "rewards", "dones"):
        assert np.array_equal(
            getattr(loaded.replay_buffer, name), getattr(model.replay_buffer, name)
        )
    assert (loaded.replay_buffer.pos, loaded.replay_buffer.full) == (20, False)
    assert capsys.readouterr().err == ""
    # A checkpoint carrying a pickle that cannot be rebuilt is skipped, never unpickled.
    marker = tmp_path / "marker"
    with zipfile.ZipFile(path) as z:
        entries = {n: z.read(n) for n in z.namelist()}
    data = json.loads(entries["data"])
    code = pickle.dumps(_Payload(marker))
    data["evil"] = {":serialized:": base64.b64encode(code).decode()}
    forged = tmp_path / "ckpt_80_steps.zip"
    with zipfile.ZipFile(forged, "w") as z:
        for name, raw in {**entries, "data": json.dumps(data).encode()}.items():
            z.writestr(name, raw)
    (tmp_path / "ckpt_80_steps_replay_buffer.pkl").write_bytes(code)
    _, used, _ = load_checkpoint(SAC, [(forged, 80), (path, 40)], kwargs, env, device="cpu")
    assert used == path and not marker.exists()
    assert "skipping checkpoint" in capsys.readouterr().err
    # Only a pickled buffer beside a checkpoint: not read, the buffer starts empty.
    (tmp_path / "ckpt_40_steps_replay_buffer.npz").rename(tmp_path / "moved.npz")
    (tmp_path / "ckpt_40_steps_replay_buffer.pkl").write_bytes(code)
    loaded, _, _ = load_checkpoint(SAC, [(path, 40)], kwargs, env, device="cpu")
    assert "is a pickle, which is never read" in capsys.readouterr().err
    assert loaded.replay_buffer.pos == 0 and not marker.exists()


class _Payload:
    """Unpickled, it writes ``marker``."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('ran')",))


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
    assert file_mode(out / "config.yaml") == 0o666 & ~_umask()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@pytest.mark.slow
def test_ctrl_c_during_training_writes_a_checkpoint(tmp_path, tiny_training_config):
    import subprocess
    import sys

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


def test_a_residual_on_another_base_trains_and_scores_on_that_base(tmp_path, tiny_training_config):
    """``residual: {base: pd-dob}``: the saved model carries its base, and the residual
    policy built from it acts as pd-dob plus the (zero-initialised) residual."""
    from agents.residual import load_residual_policy, saved_residual_config
    from agents.training import TrainArgs, train
    from baselines import make_policy
    from cable_env.vector_env import CableRobotVectorEnv

    out = tmp_path / "run"
    cfg = tiny_training_config("ppo", name="cfg", residual={"base": "pd-dob"})
    train(TrainArgs("ppo", 200, 0, out, config=cfg, progress=False))
    envs = CableRobotVectorEnv(2, scenario="paper")
    policy = load_residual_policy(out / "model.zip", envs.nominal_params, envs.dt)
    assert saved_residual_config(policy.model).base == "pd-dob"
    assert policy.core.base.name == "pd-dob"
    base = make_policy("pd-dob", params=envs.nominal_params, dt=envs.dt)
    obs, _ = envs.reset(seed=[0, 1])
    policy.reset(2)
    base.reset(2)
    # The residual policy's base force is pd-dob's, step for step, whatever the residual.
    for _ in range(5):
        policy.predict(obs)
        b = base.predict(obs)
        np.testing.assert_array_equal(policy.core.base_force, base.last_force)
        obs, *_ = envs.step(b)
