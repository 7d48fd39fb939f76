"""``train.py``'s run folders (:mod:`agents.training`, :mod:`agents.runs`): settings checked
before the folder is made, checkpoints that survive a kill or Ctrl-C, resume.
"""

from __future__ import annotations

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
