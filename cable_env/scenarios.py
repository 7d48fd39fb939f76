"""Scenarios: a named registry with train/test splits and a strict TOML loader (§8).

A scenario fixes the reference trajectory, the start, the wind field, the true plant,
the nominal plant that controllers are told about, and the sensor noise. The built-in
scenarios are the TOML files in ``cable_env/scenario_files`` (read with the same loader
users call), plus the seeded random-gust generator ``random-gusts`` of the train split.

Schema (unknown fields are errors naming the field)::

    name = "crossgust"              # required
    split = "test"                  # "train" | "test" (default "test")
    description = "..."
    duration = 20.0                 # s
    trajectory = "circle"           # hover | circle | helix | figure8 | point_to_point
    initial_offset = [0.5, 0, 0]    # m, start relative to q_d(0)
    [trajectory_params]             # constructor arguments of the trajectory
    [wind]                          # heading_deg, heading_rate_deg_s, base
    [[wind.gust]]                   # start, period, amplitude (repeatable)
    [wind.ramp]                     # start, peak, hold, amplitude
    [wind.random]                   # amplitude, omega
    [wind.turbulence]               # model = dryden|kaimal|none, intensity, height
    [wind.eog]                      # start, amplitude, period (IEC extreme operating gust)
    [plant]                         # true plant: any PlantParams field
    [nominal]                       # what controllers are told: PlantParams fields
    [sensor]                        # position_std, velocity_std, tension_std

``[plant]`` changes the simulated robot only; the nominal plant starts from the §1 defaults
and takes only the ``[nominal]`` overrides, so ``[plant] mass = 6.5`` is a mass the
controllers do not know about. The control step (``dt``, ``substeps``) of the nominal plant
always follows the true plant.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from cable_env.params import PlantParams, SensorParams
from cable_env.trajectories import TRAJECTORIES, Circle, Trajectory, make_trajectory
from cable_env.wind import (
    ExtremeOperatingGust,
    Gust,
    Ramp,
    RandomWind,
    Turbulence,
    WindSpec,
)

__all__ = [
    "DEFAULT_SCENARIO",
    "SPLITS",
    "RandomGustScenarios",
    "Scenario",
    "ScenarioError",
    "get_scenario",
    "load_scenario",
    "register_scenario",
    "resolve_scenario",
    "scenario_from_dict",
    "scenario_names",
]

DEFAULT_SCENARIO = "paper"
SPLITS = ("train", "test")
WORKSPACE_MARGIN = 0.5  # m kept from the frame's sides and floor
PULLEY_MARGIN = 1.0  # m kept below the pulley plane, where tensions blow up


class ScenarioError(ValueError):
    """A scenario that cannot be built; the message names the file and the field."""


@dataclass(frozen=True)
class Scenario:
    """One fully specified episode setting (everything but the random draws)."""

    name: str
    split: str = "test"
    description: str = ""
    duration: float = 20.0  # s
    trajectory: Trajectory = field(default_factory=Circle)
    initial_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m from q_d(0)
    wind: WindSpec = field(default_factory=WindSpec)
    plant: PlantParams = field(default_factory=PlantParams)
    nominal: PlantParams = field(default_factory=PlantParams)
    sensor: SensorParams = field(default_factory=SensorParams)
    source: str = field(default="<python>", compare=False)

    def __post_init__(self) -> None:
        where = self.source
        if self.split not in SPLITS:
            raise ScenarioError(
                f"{where}: field 'split': must be one of {SPLITS}, got {self.split!r}"
            )
        if not (isinstance(self.duration, (int, float)) and self.duration > 0):
            raise ScenarioError(f"{where}: field 'duration': must be positive")
        object.__setattr__(self, "duration", float(self.duration))
        object.__setattr__(self, "initial_offset", tuple(float(v) for v in self.initial_offset))
        # The controller's sampling period is the true one.
        if (self.nominal.dt, self.nominal.substeps) != (self.plant.dt, self.plant.substeps):
            object.__setattr__(
                self,
                "nominal",
                replace(self.nominal, dt=self.plant.dt, substeps=self.plant.substeps),
            )
        self._check_workspace()

    @property
    def steps(self) -> int:
        """Episode length in control steps."""
        return max(1, round(self.duration / self.plant.dt))

    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Default (q0, q̇0): q_d(0) + initial_offset, and q̇_d(0)."""
        q, qd, _ = self.trajectory(0.0)
        return q[0] + np.asarray(self.initial_offset), qd[0].copy()

    def _check_workspace(self) -> None:
        p = self.plant
        t = np.linspace(0.0, self.duration, max(2, int(self.duration / 0.05) + 1))
        q, _, _ = self.trajectory(t)
        lo = np.array([WORKSPACE_MARGIN, WORKSPACE_MARGIN, WORKSPACE_MARGIN])
        hi = np.array(
            [
                p.frame_length - WORKSPACE_MARGIN,
                p.frame_width - WORKSPACE_MARGIN,
                p.pulley_height - PULLEY_MARGIN,
            ]
        )
        bad = np.flatnonzero(((q < lo) | (q > hi)).any(axis=1))
        if bad.size:
            i = bad[0]
            raise ScenarioError(
                f"{self.source}: field 'trajectory': the reference leaves the workspace "
                f"[{lo.round(2).tolist()}, {hi.round(2).tolist()}] m at t = {t[i]:.2f} s "
                f"(q_d = {q[i].round(3).tolist()})"
            )
        q0, _ = self.initial_state()
        if ((q0 < lo) | (q0 > hi)).any():
            raise ScenarioError(
                f"{self.source}: field 'initial_offset': the start {q0.round(3).tolist()} m "
                f"is outside the workspace"
            )

    @property
    def turbulent(self) -> bool:
        return self.wind.turbulent

    def sample(self, rng: np.random.Generator) -> Scenario:
        """A concrete scenario is its own sample (shared interface with generators)."""
        return self


@dataclass(frozen=True)
class RandomGustScenarios:
    """Seeded generator of training scenarios with randomised gusts.

    Each :meth:`sample` draws, from the environment's generator: base wind, heading,
    1…``max_gusts`` gusts, an optional ramp, the random component, (sometimes) light
    Dryden turbulence, and the true payload mass and winch lag (domain randomisation;
    the controllers keep the nominal 5 kg model). Ranges are uniform and documented by
    the fields.
    """

    name: str = "random-gusts"
    split: str = "train"
    description: str = (
        "Randomised base wind, heading, gusts, ramp and random component, payload mass "
        "and winch lag."
    )
    duration: float = 20.0  # s
    trajectory: Trajectory = field(default_factory=Circle)
    base_range: tuple[float, float] = (2.0, 6.0)  # m/s
    heading_range_deg: tuple[float, float] = (0.0, 360.0)
    max_gusts: int = 3
    gust_amplitude_range: tuple[float, float] = (2.0, 7.0)  # m/s
    gust_period_range: tuple[float, float] = (1.0, 5.0)  # s
    ramp_probability: float = 0.5
    ramp_amplitude_range: tuple[float, float] = (1.0, 3.0)  # m/s
    random_amplitude_range: tuple[float, float] = (0.0, 1.5)  # m/s
    random_omega_range: tuple[float, float] = (0.5, 3.0)  # rad/s
    turbulence_probability: float = 0.3  # light Dryden
    # Plant randomisation (unknown to controllers, whose nominal plant stays the §1 one).
    mass_range: tuple[float, float] = (4.0, 7.0)  # kg
    actuator_tau_range: tuple[float, float] = (0.02, 0.25)  # s
    plant: PlantParams = field(default_factory=PlantParams)
    nominal: PlantParams = field(default_factory=PlantParams)
    sensor: SensorParams = field(default_factory=SensorParams)
    source: str = field(default="<generator>", compare=False)

    def sample(self, rng: np.random.Generator) -> Scenario:
        """Draw one concrete scenario."""
        d = self.duration
        n_gusts = int(rng.integers(1, self.max_gusts + 1))
        gusts = tuple(
            Gust(
                start=float(rng.uniform(1.0, d - 3.0)),
                period=float(rng.uniform(*self.gust_period_range)),
                amplitude=float(rng.uniform(*self.gust_amplitude_range)),
            )
            for _ in range(n_gusts)
        )
        ramp = None
        if rng.random() < self.ramp_probability:
            start = float(rng.uniform(0.0, d - 6.0))
            ramp = Ramp(
                start=start,
                peak=start + float(rng.uniform(1.0, 4.0)),
                hold=float(rng.uniform(0.0, 4.0)),
                amplitude=float(rng.uniform(*self.ramp_amplitude_range)),
            )
        random = RandomWind(
            amplitude=float(rng.uniform(*self.random_amplitude_range)),
            omega=float(rng.uniform(*self.random_omega_range)),
        )
        turbulence = (
            Turbulence("dryden", "light") if rng.random() < self.turbulence_probability else None
        )
        wind = WindSpec(
            base=float(rng.uniform(*self.base_range)),
            heading_deg=float(rng.uniform(*self.heading_range_deg)),
            gusts=gusts,
            ramp=ramp,
            random=random,
            turbulence=turbulence,
        )
        plant = replace(
            self.plant,
            mass=float(rng.uniform(*self.mass_range)),
            actuator_tau=float(rng.uniform(*self.actuator_tau_range)),
        )
        return Scenario(
            name=self.name,
            split=self.split,
            description=self.description,
            duration=d,
            trajectory=self.trajectory,
            wind=wind,
            plant=plant,
            nominal=self.nominal,
            sensor=self.sensor,
            source=self.source,
        )


ScenarioLike = Scenario | RandomGustScenarios


# ----------------------------------------------------------------------------- loader
class _Reader:
    """Typed access to one TOML table; every error names the file and the dotted field."""

    def __init__(self, source: str, table: Mapping[str, Any], prefix: str = "") -> None:
        self.source, self.table, self.prefix = source, table, prefix

    def fail(self, key: str, message: str) -> ScenarioError:
        return ScenarioError(f"{self.source}: field '{self.prefix}{key}': {message}")

    def check_keys(self, allowed: Iterable[str]) -> None:
        allowed = set(allowed)
        for key in self.table:
            if key not in allowed:
                raise self.fail(key, f"unknown field; allowed here: {', '.join(sorted(allowed))}")

    def has(self, key: str) -> bool:
        return key in self.table

    def number(self, key: str, default: float | None = None) -> float:
        if key not in self.table:
            if default is None:
                raise self.fail(key, "is required")
            return default
        value = self.table[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"expected a number, got {type(value).__name__} {value!r}")
        if not math.isfinite(value):
            raise self.fail(key, f"must be finite, got {value!r}")
        return float(value)

    def integer(self, key: str) -> int:
        value = self.table[key]
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"expected an integer, got {type(value).__name__} {value!r}")
        return value

    def string(self, key: str, default: str | None = None) -> str:
        if key not in self.table:
            if default is None:
                raise self.fail(key, "is required")
            return default
        value = self.table[key]
        if not isinstance(value, str):
            raise self.fail(key, f"expected a string, got {type(value).__name__} {value!r}")
        return value

    def vec3(self, key: str, default: tuple[float, float, float]) -> tuple[float, float, float]:
        if key not in self.table:
            return default
        value = self.table[key]
        if (
            not isinstance(value, list)
            or len(value) != 3
            or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value)
        ):
            raise self.fail(key, f"expected an array of three numbers, got {value!r}")
        return tuple(float(v) for v in value)

    def sub(self, key: str) -> _Reader | None:
        if key not in self.table:
            return None
        value = self.table[key]
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a table, got {type(value).__name__} {value!r}")
        return _Reader(self.source, value, f"{self.prefix}{key}.")

    def subs(self, key: str) -> list[_Reader]:
        if key not in self.table:
            return []
        value = self.table[key]
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.fail(key, "expected an array of tables ([[...]] entries)")
        return [_Reader(self.source, v, f"{self.prefix}{key}[{i}].") for i, v in enumerate(value)]

    def build(self, cls: type, **kwargs: Any) -> Any:
        """Construct a component, turning its own validation errors into named ones."""
        try:
            return cls(**kwargs)
        except (ValueError, TypeError) as exc:
            field_name = str(exc).split(":", 1)[0].rsplit(".", 1)[-1]
            message = str(exc).split(":", 1)[-1].strip()
            raise self.fail(field_name, message) from None


def _read_params(reader: _Reader | None, cls: type) -> Any:
    if reader is None:
        return cls()
    names = [f.name for f in fields(cls)]
    reader.check_keys(names)
    kwargs: dict[str, Any] = {}
    for f in fields(cls):
        if not reader.has(f.name):
            continue
        if f.name == "extra_force":
            kwargs[f.name] = reader.vec3(f.name, (0.0, 0.0, 0.0))
        elif f.name == "substeps":
            kwargs[f.name] = reader.integer(f.name)
        else:
            kwargs[f.name] = reader.number(f.name)
    return reader.build(cls, **kwargs)


def _read_wind(reader: _Reader | None) -> WindSpec:
    if reader is None:
        return WindSpec(base=0.0)
    reader.check_keys(
        ["heading_deg", "heading_rate_deg_s", "base", "gust", "ramp", "random", "turbulence", "eog"]
    )
    gusts = []
    for g in reader.subs("gust"):
        g.check_keys(["start", "period", "amplitude"])
        gusts.append(
            g.build(
                Gust,
                start=g.number("start"),
                period=g.number("period"),
                amplitude=g.number("amplitude"),
            )
        )
    if len(gusts) > 8:
        raise reader.fail("gust", f"at most 8 gusts are supported, got {len(gusts)}")
    ramp = reader.sub("ramp")
    if ramp is not None:
        ramp.check_keys(["start", "peak", "hold", "amplitude"])
        ramp = ramp.build(
            Ramp,
            start=ramp.number("start"),
            peak=ramp.number("peak"),
            hold=ramp.number("hold", 0.0),
            amplitude=ramp.number("amplitude"),
        )
    rnd = reader.sub("random")
    if rnd is not None:
        rnd.check_keys(["amplitude", "omega"])
        rnd = rnd.build(RandomWind, amplitude=rnd.number("amplitude"), omega=rnd.number("omega"))
    turb = reader.sub("turbulence")
    if turb is not None:
        turb.check_keys(["model", "intensity", "height"])
        turb = turb.build(
            Turbulence,
            model=turb.string("model"),
            intensity=turb.string("intensity", "moderate"),
            height=turb.number("height", 10.0),
        )
    eog = reader.sub("eog")
    if eog is not None:
        eog.check_keys(["start", "amplitude", "period"])
        eog = eog.build(
            ExtremeOperatingGust,
            start=eog.number("start"),
            amplitude=eog.number("amplitude"),
            period=eog.number("period", 10.5),
        )
    return reader.build(
        WindSpec,
        base=reader.number("base", 0.0),
        heading_deg=reader.number("heading_deg", 0.0),
        heading_rate_deg_s=reader.number("heading_rate_deg_s", 0.0),
        gusts=tuple(gusts),
        ramp=ramp,
        random=rnd,
        turbulence=turb,
        eog=eog,
    )


_TOP_FIELDS = (
    "name",
    "split",
    "description",
    "duration",
    "trajectory",
    "trajectory_params",
    "initial_offset",
    "wind",
    "plant",
    "nominal",
    "sensor",
)


def scenario_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> Scenario:
    """Build a :class:`Scenario` from a parsed TOML document (same rules as the files)."""
    top = _Reader(source, data)
    top.check_keys(_TOP_FIELDS)
    traj_name = top.string("trajectory", "circle")
    if traj_name not in TRAJECTORIES:
        raise top.fail(
            "trajectory",
            f"unknown trajectory {traj_name!r}; registered: {', '.join(sorted(TRAJECTORIES))}",
        )
    traj_reader = top.sub("trajectory_params")
    try:
        trajectory = make_trajectory(traj_name, traj_reader.table if traj_reader else None)
    except (ValueError, TypeError) as exc:
        message = str(exc)
        key = message.split(":", 1)[0].rsplit(".", 1)[-1]
        raise ScenarioError(
            f"{source}: field 'trajectory_params.{key}': {message.split(':', 1)[-1].strip()}"
        ) from None
    scenario = Scenario(
        name=top.string("name"),
        split=top.string("split", "test"),
        description=top.string("description", ""),
        duration=top.number("duration", 20.0),
        trajectory=trajectory,
        initial_offset=top.vec3("initial_offset", (0.0, 0.0, 0.0)),
        wind=_read_wind(top.sub("wind")),
        plant=_read_params(top.sub("plant"), PlantParams),
        nominal=_read_params(top.sub("nominal"), PlantParams),
        sensor=_read_params(top.sub("sensor"), SensorParams),
        source=source,
    )
    return scenario


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario TOML file; any problem raises :class:`ScenarioError` naming it."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read scenario file ({exc.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: invalid TOML: {exc}") from None
    return scenario_from_dict(data, source=str(path))


# --------------------------------------------------------------------------- registry
_REGISTRY: dict[str, ScenarioLike] = {}


def _load_builtins() -> None:
    if _REGISTRY:
        return
    folder = resources.files("cable_env") / "scenario_files"
    for item in sorted(folder.iterdir(), key=lambda p: p.name):
        if item.name.endswith(".toml"):
            data = tomllib.loads(item.read_text(encoding="utf-8"))
            s = scenario_from_dict(data, source=f"cable_env/scenario_files/{item.name}")
            _REGISTRY[s.name] = s
    gen = RandomGustScenarios()
    _REGISTRY[gen.name] = gen


def register_scenario(scenario: ScenarioLike, overwrite: bool = False) -> None:
    """Add a scenario (or generator) to the registry under its name."""
    _load_builtins()
    if scenario.name in _REGISTRY and not overwrite:
        raise ScenarioError(f"scenario {scenario.name!r} is already registered")
    _REGISTRY[scenario.name] = scenario


def scenario_names(split: str | None = None) -> list[str]:
    """Registered names, optionally of one split, in sorted order."""
    _load_builtins()
    if split is not None and split not in SPLITS:
        raise ScenarioError(f"unknown split {split!r}; use one of {', '.join(SPLITS)}")
    return sorted(n for n, s in _REGISTRY.items() if split is None or s.split == split)


def get_scenario(name: str) -> ScenarioLike:
    """The registered scenario called ``name``."""
    _load_builtins()
    if name not in _REGISTRY:
        raise ScenarioError(
            f"unknown scenario {name!r}; registered: {', '.join(sorted(_REGISTRY))}"
        )
    return _REGISTRY[name]


def resolve_scenario(spec: str | Path | ScenarioLike) -> ScenarioLike:
    """A scenario from a registered name, a TOML path, or a scenario object."""
    if isinstance(spec, (Scenario, RandomGustScenarios)):
        return spec
    if isinstance(spec, Path) or (isinstance(spec, str) and spec.endswith(".toml")):
        return load_scenario(spec)
    if isinstance(spec, str):
        return get_scenario(spec)
    raise ScenarioError(f"a scenario is a name, a .toml path or a Scenario, got {spec!r}")
