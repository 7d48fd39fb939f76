"""Agents trained from scratch on CableRobot-v0 itself (``train.py --agent scratch``):
the task, the model's record of what it is, and the evaluator's rows."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml
from clitools import ROOT, evaluate_in_process, one_error_line, run
from conftest import TINY_HYPERPARAMETERS, TINY_TRAINING

import cable_env  # noqa: F401  (registers CableRobot-v0)
from agents.kinds import INFO_KEY, check_model_kind, saved_agent
from agents.model_files import read_data
from agents.scratch import ScratchVecEnv, hover_action, scratch_spaces
from agents.training import TrainArgs, train
from cable_env.bench.policies import assign_models
from cable_env.scenarios import resolve_scenario
from cable_env.sim.geometry import structure_matrix
from cable_env.sim.params import PlantParams

SHIPPED_RESIDUAL = ROOT / "leaderboard" / "residual_ppo.zip"
TRAIN = ROOT / "train.py"


def _scratch_config(path: Path, algo: str) -> Path:
    """A seconds-long from-scratch config: the tiny test run without the residual's scale."""
    cfg = {k: v for k, v in TINY_TRAINING.items() if k != "residual_scale"}
    cfg = {"algo": algo, "agent": "scratch", "start_at_hover": True, **cfg}
    cfg["hyperparameters"] = TINY_HYPERPARAMETERS[algo]
    path.write_text(yaml.safe_dump(cfg), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def scratch_run(tmp_path_factory) -> dict[str, Path]:
    """One tiny PPO and one tiny SAC run from scratch (a few seconds each)."""
    root = tmp_path_factory.mktemp("scratch")
    out = {}
    for algo, steps in (("ppo", 256), ("sac", 120)):
        config = _scratch_config(root / f"{algo}.yaml", algo)
        train(TrainArgs(algo, steps, 0, root / algo, config=config, progress=False,
                        agent="scratch"))  # fmt: skip
        out[algo] = root / algo / "best_model.zip"
    return out


def test_the_scratch_task_is_cable_robot_v0s_own_spaces_and_steps():
    env = gym.make("CableRobot-v0", scenario="paper")
    obs_space, act_space = scratch_spaces()
    assert obs_space == env.observation_space and act_space == env.action_space
    assert act_space.shape == (4,) and obs_space.shape == (22,)
    venv = ScratchVecEnv(2, ["paper"])
    assert venv.observation_space == env.observation_space
    assert venv.action_space == env.action_space
    # Robot 0 of the SB3 adapter is the single env seeded alike, step for step.
    venv.seed(7)
    obs = venv.reset()
    single, _ = env.reset(seed=7)
    np.testing.assert_array_equal(obs[0], single)
    rng = np.random.default_rng(0)
    for _ in range(50):
        action = rng.uniform(-0.9, -0.6, (2, 4)).astype(np.float32)
        venv.step_async(action)
        obs, reward, _, _ = venv.step_wait()
        single, r, *_ = env.step(action[0])
        np.testing.assert_array_equal(obs[0], single)
        assert reward[0] == np.float32(r)


def test_hover_action_holds_the_payload_still_at_the_frame_centre():
    p = PlantParams()
    action = hover_action(p)
    tensions = p.tension_min + (action + 1.0) / 2.0 * (p.tension_max - p.tension_min)
    centre = np.array([[p.frame_length / 2, p.frame_width / 2, p.pulley_height / 2]])
    force = structure_matrix(centre, p)[0] @ tensions
    np.testing.assert_allclose(force, [0.0, 0.0, p.mass * p.gravity], atol=1e-9)
    assert np.ptp(action) < 1e-12  # the centre is symmetric: four equal cables
    assert -0.8 < action[0] < -0.78  # 31.1 N of the 5–250 N range


def test_a_scratch_model_says_what_it_is_and_how_it_was_trained(scratch_run):
    for algo, path in scratch_run.items():
        info = read_data(path)[INFO_KEY]
        assert info["agent"] == "scratch" and info["algo"] == algo
        assert info["env"] == "CableRobot-v0" and info["seed"] == 0
        assert len(info["commands"]) == 1 and info["commands"][0].startswith("python")
        assert saved_agent(path) == info
        assert check_model_kind(path, algo) == info
    # A model saved before the record existed is a residual agent.
    assert saved_agent(SHIPPED_RESIDUAL) == {"agent": "residual", "algo": "ppo"}


def test_the_evaluator_scores_a_scratch_model_as_its_own_rollout(scratch_run, tmp_path, capsys):
    from stable_baselines3 import PPO

    path = scratch_run["ppo"]
    out = tmp_path / "ppo.json"
    status, _, err = evaluate_in_process(
        capsys, "--policy", "ppo", "--model", str(path), "--scenario", "paper",
        "--seeds", "3", "--json", str(out),
    )  # fmt: skip
    assert status == 0, err
    doc = json.loads(out.read_text())
    assert doc["policy"] == "ppo" and doc["privileged"] is False
    provenance = doc["provenance"]
    assert provenance["agent"] == "scratch" and provenance["algo"] == "ppo"
    assert provenance["commands"] == read_data(path)[INFO_KEY]["commands"]
    # The same network stepping the plain env, one observation at a time.
    model = PPO.load(path, device="cpu")
    env = gym.make("CableRobot-v0", scenario="paper")
    obs, _ = env.reset(seed=3)
    errors = []
    while True:
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        errors.append(info["error_m"])
        if terminated or truncated:
            break
    # A failed episode is scored over the scenario's length, its last error held.
    steps = resolve_scenario("paper").steps
    errors += [errors[-1]] * (steps - len(errors))
    rmse = float(np.sqrt(np.mean(np.square(errors))))
    assert doc["per_scenario"]["paper"]["failure_rate"]["mean"] == float(terminated)
    scored = doc["per_scenario"]["paper"]["rmse_m"]["mean"]
    # float32 rounding of the network's blocks of 128 rows against single rows
    assert scored == pytest.approx(rmse, rel=1e-6)


def test_a_model_given_to_the_wrong_policy_is_one_error_line(scratch_run, capsys):
    cases = (
        ("ppo", SHIPPED_RESIDUAL, "holds a residual (on msmc) ppo agent, scored as --policy"),
        ("residual", scratch_run["ppo"], "holds a from-scratch ppo agent, scored as --policy ppo"),
        ("sac", scratch_run["ppo"], "scored as --policy ppo, not --policy sac"),
        ("ppo", scratch_run["sac"], "holds a from-scratch sac agent, scored as --policy sac"),
    )
    for policy, model, needle in cases:
        status, _, err = evaluate_in_process(
            capsys, "--policy", policy, "--model", str(model), "--scenario", "paper"
        )
        assert status == 2 and err.count("\n") == 1 and needle in err, err


def test_leaderboard_models_go_to_the_policies_they_are_models_of(scratch_run, tmp_path):
    residual, ppo, sac = str(SHIPPED_RESIDUAL), str(scratch_run["ppo"]), str(scratch_run["sac"])
    assert assign_models([ppo, residual, sac]) == {"ppo": ppo, "residual": residual, "sac": sac}
    assert assign_models(None) == {}
    with pytest.raises(ValueError, match="both models of policy 'ppo'"):
        assign_models([ppo, ppo])
    junk = tmp_path / "junk.zip"
    junk.write_text("not a zip")
    with pytest.raises(ValueError, match=r"--model .*junk\.zip: no one learned policy takes it"):
        assign_models([junk])


def test_a_leaderboard_holds_the_learned_rows_with_their_training(scratch_run, tmp_path, capsys):
    out = tmp_path / "board"
    status, _, err = evaluate_in_process(
        capsys, "--leaderboard", "--policies", "ppo", "residual", "--scenario", "paper",
        "--seeds", "0", "--model", str(SHIPPED_RESIDUAL), str(scratch_run["ppo"]),
        "--out", str(out),
    )  # fmt: skip
    assert status == 0, err
    rows = json.loads((out / "leaderboard.json").read_text())["policies"]
    assert {"ppo", "residual", "msmc", "smc"} <= set(rows)
    assert rows["ppo"]["privileged"] is False and rows["residual"]["privileged"] is False
    assert rows["ppo"]["provenance"]["agent"] == "scratch"
    assert rows["residual"]["provenance"]["agent"] == "residual"
    assert rows["residual"]["provenance"]["base"] == "msmc"


def test_several_models_without_the_leaderboard_are_refused(scratch_run, capsys):
    status, _, err = evaluate_in_process(
        capsys, "--policy", "ppo", "--model", str(scratch_run["ppo"]),
        "--model", str(scratch_run["ppo"]), "--scenario", "paper",
    )  # fmt: skip
    assert status == 2 and "one policy takes one model" in err and err.count("\n") == 1


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("--agent", "bad"), "argument --agent: invalid choice: 'bad'"),
        (("--agent", "scratch", "--config", "RESIDUAL"), "written for a residual agent"),
        (("--agent", "scratch", "--config", "SCALED"), "residual_scale is not a setting of"),
        (("--agent", "scratch", "--algo", "td3"), "no shipped config for a scratch td3 agent"),
    ],
)  # fmt: skip
def test_train_refuses_a_bad_agent_in_one_line(tmp_path, tiny_training_config, args, needle):
    configs = {
        "RESIDUAL": tiny_training_config("ppo"),
        "SCALED": tiny_training_config(
            "ppo", name="scaled", agent="scratch"
        ),  # the tiny run sets a scale
    }
    args = [str(configs.get(a, a)) for a in args]
    if "--algo" not in args:
        args += ["--algo", "ppo"]
    res = run(TRAIN, *args, "--timesteps", "100", "--out", str(tmp_path / "run"), cwd=tmp_path)
    assert needle in one_error_line(res)
    assert not (tmp_path / "run").exists()


def test_a_residual_run_is_not_resumed_as_a_scratch_one(tmp_path, tiny_training_config):
    out = tmp_path / "run"
    train(TrainArgs("ppo", 128, 0, out, config=tiny_training_config("ppo"), progress=False))
    assert read_data(out / "best_model.zip")[INFO_KEY]["agent"] == "residual"
    with pytest.raises(ValueError, match="trains a residual agent, not a scratch one"):
        train(TrainArgs("ppo", 256, 0, out, resume=True, progress=False, agent="scratch"))
