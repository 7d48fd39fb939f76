"""Outside RL tools as clients: RL Baselines3 Zoo trains on the envs, its models are
scored by ``evaluate.py``, and the CleanRL-style script runs end to end.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from clitools import (
    EVALUATE,
    ROOT,
    one_error_line,
    run,
)

# ------------------------------------------------------------------ RL Zoo and CleanRL
ZOO = ("-m", "rl_zoo3.train", "--gym-packages", "cable_env", "--eval-freq", "-1", "--seed", "0")


def _zoo(tmp_path: Path, env_id: str, *params: str) -> Path:
    res = subprocess.run(
        [
            sys.executable,
            *ZOO,
            *("--algo", "ppo", "--env", env_id, "-n", "512", "--log-folder", "logs"),
            *("--conf-file", str(ROOT / "hyperparams" / "ppo.yml")),
            *("-params", "n_envs:2", "n_steps:256", "batch_size:128", *params),
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    run_dir = tmp_path / "logs" / "ppo" / f"{env_id}_1"
    assert (run_dir / f"{env_id}.zip").is_file()
    return run_dir


@pytest.mark.slow
def test_rl_zoo_trains_on_the_plain_env(tmp_path):
    _zoo(tmp_path, "CableRobot-v0")


@pytest.mark.slow
def test_rl_zoo_residual_model_is_scored_by_evaluate_like_in_its_own_env(tmp_path):
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    import cable_env  # noqa: F401  (registers the env ids)

    run_dir = _zoo(tmp_path, "CableRobotResidual-v0", "normalize:True")
    model_file = run_dir / "CableRobotResidual-v0.zip"
    res = run(
        EVALUATE,
        *("--policy", "residual", "--model", str(model_file.relative_to(tmp_path))),
        *("--scenario", "paper", "--seeds", "0", "--json", "zoo.json"),
        cwd=tmp_path,
    )
    # Its VecNormalize statistics are a pickle: refused unless the user trusts the run.
    assert "vecnormalize.pkl: the observation statistics" in one_error_line(res)
    res = run(
        EVALUATE,
        *("--policy", "residual", "--model", str(model_file.relative_to(tmp_path))),
        *("--scenario", "paper", "--seeds", "0", "--json", "zoo.json", "--trust-pickle"),
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr
    scored = json.loads((tmp_path / "zoo.json").read_text())["per_seed"]["paper"]["rmse_m"][0]

    # Reference: the model in RL Zoo's own setting, the env with SB3's VecNormalize.
    stats = run_dir / "CableRobotResidual-v0" / "vecnormalize.pkl"
    norm = VecNormalize.load(
        str(stats), DummyVecEnv([lambda: gym.make("CableRobotResidual-v0", scenario="paper")])
    )
    norm.training = False
    model = PPO.load(model_file, device="cpu")
    env = gym.make("CableRobotResidual-v0", scenario="paper")
    obs, _ = env.reset(seed=0)
    errors, done = [], False
    while not done:
        action, _ = model.predict(norm.normalize_obs(obs[None]), deterministic=True)
        obs, _, terminated, truncated, info = env.step(action[0])
        errors.append(info["error_m"])
        done = terminated or truncated
    reference = float(np.sqrt(np.mean(np.square(errors))))
    # The evaluator feeds the network blocks of 128 rows (agents.residual.INFERENCE_ROWS),
    # which torch rounds differently from one row: equal to float32 rounding, not bits.
    # A normalisation applied wrongly would move the score by far more.
    assert scored == pytest.approx(reference, rel=1e-6)


@pytest.mark.slow
def test_cleanrl_script_runs_end_to_end(tmp_path):
    res = run(
        ROOT / "examples" / "cleanrl_ppo.py",
        *("--total-timesteps", "2048", "--num-envs", "2", "--num-steps", "512"),
        *("--eval-seeds", "0", "--out", "run", "--seed", "3"),
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    assert "iteration 2/2: 2048 steps" in res.stdout
    assert "evaluation on paper, seeds [0]: RMSE" in res.stdout
    import torch

    saved = torch.load(tmp_path / "run" / "agent.pt", weights_only=False)
    assert saved["obs_mean"].shape == (22,) and np.all(saved["obs_var"] > 0)
