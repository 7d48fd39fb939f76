"""The env's compiled step and reset: the physics kernel, then the task on its output.

One call from Python advances a batch: per block of ``LANES`` robots, the physics
(:func:`cable_env.sim.kernel.step_block`) and then, for each robot of the block, its
observation (:func:`~cable_env.task.observation.observe_one`) and its termination and
reward (:func:`~cable_env.task.reward.finish_one`). A robot just reset (counter
``I_ACTIVE`` = 0) is skipped by both.
"""

from __future__ import annotations

from numba import njit, prange

from cable_env.sim import layout as L
from cable_env.sim.kernel import all_finite, reset_robots, step_block
from cable_env.task.observation import observe_one
from cable_env.task.reward import finish_one

__all__ = ["reset", "step_parallel", "step_serial"]


@njit(cache=True)
def _task_block(block, rows, out, obs, task):
    first = block * L.LANES
    for i in range(first, min(first + L.LANES, rows.shape[0])):
        if rows[i, L.R_COUNT + L.I_ACTIVE] != 0.0:
            observe_one(out[i], obs[i])
            finish_one(rows[i], out[i], task)


@njit(cache=True)
def step_serial(rows, noise, action, obs, out, blocks, task):
    """Step all robots in one thread; returns −1 on a non-finite action (nothing changed),
    else the number of robots whose noise buffer needs a refill."""
    if not all_finite(action):
        return -1
    need = 0
    for block in range(blocks.shape[0]):
        need += step_block(block, rows, noise, action, out, blocks)
        _task_block(block, rows, out, obs, task)
    return need


@njit(cache=True, parallel=True)
def step_parallel(rows, noise, action, obs, out, blocks, task):
    """:func:`step_serial` with the blocks spread over all cores; identical results."""
    if not all_finite(action):
        return -1
    need = 0
    for block in prange(blocks.shape[0]):
        need += step_block(block, rows, noise, action, out, blocks)
        _task_block(block, rows, out, obs, task)
    return need


@njit(cache=True)
def reset(idx, rows, noise, obs, out):
    """Reset robots ``idx`` (rows, q0, q̇0 and noise already set): physics, then the first
    observation, with reward 0 and both flags False."""
    reset_robots(idx, rows, noise, out)
    for j in range(idx.shape[0]):
        i = idx[j]
        observe_one(out[i], obs[i])
        out[i, L.O_REWARD] = 0.0
        out[i, L.O_TERMINATED] = 0.0
        out[i, L.O_TRUNCATED] = 0.0
