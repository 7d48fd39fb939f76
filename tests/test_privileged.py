"""Privileged training of residual agents: the asymmetric critic, the teacher and its
distilled student (agents/privileged.py, agents/distill.py), and ``mpc`` as a base law
(agents/bases.py)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from clitools import ROOT
from conftest import TINY_HYPERPARAMETERS, TINY_TRAINING

from agents.distill import DistillArgs, distill
from agents.kinds import saved_agent
from agents.model_files import read_data
from agents.privileged import (
    PRIVILEGED_SIZE,
    PrivilegedVecEnv,
    policy_class_for,
    privileged_features,
)
from agents.residual import ResidualPolicy, ResidualVecEnv, load_residual_policy
from agents.residual_env import DEFAULT_CONFIG, FORCE_SCALE, ResidualCore
from agents.training import TrainArgs, train
from baselines import make_policy
from cable_env.bench.evaluation import rollout
from cable_env.sim.geometry import pulleys_of, structure_matrix
from cable_env.sim.params import PlantParams
from cable_env.vector_env import CableRobotVectorEnv

PLANT = PlantParams()


def _config(path: Path, **changes) -> Path:
    cfg = {"algo": "ppo", **TINY_TRAINING, "hyperparameters": TINY_HYPERPARAMETERS["ppo"]}
    path.write_text(yaml.safe_dump({**cfg, **changes}), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def privileged_runs(tmp_path_factory) -> dict[str, Path]:
    """A tiny asymmetric-critic run and a tiny teacher run (a few seconds each)."""
    root = tmp_path_factory.mktemp("privileged")
    out = {}
    for mode in ("critic", "teacher"):
        config = _config(root / f"{mode}.yaml", privileged=mode)
        train(TrainArgs("ppo", 128, 0, root / mode, config=config, progress=False))
        out[mode] = root / mode
    return out


def test_the_privileged_features_are_the_plants_true_state_and_wind():
    """The SB3 env's observation is the residual env's, then the features of its info."""
    env = PrivilegedVecEnv(ResidualVecEnv(3, ["gust-train"], config=DEFAULT_CONFIG).venv)
    twin = ResidualVecEnv(3, ["gust-train"], config=DEFAULT_CONFIG).venv
    env.seed(5)
    obs = env.reset()
    twin_obs, info = twin.reset(seed=[5, 6, 7])
    n = env.actor_inputs
    assert obs.shape == (3, n + PRIVILEGED_SIZE) == (3, env.observation_space.shape[0])
    for _ in range(40):
        env.step_async(np.zeros((3, 3)))
        obs, _, _, _ = env.step_wait()
        twin_obs, _, _, _, info = twin.step(np.zeros((3, 3)))
    assert np.array_equal(obs[:, :n], twin_obs)
    assert np.array_equal(obs[:, n:], privileged_features(info))
    got = privileged_features(info)
    assert np.allclose(got[:, :3], info["wind_force"] * FORCE_SCALE, atol=1e-6)
    error = np.clip((info["q_ref"] - info["q"]) * 100, -10, 10)
    assert np.allclose(got[:, 3:6], error, atol=1e-5)
    assert np.allclose(got[:, 9:], info["tensions"] * FORCE_SCALE, atol=1e-6)
    assert np.abs(info["wind_force"]).max() > 1.0  # gusts blow: the columns carry news


def test_an_asymmetric_critic_is_refused_for_sac_in_one_line(tmp_path):
    config = tmp_path / "sac.yaml"
    cfg = {"algo": "sac", **TINY_TRAINING, "hyperparameters": TINY_HYPERPARAMETERS["sac"]}
    config.write_text(yaml.safe_dump({**cfg, "privileged": "critic"}), encoding="utf-8")
    with pytest.raises(ValueError, match="asymmetric actor-critic for ppo"):
        train(TrainArgs("sac", 100, 0, tmp_path / "run", config=config, progress=False))
    assert not (tmp_path / "run").exists()


def test_the_asymmetric_actor_never_reads_the_privileged_columns(privileged_runs):
    path = privileged_runs["critic"] / "best_model.zip"
    policy = load_residual_policy(path, PLANT, PLANT.dt)
    model = policy.model
    assert type(model.policy).__name__ == "AsymmetricPolicy"
    assert policy_class_for(read_data(path)) is type(model.policy)
    with torch.no_grad():  # make every weight count, then vary the privileged columns
        for p in model.policy.parameters():
            p.add_(0.1 * torch.randn_like(p))
    n = model.observation_space.shape[0] - PRIVILEGED_SIZE
    obs = np.random.default_rng(0).normal(size=(5, n + PRIVILEGED_SIZE)).astype(np.float32)
    other = obs.copy()
    other[:, n:] = np.nan
    t = lambda x: torch.as_tensor(x)  # noqa: E731
    with torch.no_grad():
        a1 = model.policy.get_distribution(t(obs)).distribution.mean
        a2 = model.policy.get_distribution(t(other)).distribution.mean
        v1 = model.policy.predict_values(t(obs))
        shifted = obs.copy()
        shifted[:, n:] += 1.0
        v2 = model.policy.predict_values(t(shifted))
    assert torch.equal(a1, a2) and torch.isfinite(a1).all()
    assert not torch.allclose(v1, v2)  # the critic does read them


def test_a_critic_model_is_scored_as_a_plain_residual_with_finite_actions(privileged_runs):
    path = privileged_runs["critic"] / "best_model.zip"
    policy = load_residual_policy(path, PLANT, PLANT.dt)
    assert not policy.privileged and policy.mode == "critic"
    result = rollout(policy, "base-wind", [0])
    assert result.metrics[0]["failure_rate"] == 0 and result.metrics[0]["rmse_m"] < 0.01
    assert saved_agent(path)["agent"] == "residual"


def test_a_teacher_reads_the_plant_info_and_is_not_deployable(privileged_runs):
    path = privileged_runs["teacher"] / "best_model.zip"
    with pytest.raises(ValueError, match=r"teacher.*not a deployable policy"):
        load_residual_policy(path, PLANT, PLANT.dt)
    from agents.distill import _teacher

    _, model, _ = _teacher(privileged_runs["teacher"])
    teacher = ResidualPolicy(model, PLANT, PLANT.dt)
    assert teacher.privileged  # the evaluator hands it the plant's info
    result = rollout(teacher, "base-wind", [0])
    assert result.metrics[0]["failure_rate"] == 0


def test_distilling_a_run_that_is_no_teacher_is_one_error_line(privileged_runs, tmp_path, capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location("distill_cli", ROOT / "scripts" / "distill.py")
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "config.yaml").write_text("algo: [ppo\n", encoding="utf-8")
    for folder, needle in ((privileged_runs["critic"], "not the run of a PPO teacher"),
                           (broken, "invalid YAML")):  # fmt: skip
        assert cli.main(["--teacher", str(folder), "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and needle in err, err
    assert not (tmp_path / "out").exists()  # refused before anything was written


def test_distillation_fits_the_student_to_the_teacher(privileged_runs, tmp_path):
    """A teacher that asks for a constant residual: the student learns to ask for it too."""
    from agents.distill import _mean_action, _teacher

    folder = tmp_path / "teacher"
    folder.mkdir()
    source = privileged_runs["teacher"]
    (folder / "config.yaml").write_text((source / "config.yaml").read_text())
    _, model, _ = _teacher(source)
    target = torch.tensor([0.3, -0.2, 0.1])
    with torch.no_grad():
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.copy_(target)
    model.save(folder / "best_model.zip")
    args = DistillArgs(folder, tmp_path / "student", rounds=2, steps_per_round=64,
                       epochs=30, batch_size=64, learning_rate=3e-3, validate_every=2)  # fmt: skip
    out = distill(args)
    student = load_residual_policy(out / "student.zip", PLANT, PLANT.dt)
    assert not student.privileged and student.mode is None
    venv = ResidualVecEnv(4, ["base-wind", "gust-train"], config=student.config)
    venv.seed(11)
    obs = venv.reset()
    for _ in range(20):  # states of the kind distillation visits
        venv.step_async(np.zeros((4, 3)))
        obs, _, _, _ = venv.step_wait()
    with torch.no_grad():
        got = _mean_action(student.model.policy, torch.as_tensor(obs, dtype=torch.float32))
    assert torch.allclose(got.mean(0), target, atol=0.05)  # from 0 at the start
    info = saved_agent(out / "student.zip")
    assert info["distilled_from"].endswith("best_model.zip")
    assert len(info["commands"]) == 2  # the teacher's train.py, then this distillation
    history = json.loads((out / "history.json").read_text())
    assert [h["round"] for h in history] == [1, 2] and "rmse_ratio" in history[-1]
    assert json.loads((out / "best.json").read_text())["round"] == 2
    assert "privileged" not in read_data(out / "student.zip")["residual_config"]


def test_an_untrained_residual_on_mpc_is_mpc_step_for_step():
    env, twin = (CableRobotVectorEnv(3, scenario="gust-train") for _ in range(2))
    core = ResidualCore(PLANT, PLANT.dt, replace(DEFAULT_CONFIG, base="mpc"))
    mpc = make_policy("mpc", params=PLANT, dt=PLANT.dt)
    obs, _ = env.reset(seed=3)
    obs2, _ = twin.reset(seed=3)
    core.reset(3)
    mpc.reset(3)
    for k in range(120):
        start = np.full(3, k == 0)
        core.observe(obs, start)
        a = core.act(np.zeros((3, 3)))
        b = mpc.predict(obs2, True, start)
        assert np.array_equal(a, b), k
        obs, *_ = env.step(a)
        obs2, *_ = twin.step(b)


def test_a_residual_on_mpc_adds_its_force_to_mpcs_command():
    env = CableRobotVectorEnv(2, scenario="paper")
    core = ResidualCore(PLANT, PLANT.dt, replace(DEFAULT_CONFIG, base="mpc", filter_tau=0.0))
    obs, _ = env.reset(seed=0)
    core.observe(obs, np.ones(2, dtype=bool))
    base_cmd = core.base.policy.last_command.copy()
    action = core.act(np.array([[1.0, -1.0, 0.5], [0.0, 0.0, 0.0]]))
    tensions = PLANT.tension_min + 0.5 * (action + 1) * (PLANT.tension_max - PLANT.tension_min)
    w = structure_matrix(core._position, pulleys_of(PLANT))
    added = np.einsum("nij,nj->ni", w, tensions - base_cmd)
    assert np.allclose(added[0], core.scale * np.array([1.0, -1.0, 0.5]), atol=1e-3)
    assert np.allclose(added[1], 0.0, atol=1e-3)  # float32 actions round at 1e-6 N


def test_a_residual_on_mpc_is_its_own_learned_row(tmp_path):
    from cable_env.bench.policies import assign_models, make_policy

    config = _config(tmp_path / "mpc.yaml", residual={"base": "mpc"})
    train(TrainArgs("ppo", 128, 0, tmp_path / "run", config=config, progress=False))
    model = tmp_path / "run" / "best_model.zip"
    shipped = Path(__file__).resolve().parent.parent / "leaderboard" / "residual_ppo.zip"
    owners = assign_models([str(model), str(shipped)])
    assert owners == {"residual-mpc": str(model), "residual": str(shipped)}
    with pytest.raises(ValueError, match=r"on mpc\) ppo agent, scored as --policy residual-mpc"):
        make_policy("residual", PLANT, PLANT.dt, model=str(model))
    policy = make_policy("residual-mpc", PLANT, PLANT.dt, model=str(model))
    assert policy.config.base == "mpc" and policy.provenance["base"] == "mpc"
    assert policy.name == "residual-mpc"
