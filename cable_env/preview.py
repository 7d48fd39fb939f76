"""What a scenario will ask of the robot, known in advance: the true wind and the wrench.

- :func:`wind_series`: the true wind velocity at every control step of an episode, for
  given seeds, exactly as the environment reset with each seed will blow it (the same
  draws from the same generator, the same compiled wind and turbulence kernel).
- :func:`reference_wrench`: the cable force W T a payload that follows the reference
  exactly needs against that wind, for the true plant.

A privileged controller previews the wind with the first; the audit of a scenario
(:mod:`cable_env.bench.audit`) combines both with :mod:`cable_env.sim.capacity`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from gymnasium.utils import seeding

from cable_env.scenarios import Scenario, ScenarioLike
from cable_env.sim import layout as L
from cable_env.simulation import ScenarioPool, Simulation
from cable_env.task import observation as O

__all__ = ["reference_wrench", "wind_series"]

# The state columns a control step integrates: q, q̇ and the applied tensions.
_PLANT_STATE = slice(L.S_Q, L.S_T + 4)


def _check_seeds(seeds: Sequence[int]) -> list[int]:
    out = []
    for s in seeds:
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0:
            raise ValueError(f"seeds must be non-negative integers, got {s!r}")
        out.append(int(s))
    if not out:
        raise ValueError("seeds: need at least one seed")
    return out


def wind_series(
    scenario: str | Path | ScenarioLike | Sequence[str | Path | ScenarioLike],
    seeds: Sequence[int],
) -> tuple[np.ndarray, tuple[Scenario, ...]]:
    """The true wind velocity of each seed's episode at the control-step times.

    Runs the environment's own reset and step kernel for one robot per seed (a generator
    such as ``random-gusts`` draws its scenario from the seed's generator, as at reset),
    with the payload put back at its start before every step: the wind does not depend
    on where the payload is, and a held payload keeps the integration finite and cheap.
    Every draw (scenario, random component, turbulence start, turbulence and sensor
    noise blocks) therefore comes in the order the environment makes it, and every
    value from the same compiled primitives.

    Args:
        scenario: a registered name, a ``.toml`` path, a scenario or a generator, for
            every seed; or a sequence of these, one per seed (row i is then the wind of
            scenario i with seed i, as the single-scenario call gives it).
        seeds: episode seeds, as given to ``env.reset(seed=...)``.

    Returns:
        ``(winds, scenarios)``: ``winds`` of shape (len(seeds), K + 1, 3), m/s, row k
        the wind at t_k = k dt (k = 0 at reset), equal to ``info["wind_velocity"]`` of
        that env after k steps; K is the longest drawn scenario's step count (rows past
        a shorter one's end are NaN). ``scenarios`` are the concrete scenarios drawn.
    """
    seeds = _check_seeds(seeds)
    n = len(seeds)
    one = isinstance(scenario, (str, Path, Scenario)) or hasattr(scenario, "sample")
    if not one and isinstance(scenario, Sequence) and len(scenario) != n:
        raise ValueError(f"wind_series: {len(scenario)} scenarios for {n} seeds; give one per seed")
    sim = Simulation(n, ScenarioPool(scenario, per_robot=not one), "tension")
    for i, s in enumerate(seeds):
        sim.rngs[i], _ = seeding.np_random(s)
    obs = np.empty((n, O.OBS_SIZE), dtype=np.float32)
    out = np.empty((n, L.O_SIZE))
    sim.reset_robots(np.arange(n, dtype=np.int64), obs, out)
    scenarios = tuple(enc.scenario for enc in sim.encoded)
    steps = np.array([s.steps for s in scenarios])
    winds = np.full((n, int(steps.max()) + 1, 3), np.nan)
    winds[:, 0] = out[:, L.O_WINDV : L.O_WINDV + 3]
    start = sim.state[:, _PLANT_STATE].copy()
    action = np.zeros((n, 4))
    for k in range(1, winds.shape[1]):
        sim.state[:, _PLANT_STATE] = start
        sim.step(action, obs, out)
        winds[:, k] = out[:, L.O_WINDV : L.O_WINDV + 3]
    winds[np.arange(winds.shape[1])[None, :] > steps[:, None]] = np.nan
    return winds, scenarios


def reference_wrench(
    scenario: Scenario, t: np.ndarray, wind: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The cable force a payload following the reference exactly needs, for the true plant.

    From m q̈ = W T + F_w − m g e_z − c q̇ + F_ext on q = q_d:

        W T = m q̈_d + m g e_z − F_w(V_w, q̇_d) + c q̇_d − F_ext,

    with F_w = ½ ρ C_d A ‖V_w − q̇_d‖ (V_w − q̇_d) (damping c and F_ext are zero unless
    the scenario's plant sets them).

    Args:
        scenario: a concrete scenario (its trajectory and true plant).
        t: times, (K,), s.
        wind: true wind velocity at those times, (K, 3), m/s.

    Returns:
        ``(q_d, force)``: reference positions (K, 3), m, and the force (K, 3), N.
    """
    t = np.atleast_1d(np.asarray(t, dtype=float))
    wind = np.asarray(wind, dtype=float)
    if wind.shape != (t.shape[0], 3):
        raise ValueError(f"wind must have shape ({t.shape[0]}, 3), got {wind.shape}")
    p = scenario.plant
    q, qd, qdd = scenario.trajectory(t)
    rel = wind - qd
    drag = p.drag_gain * np.linalg.norm(rel, axis=-1, keepdims=True) * rel
    force = p.mass * qdd - drag + p.damping * qd - np.asarray(p.extra_force)
    force[:, 2] += p.weight
    return q, force
