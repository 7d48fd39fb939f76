"""Parameters of the plant and the sensors, as frozen dataclasses in SI units.

Every default is the value of ``docs/design.md`` §1 and carries its source in the field comment.
The compiled kernels do not read these objects: :func:`plant_row` flattens a
:class:`PlantParams` into the float row laid out in :mod:`cable_env.sim.layout`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from cable_env.sim import layout as L
from cable_env.sim.checks import require

__all__ = ["PlantParams", "SensorParams", "plant_row"]


@dataclass(frozen=True)
class PlantParams:
    """The four-cable suspended robot: geometry, payload, winches, air and timing.

    Pulleys sit at the corners of the frame at height ``pulley_height``:
    B1 = (0, 0, H), B2 = (a, 0, H), B3 = (a, b, H), B4 = (0, b, H) (paper Fig. 2).
    """

    frame_length: float = 20.0  # a, m along x (paper §4)
    frame_width: float = 12.0  # b, m along y (paper §4)
    pulley_height: float = 10.0  # H, m (our choice; the paper is silent)
    mass: float = 5.0  # m, kg payload (paper §4)
    gravity: float = 9.8  # g, m/s² (paper §4)
    tension_min: float = 5.0  # N, ≈0.1 m g: cables stay taut (scaled from CASPR robot files)
    tension_max: float = 250.0  # N, ≈5 m g winch limit (scaled from CASPR robot files)
    actuator_tau: float = 0.05  # s, first-order winch tension lag; 0 disables (assumption)
    air_density: float = 1.25  # rho, kg/m³ (paper §2.2)
    drag_coefficient: float = 1.2  # C_d, wind shape coefficient (paper §2.2)
    area: float = 0.5  # A, m² windward area of the load (our choice; the paper is silent)
    damping: float = 0.0  # N·s/m, optional viscous damping on the payload velocity
    extra_force: tuple[float, float, float] = (0.0, 0.0, 0.0)  # N, optional constant force
    dt: float = 0.01  # s, control step (100 Hz); the tension command is held over it
    substeps: int = 10  # RK4 physics steps per control step (h = dt / substeps = 1 ms)

    def __post_init__(self) -> None:
        owner = "PlantParams"
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "extra_force":
                require(
                    len(value) == 3 and all(math.isfinite(float(v)) for v in value),
                    owner,
                    f.name,
                    f"must be three finite numbers, got {value!r}",
                )
                object.__setattr__(self, f.name, tuple(float(v) for v in value))
            elif f.name == "substeps":
                require(
                    isinstance(value, int) and not isinstance(value, bool) and value >= 1,
                    owner,
                    f.name,
                    f"must be a positive integer, got {value!r}",
                )
            else:
                require(
                    isinstance(value, (int, float))
                    and not isinstance(value, bool)
                    and math.isfinite(value),
                    owner,
                    f.name,
                    f"must be a finite number, got {value!r}",
                )
                object.__setattr__(self, f.name, float(value))
        for name in ("frame_length", "frame_width", "pulley_height", "mass", "dt"):
            require(getattr(self, name) > 0, owner, name, "must be positive")
        for name in ("gravity", "air_density", "drag_coefficient", "area", "damping"):
            require(getattr(self, name) >= 0, owner, name, "must be non-negative")
        require(self.actuator_tau >= 0, owner, "actuator_tau", "must be non-negative")
        require(self.tension_min > 0, owner, "tension_min", "must be positive (cables only pull)")
        require(
            self.tension_max > self.tension_min,
            owner,
            "tension_max",
            f"must exceed tension_min = {self.tension_min}",
        )

    @property
    def pulleys(self) -> np.ndarray:
        """Cable exit points B_k, shape (4, 3), m."""
        a, b, h = self.frame_length, self.frame_width, self.pulley_height
        return np.array([[0.0, 0.0, h], [a, 0.0, h], [a, b, h], [0.0, b, h]])

    @property
    def h(self) -> float:
        """Physics (RK4) step, s."""
        return self.dt / self.substeps

    @property
    def drag_gain(self) -> float:
        """½ ρ C_d A, kg/m: the wind force is drag_gain · ‖v_rel‖ · v_rel."""
        return 0.5 * self.air_density * self.drag_coefficient * self.area

    @property
    def weight(self) -> float:
        """m g, N."""
        return self.mass * self.gravity


@dataclass(frozen=True)
class SensorParams:
    """What the controllers measure: white Gaussian noise drawn once per control step,
    and a delay.

    ``delay_steps`` = k: every measurement (position, velocity and the cable tensions)
    reaches the controller k control steps after it was taken; until step k, the first
    measurement of the episode. The reference and the time are not delayed.
    """

    position_std: float = 0.0  # m
    velocity_std: float = 0.0  # m/s
    tension_std: float = 0.0  # N
    # control steps; added after the noise fields, so its default stays out of the
    # scenario hash (cable_env.identity) and earlier results keep their identity
    delay_steps: int = field(default=0, metadata={"identity_omit_default": True})

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "delay_steps":
                require(
                    isinstance(value, (int, np.integer))
                    and not isinstance(value, bool)
                    and 0 <= value <= L.MAX_DELAY_STEPS,
                    "SensorParams",
                    f.name,
                    f"must be an integer number of control steps in 0…{L.MAX_DELAY_STEPS}, "
                    f"got {value!r}",
                )
                object.__setattr__(self, f.name, int(value))
                continue
            require(
                isinstance(value, (int, float))
                and not isinstance(value, bool)
                and math.isfinite(value)
                and value >= 0,
                "SensorParams",
                f.name,
                f"must be a non-negative number, got {value!r}",
            )
            object.__setattr__(self, f.name, float(value))

    @property
    def noisy(self) -> bool:
        return self.position_std > 0 or self.velocity_std > 0 or self.tension_std > 0


def plant_row(params: PlantParams) -> np.ndarray:
    """Flatten ``params`` into the kernels' plant row (:data:`cable_env.sim.layout.PLANT`)."""
    lag_half = lag_full = 0.0
    # Exact discretisation of T' = (T_cmd − T)/tau over half and whole RK4 steps.
    if params.actuator_tau > 0:
        lag_half = math.exp(-0.5 * params.h / params.actuator_tau)
        lag_full = math.exp(-params.h / params.actuator_tau)
    return L.PLANT.pack(
        mass=params.mass,
        gravity=params.gravity,
        drag=params.drag_gain,
        damping=params.damping,
        fext=params.extra_force,
        tmin=params.tension_min,
        tmax=params.tension_max,
        lag_half=lag_half,
        lag_full=lag_full,
        pulleys=params.pulleys,
    )
