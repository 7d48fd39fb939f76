"""Tune the baseline gains on the train split and write ``baselines/tuned_gains.json``.

    python scripts/tune_baselines.py [--policies msmc smc ...] [--candidates 48] [--rounds 3]

Procedure (the same for every policy):

1. Objective J = mean over the train scenarios and the tuning seeds of the position RMSE
   (m; an episode that fails counts as 2 m) + λ × mean tension total variation
   (N/s), with λ = 1e-5 m per N/s: 1000 N/s of chattering weighs as much as 1 cm of
   error. Test scenarios are never run.
2. Random search in log space: round 0 draws ``candidates`` gain sets log-uniformly in
   the ranges below; each later round draws around the best so far with a log-normal
   spread that halves every round (the best itself stays in). All candidates × seeds of
   a scenario run as one batched env with per-robot gains.
3. The best candidate is written with its J, the per-scenario RMSE and this procedure.

Tied gains: MSMC uses μ1 = μ (the paper's eq. 17 reuses μ) and a hysteresis band
eps_out = 2 eps_in. Switching gains have a floor (SMC n ≥ 1 m/s², MSMC d1, d3 ≥ 0.1 N):
classical sliding mode needs a switching term that dominates the uncertainty.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from baselines import make_policy, policy_names
from cable_env.bench.evaluation import rollout
from cable_env.params import PlantParams
from cable_env.scenarios import scenario_names

OUT = Path(__file__).resolve().parent.parent / "baselines" / "tuned_gains.json"
TUNING_SEEDS = (1000, 1001)  # disjoint from the evaluation seeds 0–4
TV_WEIGHT = 1e-5  # m per N/s
FAILED_RMSE = 2.0  # m

_PD = {"kp": (20.0, 2000.0), "kd": (5.0, 500.0)}
_CTC = {"kp": (4.0, 400.0), "kd": (1.0, 100.0)}
_SMC = {"c": (0.5, 20.0), "n": (1.0, 30.0), "p": (0.5, 50.0)}
_MSMC = {
    "mu": (0.5, 20.0),
    "mu2": (0.1, 50.0),
    "d1": (0.1, 20.0),
    "d2": (1.0, 500.0),
    "d3": (0.1, 20.0),
    "d4": (1.0, 500.0),
    "delta": (0.005, 2.0),
    "eps_in": (0.002, 0.2),
}
RANGES = {
    "pd": _PD,
    "pid": {**_PD, "ki": (1.0, 2000.0)},
    "ctc": _CTC,
    "oracle": _CTC,
    "smc": _SMC,
    "smc-dob": _SMC,
    "msmc": _MSMC,
    "msmc-nodob": _MSMC,
}


def tied(name: str, gains: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    if name.startswith("msmc"):
        return {**gains, "mu1": gains["mu"], "eps_out": 2.0 * gains["eps_in"]}
    return gains


def score(name, candidates, scenarios, params, dt):
    """J of each candidate (arrays of per-candidate gains) and its per-scenario RMSE."""
    k = len(next(iter(candidates.values())))
    s = len(TUNING_SEEDS)
    per_robot = {g: np.repeat(v, s) for g, v in tied(name, candidates).items()}
    seeds = [seed for _ in range(k) for seed in TUNING_SEEDS]
    rmse = np.zeros((len(scenarios), k))
    tv = np.zeros((len(scenarios), k))
    for j, scenario in enumerate(scenarios):
        policy = make_policy(name, params=params, dt=dt, **per_robot)
        result = rollout(policy, scenario, seeds)
        r = np.array([FAILED_RMSE if m["failure_rate"] else m["rmse_m"] for m in result.metrics])
        v = np.array([m["tension_tv_n_per_s"] for m in result.metrics])
        rmse[j] = r.reshape(k, s).mean(axis=1)
        tv[j] = v.reshape(k, s).mean(axis=1)
    return rmse.mean(axis=0) + TV_WEIGHT * tv.mean(axis=0), rmse, tv


def tune(name, scenarios, candidates, rounds, rng, params, dt):
    ranges = RANGES[name]
    lo = {g: np.log(r[0]) for g, r in ranges.items()}
    hi = {g: np.log(r[1]) for g, r in ranges.items()}
    best, best_j, best_rmse, best_tv = None, np.inf, None, None
    for rnd in range(rounds):
        if best is None:
            logs = {g: rng.uniform(lo[g], hi[g], candidates) for g in ranges}
        else:
            spread = 0.5 / 2 ** (rnd - 1)
            logs = {
                g: np.clip(np.log(best[g]) + spread * rng.standard_normal(candidates), lo[g], hi[g])
                for g in ranges
            }
            for g in ranges:
                logs[g][0] = np.log(best[g])
        cand = {g: np.exp(v) for g, v in logs.items()}
        j, rmse, tv = score(name, cand, scenarios, params, dt)
        i = int(np.argmin(j))
        if j[i] < best_j:
            best = {g: float(v[i]) for g, v in cand.items()}
            best_j, best_rmse, best_tv = float(j[i]), rmse[:, i], tv[:, i]
        print(f"  {name} round {rnd}: best J = {best_j:.4f}", flush=True)
    full = tied(name, {g: np.array(v) for g, v in best.items()})
    gains = {g: float(v) for g, v in full.items()}
    return gains, best_j, best_rmse, best_tv


def git_sha() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policies", nargs="+", default=policy_names())
    parser.add_argument("--candidates", type=int, default=48)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    unknown = set(args.policies) - set(RANGES)
    if unknown:
        raise SystemExit(f"error: no search space for {sorted(unknown)}")
    scenarios = scenario_names("train")
    params, dt = PlantParams(), PlantParams().dt
    existing = json.loads(OUT.read_text()) if OUT.exists() else {"gains": {}}
    gains, report = dict(existing.get("gains", {})), dict(existing.get("scores", {}))
    rng = np.random.default_rng(args.seed)
    for name in args.policies:
        t0 = time.time()
        g, j, rmse, tv = tune(name, scenarios, args.candidates, args.rounds, rng, params, dt)
        gains[name] = g
        report[name] = {
            "objective": j,
            "train_rmse_m": dict(zip(scenarios, rmse.tolist(), strict=True)),
            "train_tv_n_per_s": dict(zip(scenarios, tv.tolist(), strict=True)),
            "seconds": round(time.time() - t0, 1),
        }
        print(f"{name}: J = {j:.4f} in {time.time() - t0:.0f} s; gains {g}", flush=True)
    doc = {
        "procedure": (__doc__ or "").strip(),
        "command": " ".join([os.path.basename(sys.executable), *sys.argv]),
        "git_sha": git_sha(),
        "train_scenarios": scenarios,
        "tuning_seeds": list(TUNING_SEEDS),
        "tv_weight_m_per_n_per_s": TV_WEIGHT,
        "candidates": args.candidates,
        "rounds": args.rounds,
        "search_ranges": RANGES,
        "gains": gains,
        "scores": report,
    }
    tmp = OUT.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    tmp.replace(OUT)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
