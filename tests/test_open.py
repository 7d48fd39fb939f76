"""Users' own controllers, outside RL tools as clients, sweeps on Ray, submitted entries."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parent.parent
EVALUATE = ROOT / "evaluate.py"
LQR_FILE = ROOT / "examples" / "lqr_controller.py"

# A user's module: the built-in msmc behind a factory, and controllers that break the
# protocol in one way each.
USER_MODULE = '''
import numpy as np
from baselines import make_policy

NOT_CALLABLE = 3.0

def make(params, dt):
    return make_policy("msmc", params=params, dt=dt)

class NoPredict:
    def __init__(self, params, dt):
        pass
    def reset(self, num_envs=None):
        pass

class _Fixed:
    privileged = False
    def __init__(self, params, dt, value, width=4):
        self.value, self.width = value, width
    def reset(self, num_envs=None):
        pass
    def predict(self, obs, deterministic=True, episode_start=None, info=None):
        return np.full((*np.shape(obs)[:-1], self.width), self.value)

def wrong_shape(params, dt):
    return _Fixed(params, dt, 0.0, width=3)

def nan_action(params, dt):
    return _Fixed(params, dt, float("nan"))

def raises(params, dt):
    raise RuntimeError("gains not set")

class SB3Style(_Fixed):
    """Returns SB3's (action, state) pair."""
    def __init__(self, params, dt):
        super().__init__(params, dt, 0.5)
    def predict(self, obs, deterministic=True, episode_start=None, info=None):
        return super().predict(obs), None

class Recorder:
    """Remembers what the evaluator handed it."""
    privileged = False
    seen = []
    def __init__(self, params, dt, **kwargs):
        self.kwargs = kwargs
        self.name = "recorder"
    def reset(self, num_envs=None):
        pass
    def predict(self, obs, deterministic=True, episode_start=None, info=None):
        type(self).seen.append((self.kwargs, info))
        return np.zeros((len(obs), 4))

class PrivilegedRecorder(Recorder):
    privileged = True
    seen = []
'''


def run(script: Path, *args: str, cwd: Path, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(script), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def one_error_line(res: subprocess.CompletedProcess) -> str:
    assert res.returncode == 2, res.stdout + res.stderr
    assert "Traceback" not in res.stderr
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("error: ")
    return lines[0]


def _load_example():
    spec = importlib.util.spec_from_file_location("lqr_controller_example", LQR_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_importing_the_packages_imports_no_heavy_extra():
    code = (
        "import sys, cable_env, baselines, agents, agents.registry, agents.sweep;"
        "from cable_env.bench import policies; policies.registered();"
        "print(sorted(m for m in ('ray', 'optuna', 'rl_zoo3') if m in sys.modules))"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"


@settings(max_examples=30, deadline=None)
@given(
    mass=st.floats(0.5, 50.0),
    e_max=st.floats(1e-3, 1.0),
    v_max=st.floats(1e-3, 1.0),
    u_max=st.floats(0.1, 100.0),
)
def test_example_lqr_gains_match_the_double_integrator_closed_form(mass, e_max, v_max, u_max):
    # For m ë = −v and cost ∫ q1 e² + q2 ė² + r v²: K_p = √(q1/r), K_d = √(q2/r + 2 m K_p).
    kp, kd = _load_example().lqr_gains(mass, e_max, v_max, u_max)
    q1, q2, r = 1 / e_max**2, 1 / v_max**2, 1 / u_max**2
    assert kp == pytest.approx(np.sqrt(q1 / r), rel=1e-6)
    assert kd == pytest.approx(np.sqrt(q2 / r + 2 * mass * np.sqrt(q1 / r)), rel=1e-6)


def test_user_policy_is_scored_exactly_like_the_builtin(tmp_path):
    (tmp_path / "mine.py").write_text(USER_MODULE)
    common = ("--scenario", "paper", "--seeds", "0", "1")
    user = run(EVALUATE, "--policy", "mine:make", *common, "--json", "u.json", cwd=tmp_path)
    assert user.returncode == 0, user.stderr
    builtin = run(EVALUATE, "--policy", "msmc", *common, "--json", "b.json", cwd=tmp_path)
    assert builtin.returncode == 0, builtin.stderr
    u = json.loads((tmp_path / "u.json").read_text())
    b = json.loads((tmp_path / "b.json").read_text())
    assert u["scenarios"] == b["scenarios"]
    assert u["overall"] == b["overall"]
    assert u["policy"] == "mine:make" and u["privileged"] is False
    prov = u["provenance"]
    assert prov["module"] == "mine" and prov["attribute"] == "make"
    assert Path(prov["file"]) == (tmp_path / "mine.py").resolve()
    assert prov["sha256"] == hashlib.sha256((tmp_path / "mine.py").read_bytes()).hexdigest()
    assert prov["git_sha"] is None  # a temp folder is no repository


def evaluate_in_process(capsys, *argv: str) -> tuple[int, str, str]:
    """``evaluate.py`` in this process (no interpreter start): status, stdout, stderr."""
    spec = importlib.util.spec_from_file_location("evaluate_cli", EVALUATE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    capsys.readouterr()
    status = module.main(list(argv))
    out = capsys.readouterr()
    return status, out.out, out.err


@pytest.mark.parametrize(
    ("attr", "needle"),
    [
        ("absent", "has no 'absent'"),
        ("NOT_CALLABLE", "not a class or factory"),
        ("NoPredict", "no predict() method"),
        ("wrong_shape", "shape (1, 3)"),
        ("nan_action", "non-finite actions"),
        ("raises", "RuntimeError: gains not set (mine.py:"),
    ],
)
def test_a_broken_user_policy_is_one_error_line_before_the_work(tmp_path, capsys, attr, needle):
    (tmp_path / "mine.py").write_text(USER_MODULE)
    out = tmp_path / "out.json"
    status, stdout, stderr = evaluate_in_process(
        capsys, "--policy", f"{tmp_path / 'mine.py'}:{attr}", "--json", str(out)
    )
    assert status == 2
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), stderr
    assert needle in lines[0] and f"mine.py:{attr}" in lines[0]
    assert stdout == "" and not out.exists()  # nothing ran: the probe failed first


def test_an_unimportable_user_module_is_one_error_line(tmp_path):
    assert "no module named 'nosuch'" in one_error_line(
        run(EVALUATE, "--policy", "nosuch.module:make", cwd=tmp_path)
    )
    assert "no such file" in one_error_line(
        run(EVALUATE, "--policy", "absent.py:make", cwd=tmp_path)
    )


def test_only_a_privileged_user_policy_gets_the_true_plant_and_info(tmp_path):
    from cable_env.bench.evaluation import rollout
    from cable_env.bench.policies import make_policy
    from cable_env.scenarios import get_scenario

    path = tmp_path / "recorders.py"
    path.write_text(USER_MODULE)
    spec = get_scenario("mass-mismatch")  # true plant differs from the nominal one
    assert spec.plant != spec.nominal
    seen = {}
    for attr in ("Recorder", "PrivilegedRecorder"):
        policy = make_policy(f"{path}:{attr}", spec.nominal, spec.plant.dt, true_params=spec.plant)
        rollout(policy, spec, [0])
        seen[attr] = (policy.privileged, type(policy.inner).seen)
    privileged, calls = seen["PrivilegedRecorder"]
    assert privileged and calls[0][0] == {"true_params": spec.plant}
    assert all(info is not None and "wind_force" in info for _, info in calls)
    privileged, calls = seen["Recorder"]
    assert not privileged and calls[0][0] == {}
    assert all(info is None for _, info in calls)


def test_sb3_style_returns_and_checked_names(tmp_path):
    from cable_env.bench.policies import load_user_factory, make_policy, policy_names
    from cable_env.scenarios import get_scenario

    path = tmp_path / "sb3style.py"
    path.write_text(USER_MODULE)
    spec = get_scenario("paper")
    policy = make_policy(f"{path}:SB3Style", spec.nominal, spec.plant.dt)
    action = policy.predict(np.zeros((3, 22), dtype=np.float32))
    assert action.shape == (3, 4) and action.dtype == np.float32 and np.all(action == 0.5)
    single = policy.predict(np.zeros(22, dtype=np.float32))
    assert single.shape == (4,)  # one observation, one action, as for the built-ins
    assert load_user_factory(f"{path}:SB3Style").__name__ == "SB3Style"
    assert f"{path}:SB3Style" not in policy_names()  # named on the command line, not registered
    with pytest.raises(ValueError, match="has no 'Absent'"):
        load_user_factory(f"{path}:Absent")


# ------------------------------------------------------------------ submitting an entry
def _leaderboard(tmp_path: Path, out: str, *policies: str) -> dict:
    res = run(
        EVALUATE,
        "--leaderboard",
        "--policies",
        *policies,
        "--scenario",
        "paper",
        "eog",
        "--seeds",
        "0",
        "1",
        "--out",
        out,
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr
    return json.loads((tmp_path / out / "leaderboard.json").read_text())


@pytest.mark.slow
def test_a_merged_entry_equals_the_same_policy_run_in_the_leaderboard(tmp_path, capsys):
    scenario = ("--scenario", "paper", "--seeds", "0", "1")
    scored = run(EVALUATE, "--policy", "pid", *scenario, "--json", "pid.json", cwd=tmp_path)
    assert scored.returncode == 0, scored.stderr
    merged, together = tmp_path / "merged", tmp_path / "together"
    for out, policies in ((merged, ["pd"]), (together, ["pd", "pid"])):
        status, _, err = evaluate_in_process(
            capsys, "--leaderboard", "--policies", *policies, *scenario, "--out", str(out)
        )
        assert status == 0, err
    status, _, err = evaluate_in_process(
        capsys, "--leaderboard", "--merge", str(tmp_path / "pid.json"), "--out", str(merged)
    )
    assert status == 0, err
    doc = json.loads((merged / "leaderboard.json").read_text())
    full = json.loads((together / "leaderboard.json").read_text())
    # The aggregates (ratios to msmc, scores, ranks) are recomputed with the new entry.
    assert doc["policies"] == full["policies"]
    assert doc["ranking"] == full["ranking"] and doc["scenarios"] == full["scenarios"]
    assert doc["meta"]["merged"][0]["policy"] == "pid"
    assert doc["policies"]["pid"]["privileged"] is False  # the registry's, not the file's
    assert "pid" in (merged / "leaderboard.md").read_text()
    assert "pid" in (merged / "leaderboard.csv").read_text()

    # Refusals: one line naming the first mismatch, the leaderboard untouched.
    before = (merged / "leaderboard.json").read_bytes()
    entry = json.loads((tmp_path / "pid.json").read_text())
    entry["policy"] = "pid-other"
    cases = {
        "seeds": ({**entry, "meta": {**entry["meta"], "seeds": [0]}}, "seeds [0] differ"),
        "hash": (
            {**entry, "meta": {**entry["meta"], "scenario_hashes": {"paper": "v2-" + "0" * 16}}},
            "scenario 'paper' differs",
        ),
        # a results file of an earlier version: its 16-digit hash is told apart, not compared
        "old-hash": (
            {**entry, "meta": {**entry["meta"], "scenario_hashes": {"paper": "e980134967131421"}}},
            "older scenario identity",
        ),
        "pid": (json.loads((tmp_path / "pid.json").read_text()), "already on the leaderboard"),
        "preset": (
            {**entry, "meta": {**entry["meta"], "preset": "paper"}},
            "scored with --preset paper",
        ),
    }
    for name, (content, needle) in cases.items():
        path = tmp_path / f"bad-{name}.json"
        path.write_text(json.dumps(content))
        status, _, err = evaluate_in_process(
            capsys, "--leaderboard", "--merge", str(path), "--out", str(merged)
        )
        lines = [line for line in err.splitlines() if line.strip()]
        assert status == 2 and len(lines) == 1 and needle in lines[0], err
    assert (merged / "leaderboard.json").read_bytes() == before


# ------------------------------------------------------------------ user controllers, Ray
@pytest.mark.slow
def test_example_controller_on_a_leaderboard_serial_and_on_ray(tmp_path):
    (tmp_path / "mine.py").write_text(USER_MODULE)
    lqr = f"{LQR_FILE}:LQRObserver"
    docs = {}
    for out, extra in (("serial", ()), ("ray", ("--ray",))):
        res = run(
            EVALUATE,
            *("--leaderboard", "--policies", "smc", lqr, "mine:make"),
            *("--scenario", "paper", "--seeds", "0", "1", "--out", out, *extra),
            cwd=tmp_path,
        )
        assert res.returncode == 0, res.stderr
        docs[out] = json.loads((tmp_path / out / "leaderboard.json").read_text())
    serial, on_ray = docs["serial"], docs["ray"]
    # Ray workers make the serial calls: the same leaderboard, to the bit.
    for key in ("scenarios", "policies", "ranking"):
        assert on_ray[key] == serial[key], key
    assert {k: v for k, v in on_ray["meta"].items() if k != "wall_time_s"} == {
        k: v for k, v in serial["meta"].items() if k != "wall_time_s"
    }
    policies = serial["policies"]
    # A user's factory around msmc scores exactly msmc.
    assert policies["mine:make"]["per_seed"] == policies["msmc"]["per_seed"]
    prov = policies[lqr]["provenance"]
    assert prov["file"] == str(LQR_FILE) and prov["name"] == "lqr-dob"
    assert prov["sha256"] == hashlib.sha256(LQR_FILE.read_bytes()).hexdigest()
    head = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True
    )
    if head.returncode == 0:
        assert prov["git_sha"] == head.stdout.strip()
    # The observer-based LQR beats the paper's classical SMC on every seed.
    ours = policies[lqr]["per_seed"]["paper"]["rmse_m"]
    smc = policies["smc"]["per_seed"]["paper"]["rmse_m"]
    assert all(a < b for a, b in zip(ours, smc, strict=True))


SWEEP = """
algo: ppo
timesteps: 256
seeds: [0]
overrides:
  n_envs: 2
  eval_freq: 1000000
  checkpoint_freq: 1000000
  eval_seeds: [10000]
  eval_scenarios: [calm]
  torch_threads: 1
  hyperparameters.n_steps: 64
  hyperparameters.batch_size: 64
  hyperparameters.n_epochs: 1
  policy_kwargs.net_arch: [8]
search:
  num_samples: 2
  seed: 0
  space:
    hyperparameters.learning_rate: {loguniform: [1.0e-5, 1.0e-3]}
    residual_scale: {uniform: [5.0, 30.0]}
eval_seeds: [20000]
eval_scenarios: [calm]
out: out
"""


def test_sweep_files_are_checked_before_ray_starts(tmp_path):
    from agents.sweep import load_sweep, trial_config

    good = tmp_path / "sweep.yaml"
    good.write_text(SWEEP)
    sweep = load_sweep(good)
    assert sweep.out == (tmp_path / "out").resolve()
    assert sweep.search.space["residual_scale"] == ("uniform", [5.0, 30.0])
    cfg = trial_config(sweep, {"hyperparameters.learning_rate": 1e-4})
    assert cfg["hyperparameters"]["learning_rate"] == 1e-4
    assert cfg["hyperparameters"]["n_steps"] == 64 and cfg["policy_kwargs"]["net_arch"] == [8]
    assert cfg["hyperparameters"]["gamma"] == 0.98  # the rest from agents/configs/ppo.yaml
    bad = {
        "seeds: [0]": ("seeds: [0, 0]", "duplicates"),
        "algo: ppo": ("algo: a2c", "algo must be one of"),
        "eval_scenarios: [calm]": ("eval_scenarios: [paper]", "not a train-split scenario"),
        "{uniform: [5.0, 30.0]}": ("{uniform: [30.0, 5.0]}", "bad range"),
        "  n_envs: 2": ("  n_robots: 2", "unknown field 'n_robots'"),
        "out: out": ("out: out\nworkers: 3", "unknown field(s) ['workers']"),
    }
    for old, (new, needle) in bad.items():
        path = tmp_path / "bad.yaml"
        path.write_text(SWEEP.replace(old, new))
        with pytest.raises(ValueError) as err:
            load_sweep(path)
        assert needle in str(err.value) and str(path) in str(err.value)
    res = run(ROOT / "sweep.py", str(path), cwd=tmp_path)
    assert "unknown field(s)" in one_error_line(res)


@pytest.mark.slow
def test_two_trial_optuna_sweep_on_local_ray(tmp_path):
    (tmp_path / "sweep.yaml").write_text(SWEEP)
    res = run(ROOT / "sweep.py", "sweep.yaml", "--num-cpus", "2", cwd=tmp_path)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    out = tmp_path / "out"
    rows = json.loads((out / "results.json").read_text())["trials"]
    assert len(rows) == 2
    lrs = [r["params"]["hyperparameters.learning_rate"] for r in rows]
    assert lrs[0] != lrs[1] and all(1e-5 <= lr <= 1e-3 for lr in lrs)
    for r in rows:
        run_dir = Path(r["runs"][0])
        # An ordinary train.py run folder, with the sampled values in its config.
        for name in ("config.yaml", "args.json", "command.txt", "model.zip", "best_model.zip"):
            assert (run_dir / name).is_file(), name
        import yaml

        cfg = yaml.safe_load((run_dir / "config.yaml").read_text())
        assert (
            cfg["hyperparameters"]["learning_rate"] == r["params"]["hyperparameters.learning_rate"]
        )
        assert cfg["residual_scale"] == r["params"]["residual_scale"]
        assert 0 < r["rmse_m"] < 1.0
    csv_rows = (out / "results.csv").read_text().splitlines()
    assert len(csv_rows) == 3 and csv_rows[0].startswith("rank,trial,seeds")
    rmse = [float(line.split(",")[-4]) for line in csv_rows[1:]]
    assert rmse == sorted(rmse)
    assert (out / "results.md").read_text().count("\n") == 4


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
    assert scored == pytest.approx(reference, rel=1e-9)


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
