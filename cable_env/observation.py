"""The observation layout and its decoding into SI units.

| index | field              | quantity                          | unit  | scaling |
|-------|--------------------|-----------------------------------|-------|---------|
| 0–2   | `error`            | e = q_d − q̃                       | m     | 1       |
| 3–5   | `error_rate`       | ė = q̇_d − q̃̇                       | m/s   | 1       |
| 6–8   | `position`         | measured position q̃               | m     | × 0.1   |
| 9–11  | `velocity`         | measured velocity q̃̇               | m/s   | 1       |
| 12–14 | `ref_velocity`     | q̇_d                               | m/s   | 1       |
| 15–17 | `ref_acceleration` | q̈_d                               | m/s²  | 1       |
| 18–21 | `tensions`         | measured applied tensions T̃       | N     | × 0.01  |
"""

from __future__ import annotations

import numpy as np

from cable_env import layout as L

__all__ = ["OBS_FIELDS", "decode_observation"]

# field -> (first index, width, scale applied in the observation)
OBS_FIELDS = {
    "error": (L.OBS_ERR, 3, 1.0),
    "error_rate": (L.OBS_ERR_RATE, 3, 1.0),
    "position": (L.OBS_POS, 3, L.POS_SCALE),
    "velocity": (L.OBS_VEL, 3, 1.0),
    "ref_velocity": (L.OBS_REF_VEL, 3, 1.0),
    "ref_acceleration": (L.OBS_REF_ACC, 3, 1.0),
    "tensions": (L.OBS_TENSION, 4, L.TENSION_SCALE),
}


def decode_observation(obs: np.ndarray) -> dict[str, np.ndarray]:
    """Split observations (22,) or (N, 22) into named float64 fields in SI units."""
    obs = np.asarray(obs)
    if obs.shape[-1] != L.OBS_SIZE:
        raise ValueError(f"observations have {L.OBS_SIZE} entries, got shape {obs.shape}")
    if not np.isfinite(obs).all():
        raise ValueError("observation contains NaN or inf")
    x = obs.astype(np.float64)
    return {name: x[..., i : i + w] / scale for name, (i, w, scale) in OBS_FIELDS.items()}
