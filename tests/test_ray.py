"""Ray: the leaderboard as Ray tasks and ``sweep.py``'s trials (:mod:`cable_env.bench.board`,
:mod:`agents.sweep`).
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest
from clitools import (
    EVALUATE,
    LQR_FILE,
    ROOT,
    USER_MODULE,
    one_error_line,
    run,
)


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
    # Its name holds no path: the file's name and the attribute (the path: its provenance).
    assert lqr not in policies
    prov = policies["lqr_controller.py:LQRObserver"]["provenance"]
    assert prov["file"] == str(LQR_FILE) and prov["name"] == "lqr-dob"
    assert prov["sha256"] == hashlib.sha256(LQR_FILE.read_bytes()).hexdigest()
    head = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True
    )
    if head.returncode == 0:
        assert prov["git_sha"] == head.stdout.strip()
    # The observer-based LQR beats the paper's classical SMC on every seed.
    ours = policies["lqr_controller.py:LQRObserver"]["per_seed"]["paper"]["rmse_m"]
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
    bad = [  # (text in the good file, its replacement, what the error says)
        ("seeds: [0]", "seeds: [0, 0]", "duplicates"),
        ("algo: ppo", "algo: a2c", "algo must be one of"),
        ("eval_scenarios: [calm]", "eval_scenarios: [paper]", "not a train-split scenario"),
        ("{uniform: [5.0, 30.0]}", "{uniform: [30.0, 5.0]}", "bad range"),
        ("  n_envs: 2", "  n_robots: 2", "unknown field 'n_robots'"),
        ("out: out", "out: out\nworkers: 3", "unknown field(s) ['workers']"),
        # Settings that every trial would fail on are refused at load, naming the file.
        ("  n_envs: 2", "  n_envs: 0", "n_envs (robots stepped together) must be an integer"),
        (
            "  hyperparameters.n_epochs: 1",
            "  hyperparameters.n_epoch: 1",
            "'n_epoch' is not an argument of stable_baselines3.PPO; did you mean n_epochs?",
        ),
        (
            "    residual_scale: {uniform",
            "    hyperparameters.bogus: {uniform",
            "'bogus' is not an argument of stable_baselines3.PPO",
        ),
        (
            "    residual_scale: {uniform: [5.0, 30.0]}",
            "    n_envs: {uniform: [0.5, 2.5]}",
            "search.space.n_envs = 0.5: trial config: n_envs (robots stepped together) must",
        ),
        (
            "\neval_scenarios: [calm]\n",
            "\neval_scenarios: base-wind\n",
            "eval_scenarios must be a list of scenario names, got 'base-wind'",
        ),
        ("\nout: out", "\nout: out\ncpus_per_trial: .inf", "cpus_per_trial must be a positive"),
        ("\nout: out\n", "\nout: ''\n", "out must be a non-empty path"),
    ]
    for old, new, needle in bad:
        path = tmp_path / "bad.yaml"
        assert old in SWEEP
        path.write_text(SWEEP.replace(old, new))
        with pytest.raises(ValueError) as err:
            load_sweep(path)
        assert needle in str(err.value) and str(err.value).startswith(f"{path}: "), err.value
    res = run(ROOT / "sweep.py", str(path), cwd=tmp_path)
    assert f"{path}: out must be a non-empty path" in one_error_line(res)


# Runs sweep.py as if Ray were not installed: every import of ray or ray.* fails.
WITHOUT_RAY = """
import runpy, sys

class NoRay:
    def find_spec(self, name, path=None, target=None):
        if name == "ray" or name.startswith("ray."):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None

sys.meta_path.insert(0, NoRay())
sys.argv = sys.argv[1:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


def test_sweep_without_ray_is_one_line(tmp_path):
    (tmp_path / "sweep.yaml").write_text(SWEEP)
    res = subprocess.run(
        [sys.executable, "-c", WITHOUT_RAY, str(ROOT / "sweep.py"), "sweep.yaml"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    line = one_error_line(res)
    assert "ray is not installed" in line and "pip install -e '.[sweep]'" in line
    assert not (tmp_path / "out").exists()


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
