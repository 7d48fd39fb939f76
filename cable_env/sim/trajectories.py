"""Reference trajectories with analytic velocity and acceleration (``docs/design.md`` §3).

Each trajectory is a frozen dataclass; ``traj(t)`` returns (q_d, q̇_d, q̈_d), each of shape
(len(t), 3). The compiled :func:`reference_one` is the single implementation the
environment and these classes share; :meth:`Trajectory.encode` gives its parameter row.

| name             | q_d(t)                                                                  |
|------------------|-------------------------------------------------------------------------|
| `hover`          | c                                                                       |
| `circle`         | c + r (cos(ωt + φ), sin(ωt + φ), 0)  (paper-like: x cosine, y sine)      |
| `helix`          | circle + (0, 0, v_z t)                                                  |
| `figure8`        | c + (A_x sin ωt, A_y sin 2ωt, 0)                                        |
| `point_to_point` | dwell, then a minimum-jerk (quintic) move, between successive waypoints |
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np
from numba import njit

from cable_env.sim import layout as L

__all__ = [
    "TRAJECTORIES",
    "Circle",
    "Figure8",
    "Helix",
    "Hover",
    "PointToPoint",
    "Trajectory",
    "make_trajectory",
]

HOVER, CIRCLE, HELIX, FIGURE8, POINT_TO_POINT = 0, 1, 2, 3, 4
MAX_WAYPOINTS = 8


@njit(cache=True, inline="always")
def reference_one(kind, p, t):
    """(x, y, z, ẋ, ẏ, ż, ẍ, ÿ, z̈) of the reference at time t."""
    cx, cy, cz = p[0], p[1], p[2]
    if kind == HOVER:
        return cx, cy, cz, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    if kind in (CIRCLE, HELIX):
        r, w, phi = p[3], p[4], p[5]
        c = math.cos(w * t + phi)
        s = math.sin(w * t + phi)
        vz = p[6] if kind == HELIX else 0.0
        return (
            cx + r * c,
            cy + r * s,
            cz + vz * t,
            -r * w * s,
            r * w * c,
            vz,
            -r * w * w * c,
            -r * w * w * s,
            0.0,
        )
    if kind == FIGURE8:
        ax, ay, w = p[3], p[4], p[5]
        s1 = math.sin(w * t)
        c1 = math.cos(w * t)
        s2 = math.sin(2.0 * w * t)
        c2 = math.cos(2.0 * w * t)
        return (
            cx + ax * s1,
            cy + ay * s2,
            cz,
            ax * w * c1,
            2.0 * ay * w * c2,
            0.0,
            -ax * w * w * s1,
            -4.0 * ay * w * w * s2,
            0.0,
        )
    # POINT_TO_POINT: p = [n, move, dwell, waypoints...]
    n = int(p[0])
    move, dwell = p[1], p[2]
    period = move + dwell
    seg = math.floor(t / period) if t > 0.0 else 0
    if seg >= n - 1:
        b = 3 + 3 * (n - 1)
        return p[b], p[b + 1], p[b + 2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    tau = t - seg * period - dwell
    b = 3 + 3 * seg
    if tau <= 0.0:
        return p[b], p[b + 1], p[b + 2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    s = tau / move
    pos = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
    vel = 30.0 * s * s * (1.0 - s) * (1.0 - s) / move
    acc = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / (move * move)
    dx = p[b + 3] - p[b]
    dy = p[b + 4] - p[b + 1]
    dz = p[b + 5] - p[b + 2]
    return (
        p[b] + pos * dx,
        p[b + 1] + pos * dy,
        p[b + 2] + pos * dz,
        vel * dx,
        vel * dy,
        vel * dz,
        acc * dx,
        acc * dy,
        acc * dz,
    )


@njit(cache=True)
def _reference_series(kind, p, t, out):
    for i in range(t.shape[0]):
        r = reference_one(kind, p, t[i])
        for j in range(9):
            out[i, j] = r[j]


def _vec3(value: Any, owner: str, name: str) -> tuple[float, float, float]:
    try:
        out = tuple(float(v) for v in value)
    except TypeError:
        out = ()
    if len(out) != 3 or not all(math.isfinite(v) for v in out):
        raise ValueError(f"{owner}.{name}: must be three finite numbers, got {value!r}")
    return out


def _number(value: Any, owner: str, name: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{owner}.{name}: must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise ValueError(f"{owner}.{name}: must be positive, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Trajectory:
    """Base class: subclasses set ``name`` and ``kind`` and list their parameters."""

    name: ClassVar[str] = ""
    kind: ClassVar[int] = -1

    def _params(self) -> list[float]:
        raise NotImplementedError

    def encode(self) -> tuple[int, np.ndarray]:
        """(kind code, parameter row of length ``layout.TRAJ_SIZE``) for the kernel."""
        row = np.zeros(L.TRAJ_SIZE)
        values = self._params()
        row[: len(values)] = values
        return self.kind, row

    def __call__(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_d, q̇_d, q̈_d) at times ``t``, each (len(t), 3)."""
        t = np.ascontiguousarray(np.atleast_1d(np.asarray(t, dtype=float)))
        out = np.empty((t.shape[0], 9))
        kind, row = self.encode()
        _reference_series(kind, row, t, out)
        return out[:, 0:3], out[:, 3:6], out[:, 6:9]


@dataclass(frozen=True)
class Hover(Trajectory):
    """Hold the payload at ``centre``."""

    name: ClassVar[str] = "hover"
    kind: ClassVar[int] = HOVER
    centre: tuple[float, float, float] = (10.0, 6.0, 5.0)  # m

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre", _vec3(self.centre, "hover", "centre"))

    def _params(self) -> list[float]:
        return list(self.centre)


@dataclass(frozen=True)
class Circle(Trajectory):
    """Horizontal circle, the paper-like default: centre (10, 6, 5) m, r = 3 m, ω = 0.5 rad/s."""

    name: ClassVar[str] = "circle"
    kind: ClassVar[int] = CIRCLE
    centre: tuple[float, float, float] = (10.0, 6.0, 5.0)  # m
    radius: float = 3.0  # m
    omega: float = 0.5  # rad/s
    phase: float = 0.0  # rad

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre", _vec3(self.centre, self.name, "centre"))
        object.__setattr__(self, "radius", _number(self.radius, self.name, "radius", True))
        object.__setattr__(self, "omega", _number(self.omega, self.name, "omega"))
        object.__setattr__(self, "phase", _number(self.phase, self.name, "phase"))

    def _params(self) -> list[float]:
        return [*self.centre, self.radius, self.omega, self.phase]


@dataclass(frozen=True)
class Helix(Trajectory):
    """A circle that climbs at ``climb_rate``; ``centre`` gives the height at t = 0."""

    name: ClassVar[str] = "helix"
    kind: ClassVar[int] = HELIX
    centre: tuple[float, float, float] = (10.0, 6.0, 3.5)  # m
    radius: float = 3.0  # m
    omega: float = 0.5  # rad/s
    phase: float = 0.0  # rad
    climb_rate: float = 0.15  # m/s

    def __post_init__(self) -> None:
        Circle.__post_init__(self)
        object.__setattr__(self, "climb_rate", _number(self.climb_rate, self.name, "climb_rate"))

    def _params(self) -> list[float]:
        return [*self.centre, self.radius, self.omega, self.phase, self.climb_rate]


@dataclass(frozen=True)
class Figure8(Trajectory):
    """Lissajous figure eight: x = c_x + A_x sin ωt, y = c_y + A_y sin 2ωt."""

    name: ClassVar[str] = "figure8"
    kind: ClassVar[int] = FIGURE8
    centre: tuple[float, float, float] = (10.0, 6.0, 5.0)  # m
    amplitude_x: float = 5.0  # m
    amplitude_y: float = 2.5  # m
    omega: float = 0.3  # rad/s

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre", _vec3(self.centre, self.name, "centre"))
        for name in ("amplitude_x", "amplitude_y", "omega"):
            object.__setattr__(self, name, _number(getattr(self, name), self.name, name))

    def _params(self) -> list[float]:
        return [*self.centre, self.amplitude_x, self.amplitude_y, self.omega]


@dataclass(frozen=True)
class PointToPoint(Trajectory):
    """Handling task: dwell ``dwell_time`` at each waypoint, then a minimum-jerk move.

    The move from P_i to P_{i+1} takes ``move_time`` with s(τ) = 10τ³ − 15τ⁴ + 6τ⁵;
    after the last waypoint the reference holds still.
    """

    name: ClassVar[str] = "point_to_point"
    kind: ClassVar[int] = POINT_TO_POINT
    waypoints: tuple[tuple[float, float, float], ...] = (
        (6.0, 4.0, 4.0),
        (14.0, 8.0, 6.0),
        (14.0, 4.0, 4.0),
        (6.0, 8.0, 6.0),
    )  # m
    move_time: float = 4.0  # s
    dwell_time: float = 1.0  # s

    def __post_init__(self) -> None:
        try:
            points = tuple(
                _vec3(p, self.name, f"waypoints[{i}]") for i, p in enumerate(self.waypoints)
            )
        except TypeError:
            raise ValueError(f"{self.name}.waypoints: must be a list of [x, y, z]") from None
        if not 2 <= len(points) <= MAX_WAYPOINTS:
            raise ValueError(
                f"{self.name}.waypoints: needs 2 to {MAX_WAYPOINTS} points, got {len(points)}"
            )
        object.__setattr__(self, "waypoints", points)
        object.__setattr__(self, "move_time", _number(self.move_time, self.name, "move_time", True))
        object.__setattr__(self, "dwell_time", _number(self.dwell_time, self.name, "dwell_time"))
        if self.dwell_time < 0:
            raise ValueError(f"{self.name}.dwell_time: must be non-negative")

    def _params(self) -> list[float]:
        flat = [c for p in self.waypoints for c in p]
        return [float(len(self.waypoints)), self.move_time, self.dwell_time, *flat]


TRAJECTORIES: dict[str, type[Trajectory]] = {
    cls.name: cls for cls in (Hover, Circle, Helix, Figure8, PointToPoint)
}


def make_trajectory(name: str, params: dict[str, Any] | None = None) -> Trajectory:
    """Build a registered trajectory by name; unknown names or parameters raise ``ValueError``."""
    if name not in TRAJECTORIES:
        raise ValueError(
            f"unknown trajectory {name!r}; registered: {', '.join(sorted(TRAJECTORIES))}"
        )
    cls = TRAJECTORIES[name]
    params = dict(params or {})
    allowed = {f.name for f in fields(cls)}
    for key in params:
        if key not in allowed:
            raise ValueError(
                f"{name}.{key}: unknown parameter; allowed: {', '.join(sorted(allowed))}"
            )
    return cls(**params)
