"""Throughput benchmark of the simulation, against Gymnasium's own environments.

    python scripts/benchmark.py [--quick]

Prints, in one run (so the figures share the machine's state):

- single-env steps/s through ``gymnasium.make("CableRobot-v0")`` (tension mode, ``paper``)
  and through ``gymnasium.make("Pendulum-v1")``, and their ratio;
- native vector env steps/s at N = 1, 64, 1024, 4096 and Gymnasium's ``CartPole-v1``
  native vector env at N = 4096, and that ratio;
- MSMC + env, batched, steps/s at N = 4096 (when the baselines are installed);
- MPC cost: milliseconds of ``predict`` per control step and robot for ``mpc`` and
  ``mpc-oracle`` on ``paper`` at N = 1, 8 and 80 (budget 0.2 ms, ``docs/design.md`` §6),
  next to the same rows with every QP sent to DAQP (their ratio is printed);
  ``--mpc-only`` runs just this section, ``--mpc-solvers proxqp piqp osqp`` also
  times each candidate QP solver of :mod:`baselines.box_qp` with every QP sent to it
  (``docs/mpc.md``);
- first-call latency (compilation, cold and cached) and memory per robot.

Steps/s of a vector env count robot-steps (N per call). Each figure is the best of
``--repeats`` timed runs, which filters out other load on a shared machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np

import cable_env  # noqa: F401  (registers CableRobot-v0)
from cable_env.bench.files import write_atomic

HOLD = -0.78  # tension action that about holds the payload


def best_rate(run: Callable[[], int], repeats: int) -> float:
    """Largest items/s over ``repeats`` calls of ``run`` (which returns its item count)."""
    best = 0.0
    for _ in range(repeats):
        t = time.perf_counter()
        n = run()
        best = max(best, n / (time.perf_counter() - t))
    return best


def single_env_rate(env_id: str, steps: int, repeats: int, **kwargs) -> float:
    env = gym.make(env_id, **kwargs)
    env.reset(seed=0)
    shape = env.action_space.shape
    action = np.full(shape, HOLD if env_id.startswith("CableRobot") else 0.0, dtype=np.float32)

    def run() -> int:
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
        return steps

    run()  # warm-up (and compilation)
    return best_rate(run, repeats)


def vector_env_rate(env_id: str, n: int, steps: int, repeats: int, **kwargs) -> float:
    envs = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)
    envs.reset(seed=0)
    if env_id.startswith("CableRobot"):
        actions = np.full(envs.action_space.shape, HOLD, dtype=np.float32)
    else:
        actions = np.ones(envs.action_space.shape, dtype=envs.action_space.dtype)

    def run() -> int:
        for _ in range(steps):
            envs.step(actions)
        return steps * n

    run()
    return best_rate(run, repeats)


def msmc_rate(n: int, steps: int, repeats: int) -> float | None:
    try:
        from baselines import make_policy
    except ImportError:
        return None
    envs = gym.make_vec("CableRobot-v0", num_envs=n, vectorization_mode="vector_entry_point")
    policy = make_policy("msmc", envs)
    obs, _ = envs.reset(seed=0)
    policy.reset()

    def run() -> int:
        nonlocal obs
        for _ in range(steps):
            action = policy.predict(obs, deterministic=True)
            obs, *_ = envs.step(action)
        return steps * n

    run()
    return best_rate(run, repeats)


def mpc_cost(name: str, n: int, steps: int, repeats: int, **kwargs) -> float | None:
    """Milliseconds of ``predict`` per control step and robot (env time excluded)."""
    try:
        from baselines import make_policy
    except ImportError:
        return None
    from cable_env.scenarios import get_scenario

    spec = get_scenario("paper")
    envs = gym.make_vec(
        "CableRobot-v0", num_envs=n, vectorization_mode="vector_entry_point", scenario="paper"
    )
    policy = make_policy(
        name, params=spec.nominal, dt=spec.plant.dt, true_params=spec.plant, **kwargs
    )
    seeds = list(range(n))
    best = np.inf
    for _ in range(repeats + 1):  # the first run warms up (OSQP setup, compilation)
        obs, info = envs.reset(seed=seeds)
        policy.reset(n)
        if getattr(policy, "privileged", False):
            policy.prepare("paper", seeds, plants=envs.unwrapped.params)
        spent = 0.0
        for k in range(steps):
            t = time.perf_counter()
            action = policy.predict(obs, episode_start=np.full(n, k == 0), info=info)
            spent += time.perf_counter() - t
            obs, _, _, _, info = envs.step(action)
        best = min(best, 1000.0 * spent / (steps * n))
    return best


MPC_BATCHES = (1, 8, 80)


def print_mpc_costs(
    results: dict, scale: float, repeats: int, solvers: tuple[str, ...] = ()
) -> None:
    """The MPC rows' cost at each batch size, and the same rows with every QP sent to DAQP
    (the unconstrained check off: the peer of the ratio printed); with ``solvers``, each
    candidate solver's cost with every QP sent to it."""
    print("MPC cost (ms of predict per control step and robot; budget 0.2 ms)")
    steps = max(20, int(300 * scale))
    rows = [(None, {}), ("every QP to daqp", {"check_unconstrained": False})]
    rows += [(s, {"solver": s, "check_unconstrained": False}) for s in solvers if s != "daqp"]
    for label, kwargs in rows:
        tag = "" if label is None else "_" + label.split()[-1] + ("_all" if kwargs else "")
        for name in ("mpc", "mpc-oracle"):
            costs = [mpc_cost(name, n, steps, repeats, **kwargs) for n in MPC_BATCHES]
            cells = []
            for n, cost in zip(MPC_BATCHES, costs, strict=True):
                results[f"{name}{tag}_ms_per_step_robot_{n}"] = cost
                cells.append(f"N = {n:<2d} {cost:7.3f}" if cost is not None else "")
            if costs[0] is not None:
                text = name if label is None else f"{name} [{label}]"
                print(f"  {text:<30s} {'  '.join(cells)}")
    for name in ("mpc", "mpc-oracle"):
        fast = [results.get(f"{name}_ms_per_step_robot_{n}") for n in MPC_BATCHES]
        slow = [results.get(f"{name}_daqp_all_ms_per_step_robot_{n}") for n in MPC_BATCHES]
        if all(v is not None for v in fast + slow):
            ratios = "  ".join(
                f"N = {n:<2d} {f / s:7.3f}" for n, f, s in zip(MPC_BATCHES, fast, slow, strict=True)
            )
            print(f"  {name + ' / every QP to daqp':<30s} {ratios}")


FIRST_CALL = """
import time
t0 = time.perf_counter()
import gymnasium as gym, numpy as np, cable_env
t1 = time.perf_counter()
env = gym.make("CableRobot-v0")
env.reset(seed=0)
env.step(np.full(4, -0.78, dtype=np.float32))
t2 = time.perf_counter()
v = gym.make_vec("CableRobot-v0", num_envs=512, vectorization_mode="vector_entry_point")
v.reset(seed=0)
v.step(np.full((512, 4), -0.78, dtype=np.float32))
t3 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2)
"""


def first_call_latency() -> dict[str, list[float]]:
    """Import, first single step and first parallel vector step, cold then cached."""
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for label in ("cold", "cached"):
            res = subprocess.run(
                [sys.executable, "-c", FIRST_CALL],
                env=env,
                check=True,
                capture_output=True,
                text=True,
            )
            out[label] = [float(x) for x in res.stdout.split()]
    return out


def memory_per_robot(n: int, scenario: str) -> float:
    """Bytes of simulation arrays per robot in a vector env of ``n`` robots."""
    envs = gym.make_vec(
        "CableRobot-v0", num_envs=n, vectorization_mode="vector_entry_point", scenario=scenario
    )
    envs.reset(seed=0)
    sim = envs.unwrapped._sim
    arrays = [v for v in vars(sim).values() if isinstance(v, np.ndarray)]
    for v in vars(sim).values():  # per-robot buffers such as a Kaimal episode's series
        if isinstance(v, list):
            arrays += [a for a in v if isinstance(a, np.ndarray)]
    per_step = envs.unwrapped._obs.nbytes + envs.unwrapped._out.nbytes
    return (sum(a.nbytes for a in arrays) + per_step) / n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps (a smoke run)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", help="also write the figures to this JSON file")
    parser.add_argument("--mpc-only", action="store_true", help="only the MPC cost section")
    parser.add_argument(
        "--mpc-solvers",
        nargs="*",
        default=(),
        metavar="NAME",
        help="also time the MPC with each of these QP solvers (daqp proxqp piqp osqp)",
    )
    args = parser.parse_args()
    scale = 0.1 if args.quick else 1.0
    single_steps = int(20000 * scale)
    r = args.repeats
    results: dict[str, float | dict | None] = {}
    if args.mpc_only:
        print_mpc_costs(results, scale, min(r, 3), tuple(args.mpc_solvers))
        if args.json:
            write_atomic(args.json, json.dumps(results, indent=2))
        return

    cable = single_env_rate("CableRobot-v0", single_steps, r, scenario="paper")
    pendulum = single_env_rate("Pendulum-v1", single_steps, r)
    results.update(single_cable=cable, single_pendulum=pendulum)
    print("single env (gymnasium.make, steps/s)")
    print(f"  CableRobot-v0 (paper, tension) {cable:12,.0f}")
    print(f"  Pendulum-v1                    {pendulum:12,.0f}")
    print(f"  ratio                          {cable / pendulum:12.2f}   (target >= 1.5)")

    print("native vector env (robot-steps/s)")
    for n in (1, 64, 1024, 4096):
        steps = max(10, int(scale * (20000 if n == 1 else 200000 // n + 50)))
        rate = vector_env_rate("CableRobot-v0", n, steps, r, scenario="paper")
        results[f"vector_{n}"] = rate
        print(f"  CableRobot-v0 N = {n:<5d}         {rate:12,.0f}")
    cartpole = vector_env_rate("CartPole-v1", 4096, max(10, int(300 * scale)), r)
    results["cartpole_vector_4096"] = cartpole
    ratio = results["vector_4096"] / cartpole
    print(f"  CartPole-v1   N = 4096          {cartpole:12,.0f}")
    print(f"  ratio at N = 4096              {ratio:12.3f}   (target >= 0.1)")

    msmc = msmc_rate(4096, max(5, int(60 * scale)), r)
    results["msmc_vector_4096"] = msmc
    if msmc is not None:
        print(f"MSMC + env, N = 4096 (robot-steps/s) {msmc:12,.0f}")

    print_mpc_costs(results, scale, min(r, 3), tuple(args.mpc_solvers))

    latency = first_call_latency()
    results["first_call_s"] = latency
    print("first call (s): import, first single step, first 512-robot step")
    for label, (imp, single, vector) in latency.items():
        print(f"  {label:<7s} {imp:6.2f} {single:6.2f} {vector:6.2f}")
    for scenario in ("paper", "dryden-moderate"):
        mem = memory_per_robot(4096, scenario)
        results[f"bytes_per_robot_{scenario}"] = mem
        print(f"memory per robot (N = 4096, {scenario}): {mem / 1024:.1f} KiB")
    print(
        f"threads: {os.cpu_count()} cores, numba threads "
        f"{__import__('numba').config.NUMBA_NUM_THREADS}"
    )
    if args.json:
        write_atomic(args.json, json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
