"""Saved models (:mod:`agents.residual`): a model of another env or a damaged file is one line."""

from __future__ import annotations

from pathlib import Path

import pytest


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
