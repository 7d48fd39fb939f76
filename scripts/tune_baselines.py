"""Tune the baseline gains on the train split and write ``baselines/tuned_gains.json``.

    python scripts/tune_baselines.py [--policies msmc smc ...] [--candidates 48] [--rounds 3]

Procedure (the same for every policy):

1. Objective J = mean over the train scenarios and the tuning seeds of the position RMSE
   (m; an episode that fails counts as 2 m) + λ × mean tension total variation
   (N/s), with λ = 1e-5 m per N/s: 1000 N/s of chattering weighs as much as 1 cm of
   error. Test scenarios are never run. Privileged references get each episode's true
   plant (as in the evaluator).
2. Random search in log space: round 0 draws ``candidates`` gain sets log-uniformly in
   the ranges below; each later round draws around the best so far with a log-normal
   spread that halves every round (the best itself stays in). All candidates × seeds of
   a scenario run as one batched env with per-robot gains. Each policy draws from its
   own generator (seeded by ``--seed`` and the policy's name), so tuning a subset
   reproduces the same gains.
3. MPC costs about a millisecond per robot and step, so the weights of ``mpc`` come from
   a small coordinate grid instead: from ``MPC_START``, each of the horizon, the
   velocity weight and the rate weight in turn takes the grid value with the lowest J,
   the others held (position weight fixed at 1e6 /m²: only ratios matter).
   ``mpc-oracle`` takes the weights of ``mpc`` and is scored, not searched: the pair
   then differs only in what it knows (true plant, reference and wind preview).
4. The best candidate is written with its J, the per-scenario RMSE and this procedure.

Ranges must contain the optimum: a tuned gain within 2 % of its range's width in log
space from an edge means the range is widened and the policy tuned again, unless that
edge is a documented floor (``FLOORS``; tests/test_baselines.py checks this).

Tied gains: MSMC uses μ1 = μ (the paper's eq. 17 reuses μ) and a hysteresis band
eps_out = 2 eps_in. Switching gains have a floor (SMC n ≥ 1 m/s², MSMC d1, d3 ≥ 0.1 N):
classical sliding mode needs a switching term that dominates the uncertainty; below it
the law is a linear one with a vestigial sign term (and those linear laws are
benchmarked as ``pd``/``pd-dob``). The MPC horizon is capped by the 2 ms per step and
robot budget of ``docs/design.md`` §6.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import zlib
from pathlib import Path

import numpy as np

from baselines import make_policy, policy_names
from cable_env.bench.evaluation import rollout
from cable_env.bench.files import write_atomic
from cable_env.bench.provenance import git_sha
from cable_env.bench.running import FAILED_RMSE
from cable_env.scenarios import resolve_scenario, scenario_names
from cable_env.sim.params import PlantParams

OUT = Path(__file__).resolve().parent.parent / "baselines" / "tuned_gains.json"
TUNING_SEEDS = (1000, 1001)  # disjoint from the evaluation seeds 0–4
TV_WEIGHT = 1e-5  # m per N/s
EDGE_TOLERANCE = 0.02  # share of a range's width in log space

_PD = {"kp": (20.0, 20000.0), "kd": (5.0, 5000.0)}
_CTC = {"kp": (4.0, 4000.0), "kd": (1.0, 400.0)}
_SMC = {"c": (0.5, 200.0), "n": (1.0, 30.0), "p": (0.5, 200.0)}
_MSMC = {
    "mu": (0.5, 50.0),
    "mu2": (0.1, 50.0),
    "d1": (0.1, 200.0),
    "d2": (1.0, 5000.0),
    "d3": (0.1, 200.0),
    "d4": (1.0, 5000.0),
    "delta": (0.005, 5.0),
    "eps_in": (0.002, 0.5),
}
RANGES = {
    "pd": _PD,
    "pd-dob": _PD,
    "pid": {**_PD, "ki": (1.0, 20000.0)},
    "pid-dob": {**_PD, "ki": (1.0, 20000.0)},
    "ctc": _CTC,
    "oracle": _CTC,
    "smc": _SMC,
    "smc-dob": _SMC,
    "msmc": _MSMC,
    "msmc-nodob": _MSMC,
}
# Range edges that are structural, not search limits: a tuned gain may sit on them.
_SWITCHING = (
    "switching-gain floor: sliding mode needs a switching term that dominates the "
    "uncertainty; below it the law is a linear one with a vestigial sign term"
)
FLOORS = {
    "smc": {"n": _SWITCHING},
    "smc-dob": {"n": _SWITCHING},
    "msmc": {"d1": _SWITCHING, "d3": _SWITCHING},
    "msmc-nodob": {"d1": _SWITCHING, "d3": _SWITCHING},
}
# MPC: coordinate grid (step 3 of the procedure); horizon in control steps.
MPC_GRID = {
    "horizon": (10, 15, 20),
    "velocity_weight": (1e3, 1e4, 1e5),
    "rate_weight": (1e-3, 1e-2, 1e-1, 1.0),
}
MPC_START = {"horizon": 15, "velocity_weight": 1e4, "rate_weight": 1e-1}
MPC_CEILINGS = {"horizon": "the 2 ms per control step and robot budget (docs/design.md §6)"}
MPC_POLICIES = ("mpc",)
SHARED_WEIGHTS = {"mpc-oracle": "mpc"}  # policy -> the tuned policy whose gains it takes


def tied(name: str, gains: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    if name.startswith("msmc"):
        return {**gains, "mu1": gains["mu"], "eps_out": 2.0 * gains["eps_in"]}
    return gains


def score(name, candidates, scenarios, params, dt, **fixed):
    """J of each candidate (arrays of per-candidate gains) and its per-scenario RMSE."""
    k = len(next(iter(candidates.values())))
    s = len(TUNING_SEEDS)
    per_robot = {g: np.repeat(v, s) for g, v in tied(name, candidates).items()}
    per_robot.update(fixed)
    seeds = [seed for _ in range(k) for seed in TUNING_SEEDS]
    rmse = np.zeros((len(scenarios), k))
    tv = np.zeros((len(scenarios), k))
    for j, scenario in enumerate(scenarios):
        plant = resolve_scenario(scenario).plant  # reaches only privileged references
        policy = make_policy(name, params=params, dt=dt, true_params=plant, **per_robot)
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


def tune_mpc(name, scenarios, params, dt):
    """Coordinate grid over the MPC horizon and weights (procedure step 3)."""
    best = dict(MPC_START)
    best_j, best_rmse, best_tv, table = np.inf, None, None, []

    def consider(points):
        nonlocal best, best_j, best_rmse, best_tv
        seen = [{k: row[k] for k in MPC_START} for row in table]
        points = [p for p in points if p not in seen]  # the current best is already scored
        if not points:
            return
        cand = {g: np.array([p[g] for p in points]) for g in ("velocity_weight", "rate_weight")}
        j, rmse, tv = score(name, cand, scenarios, params, dt, horizon=points[0]["horizon"])
        for i, point in enumerate(points):
            table.append({**point, "objective": float(j[i])})
            print(f"    {name} {point}: J = {j[i]:.5f}", flush=True)
            if j[i] < best_j:
                best, best_j, best_rmse, best_tv = dict(point), float(j[i]), rmse[:, i], tv[:, i]

    for key, values in MPC_GRID.items():
        if key == "horizon":  # one batched run per horizon (the QP size is per policy)
            for value in values:
                consider([{**best, key: value}])
        else:
            consider([{**best, key: value} for value in values])
        print(f"  {name} after {key}: best J = {best_j:.4f} at {best}", flush=True)
    return {**best, "position_weight": 1e6}, best_j, best_rmse, best_tv, table


def write(args, scenarios, gains, report, grids) -> None:
    """Write the json atomically (after every policy, so a stopped run keeps its work)."""
    doc = {
        "procedure": (__doc__ or "").strip(),
        # Every policy draws from its own generator, so runs over subsets of the policies
        # compose into the file the full command writes.
        "command": "python scripts/tune_baselines.py",
        "last_command": " ".join([os.path.basename(sys.executable), *sys.argv]),
        "git_sha": git_sha() or "unknown",
        "train_scenarios": scenarios,
        "tuning_seeds": list(TUNING_SEEDS),
        "tv_weight_m_per_n_per_s": TV_WEIGHT,
        "candidates": args.candidates,
        "rounds": args.rounds,
        "search_ranges": RANGES,
        "search_space": "log",
        "edge_tolerance": EDGE_TOLERANCE,
        "floors": FLOORS,
        "mpc_grid": MPC_GRID,
        "mpc_start": MPC_START,
        "mpc_ceilings": MPC_CEILINGS,
        "mpc_grid_results": grids,
        "gains": gains,
        "scores": report,
    }
    write_atomic(OUT, json.dumps(doc, indent=2) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policies", nargs="+", default=policy_names())
    parser.add_argument("--candidates", type=int, default=48)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    unknown = set(args.policies) - set(RANGES) - set(MPC_POLICIES) - set(SHARED_WEIGHTS)
    if unknown:
        raise SystemExit(f"error: no search space for {sorted(unknown)}")
    scenarios = scenario_names("train")
    params, dt = PlantParams(), PlantParams().dt
    existing = json.loads(OUT.read_text()) if OUT.exists() else {"gains": {}}
    gains, report = dict(existing.get("gains", {})), dict(existing.get("scores", {}))
    grids = dict(existing.get("mpc_grid_results", {}))
    for name in args.policies:
        t0 = time.time()
        if name in MPC_POLICIES:
            g, j, rmse, tv, grids[name] = tune_mpc(name, scenarios, params, dt)
        elif name in SHARED_WEIGHTS:
            g = dict(gains[SHARED_WEIGHTS[name]])
            cand = {k: np.array([v]) for k, v in g.items() if k != "horizon"}
            j, rmse, tv = score(name, cand, scenarios, params, dt, horizon=g["horizon"])
            j, rmse, tv = float(j[0]), rmse[:, 0], tv[:, 0]
        else:
            rng = np.random.default_rng([args.seed, zlib.crc32(name.encode())])
            g, j, rmse, tv = tune(name, scenarios, args.candidates, args.rounds, rng, params, dt)
        gains[name] = g
        report[name] = {
            "objective": j,
            "train_rmse_m": dict(zip(scenarios, rmse.tolist(), strict=True)),
            "train_tv_n_per_s": dict(zip(scenarios, tv.tolist(), strict=True)),
            "seconds": round(time.time() - t0, 1),
        }
        print(f"{name}: J = {j:.4f} in {time.time() - t0:.0f} s; gains {g}", flush=True)
        write(args, scenarios, gains, report, grids)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
