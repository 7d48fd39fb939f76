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


# ------------------------------------------------------- untrusted model files (pickles)
SHIPPED = Path(__file__).resolve().parent.parent / "leaderboard" / "residual_ppo.zip"


class _Payload:
    """Unpickled, it writes ``marker``: what a hostile model file could do instead."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('ran')",))


def _pickled(marker: Path) -> str:
    import base64
    import pickle

    return base64.b64encode(pickle.dumps(_Payload(marker))).decode()


def _with_data(dst: Path, change) -> Path:
    """A copy of the shipped model whose ``data`` JSON went through ``change``."""
    import json
    import zipfile

    with zipfile.ZipFile(SHIPPED) as z:
        data = json.loads(z.read("data"))
    change(data)
    return _rewrite_entry(SHIPPED, dst, "data", json.dumps(data).encode())


def _load_shipped_like(path: Path, trust_pickle: bool = False):
    from agents.registry import load_residual
    from cable_env.scenarios import resolve_scenario

    spec = resolve_scenario("paper")
    return load_residual(spec.nominal, spec.plant.dt, model=path, trust_pickle=trust_pickle)


def test_a_pickle_in_a_model_file_never_runs(tmp_path, capsys):
    from clitools import evaluate_in_process

    marker = tmp_path / "marker"
    added = _with_data(
        tmp_path / "added.zip",
        lambda d: d.update(evil={":type:": "<class 'x'>", ":serialized:": _pickled(marker)}),
    )
    with pytest.raises(ValueError) as info:
        _load_shipped_like(added)
    assert f"{added}: its data entry holds a pickled 'evil'" in str(info.value)
    assert "--trust-pickle" in str(info.value)
    status, _, err = evaluate_in_process(
        capsys, "--policy", "residual", "--model", str(added), "--scenario", "paper",
        "--seeds", "0",
    )  # fmt: skip
    assert status == 2 and err.startswith("error: ") and err.count("\n") == 1
    status, _, err = evaluate_in_process(capsys, "--policy", "msmc", "--trust-pickle")
    assert (status, err) == (
        2,
        "error: --trust-pickle goes with --model (it is about model files)\n",
    )
    # A payload in place of an entry the loader rebuilds is never read either.
    swapped = _with_data(
        tmp_path / "swapped.zip",
        lambda d: d["policy_class"].update({":serialized:": _pickled(marker)}),
    )
    policy = _load_shipped_like(swapped)
    assert type(policy.model.policy).__name__ == "ActorCriticPolicy"
    assert not marker.exists()
    # The payloads are live: trusting the file runs them (and then fails on their None).
    with pytest.raises(ValueError, match="cannot load the ppo model"):
        _load_shipped_like(swapped, trust_pickle=True)
    assert marker.read_text() == "ran"


def test_shipped_model_loads_without_unpickling_and_scores_as_recorded(monkeypatch):
    import json

    from stable_baselines3.common import save_util

    from cable_env.bench.evaluation import rollout

    trusted = rollout(_load_shipped_like(SHIPPED, trust_pickle=True), "paper", [0]).metrics[0]

    class NoPickle:
        @staticmethod
        def loads(*args, **kwargs):
            raise AssertionError("a pickle in the model file was read")

    monkeypatch.setattr(save_util, "cloudpickle", NoPickle)
    safe = rollout(_load_shipped_like(SHIPPED), "paper", [0]).metrics[0]
    assert safe == trusted
    board = json.loads((SHIPPED.parent / "leaderboard.json").read_text())
    recorded = board["policies"]["residual"]["per_seed"]["paper"]["rmse_m"][0]
    assert safe["rmse_m"] == pytest.approx(recorded, rel=1e-6)


def test_a_model_entry_declaring_gigabytes_is_refused_before_reading(tmp_path):
    """A 28 MB zip can declare a 6 GiB entry; the declared size is checked first (the zip
    reader never returns more than it declares)."""
    import struct

    raw = bytearray(SHIPPED.read_bytes())
    at = raw.index(b"PK\x01\x02")  # central directory record of the first entry
    while raw[at + 46 : at + 46 + struct.unpack_from("<H", raw, at + 28)[0]] != b"policy.pth":
        at = raw.index(b"PK\x01\x02", at + 4)
    struct.pack_into("<I", raw, at + 24, 0xFFFF_FFF0)  # uncompressed size: ~4 GiB
    bomb = tmp_path / "bomb.zip"
    bomb.write_bytes(bytes(raw))
    with pytest.raises(ValueError) as info:
        _load_shipped_like(bomb)
    assert f"{bomb}: its entries unpack to " in str(info.value)
    assert "(policy.pth: 4294967280)" in str(info.value) and "refused before reading" in str(
        info.value
    )


def _zoo_run(tmp_path: Path, stats: bytes) -> Path:
    """An RL Zoo run folder of the shipped model, trained with ``normalize``."""
    import shutil

    run = tmp_path / "logs" / "ppo" / "CableRobotResidual-v0_1"
    settings = run / "CableRobotResidual-v0"
    settings.mkdir(parents=True)
    shutil.copy(SHIPPED, run / "CableRobotResidual-v0.zip")
    (settings / "config.yml").write_text("!!python/object/apply:collections.OrderedDict\n"
                                         "- - - normalize\n    - true\n")  # fmt: skip
    (settings / "args.yml").write_text("!!python/object/apply:collections.OrderedDict\n"
                                       "- - - env\n    - CableRobotResidual-v0\n")  # fmt: skip
    (settings / "vecnormalize.pkl").write_bytes(stats)
    return run / "CableRobotResidual-v0.zip"


def test_vecnormalize_pickle_is_read_only_when_trusted_and_checked(tmp_path):
    import pickle

    marker = tmp_path / "marker"
    model = _zoo_run(tmp_path, pickle.dumps(_Payload(marker)))
    stats = model.parent / "CableRobotResidual-v0" / "vecnormalize.pkl"
    with pytest.raises(ValueError) as info:
        _load_shipped_like(model)
    assert str(info.value).startswith(f"{stats}: the observation statistics of this RL Zoo")
    assert "--trust-pickle" in str(info.value) and not marker.exists()
    # Trusted, it is read (the payload runs) and what it held is checked.
    with pytest.raises(ValueError, match=r"holds a NoneType, not SB3's VecNormalize$"):
        _load_shipped_like(model, trust_pickle=True)
    assert marker.read_text() == "ran"
    stats.write_bytes(b"\x80\x04garbage")
    with pytest.raises(ValueError, match=rf"^{stats}: cannot read it \(\w+"):
        _load_shipped_like(model, trust_pickle=True)


def test_a_robots_action_does_not_depend_on_its_batch():
    """The shipped model on 1, 5 and 256 robots: each robot's action is bit for bit the
    same whatever else its batch holds (the evaluator batches scenarios together; torch
    rounds a 256-row product differently from a 5-row one)."""
    import numpy as np

    from cable_env.vector_env import CableRobotVectorEnv

    envs = CableRobotVectorEnv(256, scenario="dryden-severe")
    obs, _ = envs.reset(seed=list(range(256)))
    policy = _load_shipped_like(SHIPPED)
    actions = {}
    for n in (256, 5, 1):
        policy.reset(n)
        start = np.ones(n, dtype=bool)
        actions[n] = policy.predict(obs[:n], episode_start=start)
        for _ in range(3):  # a few steps of the policy's own state (observer, history)
            actions[n] = policy.predict(obs[:n], episode_start=np.zeros(n, dtype=bool))
    np.testing.assert_array_equal(actions[5], actions[256][:5])
    np.testing.assert_array_equal(actions[1], actions[256][:1])


@pytest.mark.parametrize(
    "name", ["residual_ppo", "residual_mpc_ppo", "ppo", "sac"], ids=lambda n: n
)
def test_a_rows_network_output_does_not_depend_on_where_it_sits_in_the_batch(name):
    """Each shipped network, as the evaluator calls it (``predict_in_blocks``): a row's
    action is bit for bit the same alone, in any subset and in any order of the others.
    (The test above keeps each robot at the same place in its block; at blocks of 8 rows
    torch rounded odd places differently from even ones, which this one catches.)"""
    import numpy as np

    from agents.residual import load_residual_policy, predict_in_blocks
    from agents.scratch import load_scratch_policy
    from cable_env.sim.params import PlantParams

    path = SHIPPED.parent / f"{name}.zip"
    if name.startswith("residual"):
        model = load_residual_policy(path, PlantParams(), 0.01).model
    else:
        model = load_scratch_policy(path, name).model
    k = model.observation_space.shape[0]
    rng = np.random.default_rng(0)
    # columns of scales 0.1 to 2: spread enough that few outputs saturate at the bounds
    obs = (rng.normal(size=(300, k)) * rng.uniform(0.1, 2.0, size=k)).astype(np.float32)
    actions = predict_in_blocks(model, obs)
    assert actions.shape == (300, model.action_space.shape[0])
    assert len(np.unique(actions, axis=0)) > 250  # distinct rows, not a saturated output
    for _ in range(3):
        order = rng.permutation(300)
        np.testing.assert_array_equal(predict_in_blocks(model, obs[order]), actions[order])
    for n in (1, 3, 37):
        rows = rng.choice(300, n, replace=False)
        np.testing.assert_array_equal(predict_in_blocks(model, obs[rows]), actions[rows])
