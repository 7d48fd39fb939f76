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
    [wind.turbulence]               # model = dryden|kaimal|none, intensity|w20, height
    [wind.eog]                      # start, amplitude, period (IEC extreme operating gust)
    [plant]                         # true plant: any PlantParams field
    [nominal]                       # what controllers are told: PlantParams fields
    [sensor]                        # position_std, velocity_std, tension_std, delay_steps

``[plant]`` changes the simulated robot only; the nominal plant starts from the §1 defaults
and takes only the ``[nominal]`` overrides, so ``[plant] mass = 6.5`` is a mass the
controllers do not know about. The control step (``dt``, ``substeps``) of the nominal plant
always follows the true plant.
"""

from __future__ import annotations

import copy
import math
import re
import tomllib
import typing
from collections.abc import Callable, Iterable, Mapping
from dataclasses import MISSING, dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from cable_env.inputs import InputError, name_problem, read_text
from cable_env.sim.params import PlantParams, SensorParams
from cable_env.sim.trajectories import TRAJECTORIES, Circle, Trajectory, make_trajectory
from cable_env.sim.turbulence import Turbulence
from cable_env.sim.wind import (
    Gust,
    Ramp,
    RandomWind,
    WindSpec,
)

__all__ = [
    "DEFAULT_SCENARIO",
    "SPLITS",
    "RandomGustScenarios",
    "Scenario",
    "ScenarioError",
    "episode_steps",
    "get_scenario",
    "load_scenario",
    "read_document",
    "register_scenario",
    "resolve_scenario",
    "scenario_document",
    "scenario_from_dict",
    "scenario_names",
    "set_level_lookup",
]

DEFAULT_SCENARIO = "paper"
SPLITS = ("train", "test")


def episode_steps(duration: float, dt: float) -> int:
    """Episode length in control steps of a scenario (or generator) of ``duration``."""
    return max(1, round(duration / dt))


WORKSPACE_MARGIN = 0.5  # m kept from the frame's sides and floor
PULLEY_MARGIN = 1.0  # m kept below the pulley plane, where tensions blow up
# Sizes refused before any work: beyond them an episode is a typo, not an experiment.
MAX_DURATION = 3600.0  # s, one hour of simulated time per episode
MAX_SUBSTEPS = 1000  # RK4 steps per control step
MAX_STEPS = 1_000_000  # control steps per episode (duration / dt)
# Peak reference speed, m/s: more than twice the fastest built-in reference (4.3 m/s),
# and far beyond what the winches of a 20 m frame reel in; only typos go faster.
MAX_REFERENCE_SPEED = 10.0
REFERENCE_SAMPLES = 200_000  # at most this many instants checked along the reference
SCENARIO_FILE_LIMIT = 2**20  # bytes; a scenario file is a few hundred bytes of TOML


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
    # The ladder this scenario is a level of (cable_env.ladders), None for a standalone one.
    ladder: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        where = self.source
        # The name becomes part of file names (figures) and reports: a safe name only.
        problem = name_problem(self.name)
        if problem is not None:
            raise ScenarioError(f"{where}: field 'name': {problem}")
        if self.split not in SPLITS:
            raise ScenarioError(
                f"{where}: field 'split': must be one of {SPLITS}, got {self.split!r}"
            )
        if not (
            isinstance(self.duration, (int, float))
            and not isinstance(self.duration, bool)
            and math.isfinite(self.duration)
            and self.duration > 0
        ):
            raise ScenarioError(
                f"{where}: field 'duration': must be a positive number of seconds, "
                f"got {self.duration!r}"
            )
        if self.duration > MAX_DURATION:
            raise ScenarioError(
                f"{where}: field 'duration': {self.duration:g} s is longer than the "
                f"{MAX_DURATION:g} s an episode may last"
            )
        object.__setattr__(self, "duration", float(self.duration))
        offset = self.initial_offset
        try:
            offset = tuple(float(v) for v in offset)
        except (TypeError, ValueError):
            offset = ()
        if len(offset) != 3 or not all(math.isfinite(v) for v in offset):
            raise ScenarioError(
                f"{where}: field 'initial_offset': must be three finite numbers (m), "
                f"got {self.initial_offset!r}"
            )
        object.__setattr__(self, "initial_offset", offset)
        self._check_sizes()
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
        return episode_steps(self.duration, self.plant.dt)

    def _check_sizes(self) -> None:
        """Refuse a control step, substep count or episode length no run could afford."""
        p, where = self.plant, self.source
        if p.dt > self.duration:
            raise ScenarioError(
                f"{where}: field 'plant.dt': the control step {p.dt:g} s is longer than "
                f"the duration {self.duration:g} s"
            )
        if p.substeps > MAX_SUBSTEPS:
            raise ScenarioError(
                f"{where}: field 'plant.substeps': {p.substeps} RK4 steps per control step; "
                f"at most {MAX_SUBSTEPS}"
            )
        if self.steps > MAX_STEPS:
            raise ScenarioError(
                f"{where}: field 'plant.dt': {self.duration:g} s at dt = {p.dt:g} s is "
                f"{self.steps} control steps; at most {MAX_STEPS}"
            )

    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Default (q0, q̇0): q_d(0) + initial_offset, and q̇_d(0)."""
        q, qd, _ = self.trajectory(0.0)
        return q[0] + np.asarray(self.initial_offset), qd[0].copy()

    def _check_workspace(self) -> None:
        p = self.plant
        # At the control step (what the env sees), so a short, fast move is not missed.
        samples = min(REFERENCE_SAMPLES, self.steps + 1)
        t = np.linspace(0.0, self.duration, max(2, samples))
        q, qd, qdd = self.trajectory(t)
        if not (np.isfinite(q).all() and np.isfinite(qd).all() and np.isfinite(qdd).all()):
            raise ScenarioError(f"{self.source}: field 'trajectory': the reference is not finite")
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
        # Checked after the workspace: a reference out of the frame is the plainer error.
        speed = np.linalg.norm(qd, axis=1)
        # The mean speed between samples bounds the peak from below: a move shorter than
        # the sampling step still shows as a jump.
        jump = np.linalg.norm(np.diff(q, axis=0), axis=1) / (t[1] - t[0])
        if jump.max() > MAX_REFERENCE_SPEED >= speed.max():
            speed = np.concatenate([jump, [0.0]])
        if speed.max() > MAX_REFERENCE_SPEED:
            i = int(speed.argmax())
            raise ScenarioError(
                f"{self.source}: field 'trajectory': the reference moves at "
                f"{speed[i]:.3g} m/s at t = {t[i]:.2f} s; at most {MAX_REFERENCE_SPEED:g} m/s"
            )
        # In still air the four cables pull at most 4 T_max in total, so
        # m ‖q̈_d + g e_z‖ ≤ 4 T_max is needed for any tension set to follow the reference.
        pull = p.mass * np.linalg.norm(qdd + np.array([0.0, 0.0, p.gravity]), axis=1)
        if pull.max() > 4.0 * p.tension_max:
            i = int(pull.argmax())
            raise ScenarioError(
                f"{self.source}: field 'trajectory': the reference accelerates at "
                f"{np.linalg.norm(qdd[i]):.3g} m/s² at t = {t[i]:.2f} s, which needs "
                f"{pull[i]:.0f} N; the four cables pull at most {4.0 * p.tension_max:g} N"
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
    1…``max_gusts`` gusts, an optional ramp, the random component, (sometimes) Dryden
    turbulence coherent with the base wind (W20 = V_b), and the true payload mass and
    winch lag (domain randomisation; the controllers keep the nominal 5 kg model). Ranges
    are uniform and documented by the fields.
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
    turbulence_probability: float = 0.3  # Dryden with W20 = the base wind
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
        # Dryden at W20 = the drawn base wind, so its strength stays coherent with it.
        turbulence = Turbulence("dryden") if rng.random() < self.turbulence_probability else None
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
        if not all(math.isfinite(v) for v in value):
            raise self.fail(key, f"must be three finite numbers, got {value!r}")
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
            field_name, message = _component_error(exc)
            if field_name is None:
                raise ScenarioError(
                    f"{self.source}: field '{self.prefix.rstrip('.') or cls.__name__}': {message}"
                ) from None
            raise self.fail(field_name, message) from None


# "Owner.field: problem" (or "owner.field[2]: problem"), the components' own messages.
_COMPONENT_ERROR = re.compile(r"^[A-Za-z_]\w*\.([A-Za-z_]\w*(?:\[\d+\])?): (.+)$", re.DOTALL)


def _component_error(exc: Exception) -> tuple[str | None, str]:
    """Split a component's validation message into (field, problem); field None if unnamed."""
    match = _COMPONENT_ERROR.match(str(exc))
    if match is None:
        return None, str(exc)
    return match.group(1), match.group(2)


def _check_waypoints(reader: _Reader) -> None:
    """``waypoints`` must be an array of [x, y, z] arrays of finite numbers (m)."""
    if not reader.has("waypoints"):
        return
    points = reader.table["waypoints"]
    if not isinstance(points, list):
        raise reader.fail("waypoints", f"expected an array of [x, y, z] points, got {points!r}")
    for i, point in enumerate(points):
        if (
            not isinstance(point, list)
            or len(point) != 3
            or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in point)
            or not all(math.isfinite(v) for v in point)
        ):
            raise reader.fail(
                f"waypoints[{i}]", f"expected [x, y, z], three finite numbers in m, got {point!r}"
            )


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
        elif f.type == "int":  # substeps, delay_steps
            kwargs[f.name] = reader.integer(f.name)
        else:
            kwargs[f.name] = reader.number(f.name)
    return reader.build(cls, **kwargs)


def _read_component(reader: _Reader, cls: type) -> Any:
    """A wind component from its table, field by field from the dataclass declaration.

    A field without a default is required, unless its metadata gives a ``file_default``;
    its annotation says whether it takes a number, a string or either.
    """
    items = fields(cls)
    reader.check_keys([f.name for f in items])
    kwargs: dict[str, Any] = {}
    for f in items:
        has_default = f.default is not MISSING or f.default_factory is not MISSING
        if not reader.has(f.name):
            if "file_default" in f.metadata:
                kwargs[f.name] = f.metadata["file_default"]
            elif not has_default:
                raise reader.fail(f.name, "is required")
            continue
        kinds = str(f.type)
        value = reader.table[f.name]
        if "str" in kinds and isinstance(value, str):
            kwargs[f.name] = value
        elif "float" in kinds or "int" in kinds:
            kwargs[f.name] = reader.number(f.name)
        else:
            kwargs[f.name] = reader.string(f.name)
    return reader.build(cls, **kwargs)


def _read_wind(reader: _Reader | None) -> WindSpec:
    """The ``[wind]`` table, read from :class:`WindSpec`'s declaration: numbers for its
    scalar fields, a sub-table for each optional component, an array of tables for each
    tuple of components (under the TOML key of the field's ``toml`` metadata)."""
    if reader is None:
        return WindSpec(base=0.0)
    hints = typing.get_type_hints(WindSpec)
    keys = {f.metadata.get("toml", f.name): f for f in fields(WindSpec)}
    reader.check_keys(keys)
    kwargs: dict[str, Any] = {}
    for key, f in keys.items():
        hint = hints[f.name]
        if typing.get_origin(hint) is tuple:  # tuple[Component, ...]
            cls = typing.get_args(hint)[0]
            kwargs[f.name] = tuple(_read_component(sub, cls) for sub in reader.subs(key))
        elif hint is float:
            if reader.has(key):
                kwargs[f.name] = reader.number(key)
        else:  # Component | None
            cls = next(t for t in typing.get_args(hint) if t is not type(None))
            sub = reader.sub(key)
            kwargs[f.name] = None if sub is None else _read_component(sub, cls)
    # A named Dryden class is a wind speed (its W20): it is the default base wind.
    turb = kwargs.get("turbulence")
    class_wind = turb.class_mean_wind if turb is not None else None
    kwargs.setdefault("base", 0.0 if class_wind is None else class_wind)
    return reader.build(WindSpec, **kwargs)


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


def scenario_from_dict(
    data: Mapping[str, Any], source: str = "<dict>", ladder: str | None = None
) -> Scenario:
    """Build a :class:`Scenario` from a parsed TOML document (same rules as the files);
    ``ladder`` names the ladder it is a level of (:mod:`cable_env.ladders`)."""
    top = _Reader(source, data)
    top.check_keys(_TOP_FIELDS)
    traj_name = top.string("trajectory", "circle")
    if traj_name not in TRAJECTORIES:
        raise top.fail(
            "trajectory",
            f"unknown trajectory {traj_name!r}; registered: {', '.join(sorted(TRAJECTORIES))}",
        )
    traj_reader = top.sub("trajectory_params")
    if traj_reader is not None:
        _check_waypoints(traj_reader)
    try:
        trajectory = make_trajectory(traj_name, traj_reader.table if traj_reader else None)
    except (ValueError, TypeError) as exc:
        key, message = _component_error(exc)
        where = f"trajectory_params.{key}" if key else "trajectory_params"
        raise ScenarioError(f"{source}: field '{where}': {message}") from None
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
        ladder=ladder,
    )
    return scenario


def read_document(path: str | Path, what: str = "scenario file") -> dict[str, Any]:
    """The parsed TOML of a scenario (or ladder) file; any problem raises
    :class:`ScenarioError` naming it.

    The file is read through :func:`cable_env.inputs.read_text`: a FIFO, a device or a
    file over :data:`SCENARIO_FILE_LIMIT` is refused before it is read, and a UTF-8
    byte-order mark is dropped.
    """
    try:
        text = read_text(path, what, limit=SCENARIO_FILE_LIMIT)
    except InputError as exc:
        raise ScenarioError(str(exc)) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: invalid TOML: {exc}") from None


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario TOML file (:func:`read_document`); any problem raises
    :class:`ScenarioError` naming it."""
    return scenario_from_dict(read_document(path), source=str(path))


# --------------------------------------------------------------------------- registry
_REGISTRY: dict[str, ScenarioLike] = {}
_DOCUMENTS: dict[str, dict[str, Any]] = {}  # the TOML document of each built-in file
# Looks up a name NAME@LEVEL (a ladder's level); cable_env.ladders sets it at import.
_level_lookup: Callable[[str], Scenario] | None = None


def _load_builtins() -> None:
    if _REGISTRY:
        return
    folder = resources.files("cable_env") / "scenario_files"
    for item in sorted(folder.iterdir(), key=lambda p: p.name):
        if item.name.endswith(".toml"):
            data = tomllib.loads(item.read_text(encoding="utf-8"))
            s = scenario_from_dict(data, source=f"cable_env/scenario_files/{item.name}")
            _REGISTRY[s.name] = s
            _DOCUMENTS[s.name] = data
    gen = RandomGustScenarios()
    _REGISTRY[gen.name] = gen


def set_level_lookup(lookup: Callable[[str], Scenario]) -> None:
    """Resolve names ``NAME@LEVEL`` with ``lookup`` (set by :mod:`cable_env.ladders`)."""
    global _level_lookup
    _level_lookup = lookup


def scenario_document(name: str) -> dict[str, Any]:
    """A copy of the TOML document a built-in scenario file holds (a ladder's base), even
    when a scenario registered later took its name."""
    _load_builtins()
    if name not in _DOCUMENTS:
        get_scenario(name)  # an unknown name: the registry's own error
        raise ScenarioError(
            f"scenario {name!r} was not read from a scenario file; a ladder needs a file's base"
        )
    return copy.deepcopy(_DOCUMENTS[name])


def register_scenario(scenario: ScenarioLike, overwrite: bool = False) -> None:
    """Add a scenario (or generator) to the registry under its name."""
    _load_builtins()
    if "@" in scenario.name:
        raise ScenarioError(
            f"scenario name {scenario.name!r}: '@' is kept for ladder levels (NAME@LEVEL)"
        )
    if scenario.name in _REGISTRY and not overwrite:
        raise ScenarioError(f"scenario {scenario.name!r} is already registered")
    _REGISTRY[scenario.name] = scenario  # the built-in ladders keep their files' bases


def scenario_names(split: str | None = None) -> list[str]:
    """Registered names, optionally of one split, in sorted order (ladder levels aside:
    :func:`cable_env.ladders.ladder_names`)."""
    _load_builtins()
    if split is not None and split not in SPLITS:
        raise ScenarioError(f"unknown split {split!r}; use one of {', '.join(SPLITS)}")
    return sorted(n for n, s in _REGISTRY.items() if split is None or s.split == split)


def get_scenario(name: str) -> ScenarioLike:
    """The registered scenario called ``name``, or the ladder level ``LADDER@LEVEL``."""
    _load_builtins()
    if name not in _REGISTRY and "@" in name and _level_lookup is not None:
        return _level_lookup(name)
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
