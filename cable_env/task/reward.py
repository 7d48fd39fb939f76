"""The task's reward and termination, and the parameters that set them.

r = −‖q − q_d‖ / e_s − w_tv Σ_k |T_cmd,k(t) − T_cmd,k(t − dt)| / (T_max − T_min),
minus ``failure_penalty`` on the terminating step (:class:`TaskParams`). An episode
terminates on the plant's own failures (frame, ground, non-finite state; the physics
reports them) or when the tracking error exceeds ``max_error``; it is truncated after the
scenario's duration. A non-finite state counts as the error bound.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numba import njit

from cable_env.sim import layout as L
from cable_env.sim.checks import is_finite_number, require

__all__ = ["TASK_ROW", "TaskParams", "finish_one"]

# The task's numbers as the compiled step reads them.
TASK_ROW = L.Layout(
    "T_",
    (
        L.Field("error_scale", 1, "m"),
        L.Field("tv_weight", 1, ""),
        L.Field("failure_penalty", 1, ""),
        L.Field("max_error", 1, "m"),
    ),
)
_ERROR_SCALE = TASK_ROW.offsets["error_scale"]
_TV_WEIGHT = TASK_ROW.offsets["tv_weight"]
_FAILURE_PENALTY = TASK_ROW.offsets["failure_penalty"]
_MAX_ERROR = TASK_ROW.offsets["max_error"]


@dataclass(frozen=True)
class TaskParams:
    """Reward weights, the failure bound and the wrench-mode scale of the environment."""

    error_scale: float = 0.1  # m; reward term −‖e‖ / error_scale
    tv_weight: float = 0.1  # reward weight of Σ_k |ΔT_cmd,k| / (T_max − T_min)
    failure_penalty: float = 100.0  # subtracted once on termination
    max_error: float = 2.0  # m; ‖q − q_d‖ beyond this terminates the episode
    wrench_scale: float = 200.0  # N per unit of the wrench action, per axis

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            require(
                is_finite_number(value) and value >= 0,
                "TaskParams",
                f.name,
                f"must be a non-negative number, got {value!r}",
            )
            object.__setattr__(self, f.name, float(value))
        for name in ("error_scale", "max_error", "wrench_scale"):
            require(getattr(self, name) > 0, "TaskParams", name, "must be positive")

    def row(self) -> np.ndarray:
        """The compiled step's task row (:data:`TASK_ROW`)."""
        return TASK_ROW.pack({f.name: getattr(self, f.name) for f in TASK_ROW.fields})


@njit(cache=True, inline="always")
def finish_one(r, o, task):
    """Termination, truncation and reward of one robot after a step.

    ``r`` is its row of the simulation (plant, episode, counters), ``o`` its output row
    with the plant's failure code; the final failure code, the flags and the reward are
    written back into ``o``.
    """
    failure = o[L.O_FAILURE]
    err = o[L.O_ERROR]
    if failure == L.FAIL_NONE and err > task[_MAX_ERROR]:
        failure = L.FAIL_ERROR
    terminated = failure != L.FAIL_NONE
    if failure == L.FAIL_NONFINITE:
        err = task[_MAX_ERROR]
    span = r[L.R_PLANT + L.P_TMAX] - r[L.R_PLANT + L.P_TMIN]
    reward = -err / task[_ERROR_SCALE] - task[_TV_WEIGHT] * o[L.O_CMD_CHANGE] / span
    if terminated:
        reward -= task[_FAILURE_PENALTY]
    steps = r[L.R_COUNT + L.I_STEP]
    o[L.O_ERROR] = err
    o[L.O_FAILURE] = failure
    o[L.O_REWARD] = reward
    o[L.O_TERMINATED] = 1.0 if terminated else 0.0
    o[L.O_TRUNCATED] = 1.0 if (not terminated and steps >= r[L.R_EPISODE + L.E_STEPS]) else 0.0
