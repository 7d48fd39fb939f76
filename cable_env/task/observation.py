"""The observation: its layout, the compiled builder, the space and the decoding.

Declared once in :data:`OBSERVATION` (name, width, unit, scaling, bound); the offsets
(``OBS_ERROR`` …), the Box bounds, the decoding into SI units and the table below are
derived from it. The values come from the physics' output row
(:data:`cable_env.sim.layout.OUTPUT`): the measured position, velocity and tensions
(with the scenario's sensor noise) and the reference of the same step: a sensor delay
(``[sensor] delay_steps``) delays the whole observation.

{table}

Values are clipped into the bounds, which a payload inside the frame never reaches;
non-finite entries (only after a numerical blow-up, which also terminates) read 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from gymnasium import spaces
from numba import njit

from cable_env.sim import layout as L

__all__ = [
    "OBSERVATION",
    "OBS_FIELDS",
    "ObsField",
    "decode_observation",
    "observation_space",
    "observation_table",
]


@dataclass(frozen=True)
class ObsField:
    """One group of observation entries: ``width`` values of ``quantity`` in ``unit``."""

    name: str
    width: int
    quantity: str
    unit: str
    scale: float  # observed value = SI value × scale
    bound: float  # |observed value| ≤ bound (after scaling), clipped


OBSERVATION: tuple[ObsField, ...] = (
    ObsField("error", 3, "tracking error e = q_d − q̃", "m", 1.0, 30.0),
    ObsField("error_rate", 3, "error rate ė = q̇_d − q̃̇", "m/s", 1.0, 50.0),
    ObsField("position", 3, "measured position q̃", "m", 0.1, 5.0),
    ObsField("velocity", 3, "measured velocity q̃̇", "m/s", 1.0, 50.0),
    ObsField("ref_velocity", 3, "reference velocity q̇_d", "m/s", 1.0, 50.0),
    ObsField("ref_acceleration", 3, "reference acceleration q̈_d", "m/s²", 1.0, 100.0),
    ObsField("tensions", 4, "measured applied tensions T̃_1 … T̃_4", "N", 0.01, 10.0),
)
_LAYOUT = L.Layout("OBS_", (L.Field(f.name, f.width, f.unit) for f in OBSERVATION))
_BY_NAME = {f.name: f for f in OBSERVATION}
# field -> (first index, width, scale applied in the observation)
OBS_FIELDS = {f.name: (_LAYOUT.offsets[f.name], f.width, f.scale) for f in OBSERVATION}

OBS_SIZE = _LAYOUT.size
OBS_ERROR = _LAYOUT.offsets["error"]
OBS_ERROR_RATE = _LAYOUT.offsets["error_rate"]
OBS_POSITION = _LAYOUT.offsets["position"]
OBS_VELOCITY = _LAYOUT.offsets["velocity"]
OBS_REF_VELOCITY = _LAYOUT.offsets["ref_velocity"]
OBS_REF_ACCELERATION = _LAYOUT.offsets["ref_acceleration"]
OBS_TENSIONS = _LAYOUT.offsets["tensions"]
POS_SCALE = _BY_NAME["position"].scale  # 1/m: the observed position is q / 10 m
TENSION_SCALE = _BY_NAME["tensions"].scale  # 1/N: the observed tensions are T / 100 N
# Bounds per group, after scaling (compile-time constants of the builder).
_LIM_ERROR = _BY_NAME["error"].bound
_LIM_ERROR_RATE = _BY_NAME["error_rate"].bound
_LIM_POSITION = _BY_NAME["position"].bound
_LIM_VELOCITY = _BY_NAME["velocity"].bound
_LIM_REF_VELOCITY = _BY_NAME["ref_velocity"].bound
_LIM_REF_ACCELERATION = _BY_NAME["ref_acceleration"].bound
_LIM_TENSIONS = _BY_NAME["tensions"].bound


def observation_table() -> str:
    """The observation table in Markdown (the env docstring and the docs show it)."""
    rows = [
        "| index | field | quantity | unit | scaling | bound (±) |",
        "|-------|-------|----------|------|---------|-----------|",
    ]
    for f in OBSERVATION:
        first = _LAYOUT.offsets[f.name]
        scaling = "1" if f.scale == 1.0 else f"× {f.scale:g}"
        rows.append(
            f"| {first}–{first + f.width - 1} | `{f.name}` | {f.quantity} | {f.unit} "
            f"| {scaling} | {f.bound:g} |"
        )
    return "\n".join(rows)


__doc__ = __doc__.replace("{table}", observation_table())


def observation_space() -> spaces.Box:
    """``Box(-high, high, (22,), float32)`` with the bounds of :data:`OBSERVATION`."""
    high = np.concatenate([np.full(f.width, f.bound) for f in OBSERVATION]).astype(np.float32)
    return spaces.Box(-high, high, dtype=np.float32)


def decode_observation(obs: np.ndarray) -> dict[str, np.ndarray]:
    """Split observations (22,) or (N, 22) into named float64 fields in SI units."""
    obs = np.asarray(obs)
    if obs.shape[-1] != OBS_SIZE:
        raise ValueError(f"observations have {OBS_SIZE} entries, got shape {obs.shape}")
    if not np.isfinite(obs).all():
        raise ValueError("observation contains NaN or inf")
    x = obs.astype(np.float64)
    return {name: x[..., i : i + w] / scale for name, (i, w, scale) in OBS_FIELDS.items()}


@njit(cache=True, inline="always")
def _bounded(x, lim):
    """x clipped into [−lim, lim]; non-finite values (after a blow-up) read 0."""
    if not math.isfinite(x):
        return 0.0
    return min(max(x, -lim), lim)


@njit(cache=True, inline="always")
def observe_one(o, ob):
    """Write the observation ``ob`` of one robot from its output row ``o``."""
    for j in range(3):
        qm = o[L.O_QMEAS + j]
        vm = o[L.O_QDMEAS + j]
        # The reference of the measurement's own step (the sensor delay delays both).
        qr, vr, ar = o[L.O_REFMEAS + j], o[L.O_REFMEAS + 3 + j], o[L.O_REFMEAS + 6 + j]
        ob[OBS_ERROR + j] = _bounded(qr - qm, _LIM_ERROR)
        ob[OBS_ERROR_RATE + j] = _bounded(vr - vm, _LIM_ERROR_RATE)
        ob[OBS_POSITION + j] = _bounded(qm * POS_SCALE, _LIM_POSITION)
        ob[OBS_VELOCITY + j] = _bounded(vm, _LIM_VELOCITY)
        ob[OBS_REF_VELOCITY + j] = _bounded(vr, _LIM_REF_VELOCITY)
        ob[OBS_REF_ACCELERATION + j] = _bounded(ar, _LIM_REF_ACCELERATION)
    for k in range(4):
        ob[OBS_TENSIONS + k] = _bounded(o[L.O_TMEAS + k] * TENSION_SCALE, _LIM_TENSIONS)
