"""Residual agents: exact MSMC at zero residual, smoke training, save/load, resume, errors."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from agents.residual import (
    ResidualPolicy,
    ResidualVecEnv,
    algorithm_class,
    load_residual_policy,
    zero_last_layer,
)
from agents.training import TrainArgs, load_config, train
from baselines import make_policy
from cable_env.bench.evaluation import rollout
from cable_env.scenarios import get_scenario
from cable_env.sim.params import PlantParams

ROOT = Path(__file__).resolve().parent.parent
P = PlantParams()
DT = 0.01


@pytest.mark.parametrize("algo", ["sac", "td3", "ppo"])
def test_untrained_residual_is_exactly_msmc(algo):
    env = ResidualVecEnv(2, "train")
    kwargs = {"policy_kwargs": {"net_arch": [8, 8]}}
    if algo == "ppo":
        kwargs["n_steps"] = 64
    model = algorithm_class(algo)("MlpPolicy", env, seed=0, device="cpu", **kwargs)
    zero_last_layer(model)
    residual = ResidualPolicy(model, P, DT, 20.0)
    msmc = make_policy("msmc", params=P, dt=DT)
    # 5 s of a turbulent wind: long enough for the observer and the switching to act
    spec = dataclasses.replace(get_scenario("dryden-moderate"), duration=5.0)
    a = rollout(residual, spec, [0, 1])
    b = rollout(msmc, spec, [0, 1])
    for ta, tb in zip(a.traces, b.traces, strict=True):
        np.testing.assert_array_equal(ta.tensions_cmd, tb.tensions_cmd)
        np.testing.assert_array_equal(ta.error, tb.error)


def test_training_env_follows_sb3_conventions():
    env = ResidualVecEnv(3, ["calm"], task=None)
    env.seed(5)
    obs = env.reset()
    assert obs.shape == (3, 28) and obs.dtype == np.float32
    assert env.observation_space.contains(obs[0])
    np.testing.assert_allclose(obs[:, 22:25], env.core.base_force * 0.01, rtol=1e-6)
    ends = 0
    for _ in range(2000):
        env.step_async(np.zeros((3, 3), dtype=np.float32))
        obs, _, dones, infos = env.step_wait()
        for i in np.flatnonzero(dones):
            ends += 1
            assert infos[i]["TimeLimit.truncated"] is True
            assert infos[i]["terminal_observation"].shape == (28,)
    assert ends == 3  # every robot's 20 s episode ended at the same step and restarted


@pytest.mark.parametrize("algo", ["sac", "td3", "ppo"])
def test_smoke_training_save_load_and_resume(tmp_path, tiny_training_config, algo):
    out = tmp_path / "run"
    cfg = tiny_training_config(algo)
    train(TrainArgs(algo, 300, 0, out, config=cfg, progress=False))
    for name in (
        "model.zip",
        "best_model.zip",
        "config.yaml",
        "args.json",
        "command.txt",
        "profile.json",
        "best.json",
    ):
        assert (out / name).is_file(), name
    assert any((out / "tb").rglob("events.out.tfevents.*"))
    assert (out / "checkpoints" / "ckpt_300_steps.zip").is_file() or any(
        (out / "checkpoints").glob("ckpt_*_steps.zip")
    )
    saved = yaml.safe_load((out / "config.yaml").read_text())
    assert saved["algo"] == algo and saved["n_envs"] == 2
    # Save/load: the loaded agent acts exactly as the in-memory one.
    model = algorithm_class(algo).load(out / "model.zip", device="cpu")
    loaded = load_residual_policy(out / "model.zip", P, DT)
    direct = ResidualPolicy(model, P, DT, saved["residual_scale"])
    a = rollout(loaded, "paper", [3])
    b = rollout(direct, "paper", [3])
    np.testing.assert_array_equal(a.traces[0].tensions_cmd, b.traces[0].tensions_cmd)
    # Resume continues the step count from the last checkpoint.
    steps_before = model.num_timesteps
    train(TrainArgs(algo, 600, 0, out, resume=True, progress=False))
    resumed = algorithm_class(algo).load(out / "model.zip", device="cpu")
    assert resumed.num_timesteps >= 600 > steps_before
    assert json.loads((out / "profile.json").read_text())["timesteps"] >= 600


def test_train_refuses_to_overwrite_and_checks_configs(tmp_path, tiny_training_config):
    out = tmp_path / "run"
    train(TrainArgs("sac", 100, 0, out, config=tiny_training_config("sac"), progress=False))
    with pytest.raises(ValueError, match="already holds a run"):
        train(TrainArgs("sac", 100, 0, out, config=tiny_training_config("sac"), progress=False))
    bad = tmp_path / "bad.yaml"
    bad.write_text("algo: sac\nlearning_rat: 0.1\n")
    with pytest.raises(ValueError, match="unknown field"):
        load_config("sac", bad)
    with pytest.raises(ValueError, match="unknown algorithm"):
        load_config("dqn")
    for algo in ("sac", "td3", "ppo"):
        assert load_config(algo)["hyperparameters"]  # the shipped files parse


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("--algo", "dqn", "--timesteps", "10", "--out", "r"), "unknown algorithm 'dqn'"),
        (("--algo", "sac", "--timesteps", "ten", "--out", "r"), "invalid int value"),
        (("--algo", "sac", "--timesteps", "10", "--out", "r", "--resume"), "no run to continue"),
        (("--algo", "sac", "--timesteps", "10"), "required"),
    ],
)
def test_train_cli_bad_input_is_one_line(tmp_path, monkeypatch, capsys, args, needle):
    import importlib.util

    spec = importlib.util.spec_from_file_location("_train_cli", ROOT / "train.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    monkeypatch.chdir(tmp_path)
    capsys.readouterr()
    try:  # in this process: an uncaught exception fails the test as a traceback would
        status = script.main(list(args))
    except SystemExit as exc:  # argparse's own errors
        status = exc.code
    err = capsys.readouterr().err
    assert status != 0
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and needle in lines[0], err


def test_train_cli_bad_input_from_the_shell_is_one_line(tmp_path):
    """A refusal from a fresh interpreter: nothing else reaches its stderr."""
    res = subprocess.run(
        [
            sys.executable,
            str(ROOT / "train.py"),
            *("--algo", "dqn", "--timesteps", "10", "--out", "r"),
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode != 0 and "Traceback" not in res.stderr
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "unknown algorithm 'dqn'" in lines[0], res.stderr


def test_shaped_training_saves_its_task_and_validates_against_msmc(tmp_path, tiny_training_config):
    from agents.residual import saved_residual_config
    from agents.training import validate

    shaping = {"filter_tau": 0.05, "previous_residual": True, "history": 1, "fine_error": True}
    cfg = tiny_training_config(
        "ppo",
        residual_scale=6.0,
        residual=shaping,
        caps={"temporal": 0.5, "spatial": 0.5, "batch_size": 16},
    )
    out = tmp_path / "run"
    train(TrainArgs("ppo", 128, 0, out, config=cfg, progress=False))
    model = algorithm_class("ppo").load(out / "model.zip", device="cpu")
    saved = saved_residual_config(model)
    assert saved.scale == 6.0 and saved.filter_tau == 0.05 and saved.history == 1
    policy = load_residual_policy(out / "model.zip", P, DT)
    assert policy.core.observation_space.shape == (22 + 6 + 6 + 3 + 6,)
    assert json.loads((out / "best.json").read_text())["score"] > 0
    # An agent that outputs zero is MSMC: both ratios are exactly 1.
    zero_last_layer(model)
    result = validate(model, yaml.safe_load((out / "config.yaml").read_text()), P, DT)
    assert result["rmse_ratio"] == 1.0 and result["tv_ratio"] == 1.0
    assert result["score"] == 1.0


def test_models_saved_before_shaping_load_with_the_legacy_task():
    from agents.residual import saved_residual_config
    from agents.residual_env import LEGACY_CONFIG

    class Old:
        residual_config = {"residual_scale": 7.0, "base": "msmc"}

    config = saved_residual_config(Old())
    assert config.scale == 7.0 and config.observation_size == 28
    assert config == LEGACY_CONFIG.__class__(scale=7.0)
    assert saved_residual_config(Old(), scale=3.0).scale == 3.0


def test_config_rejects_bad_residual_and_caps_blocks(tmp_path):
    for block, needle in (
        ({"residual": {"filter_tau": -1}}, "filter_tau must be finite"),
        ({"residual": {"scale": 3}}, "set the scale as residual_scale"),
        ({"caps": {"temporal": "big"}}, "caps temporal must be a number"),
        ({"selection_tv_ratio": 0}, "selection_tv_ratio must be a positive number"),
    ):
        path = tmp_path / "c.yaml"
        path.write_text(yaml.safe_dump({"algo": "ppo", **block}))
        with pytest.raises(ValueError, match=needle):
            load_config("ppo", path)


def test_validation_and_checkpoints_fall_due_by_robot_steps_not_by_calls():
    """64 robots per vector step, every 250 000 steps: due at the first vector step at or
    past 250 000, 500 000, … from the session's start, as the shipped runs were validated
    (SB3's call counting would drift to 1 000 192 by the fourth)."""
    from agents.training import StepSchedule

    schedule = StepSchedule(250_000)
    schedule.start(0)
    due = [n for n in range(64, 1_000_064 + 1, 64) if schedule.due(n)]
    assert due == [250_048, 500_032, 750_016, 1_000_000]
    resumed = StepSchedule(100)
    resumed.start(1_000)
    assert [n for n in range(1_030, 1_400, 30) if resumed.due(n)] == [1_120, 1_210, 1_300]
    assert not StepSchedule(0).due(10**9)
