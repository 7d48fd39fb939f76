"""Column layouts of the per-robot arrays the compiled kernels work on, declared once.

The simulation keeps every robot's data in a few 2-D float arrays (leading axis = robot),
so one compiled call advances a whole batch with a handful of arguments. Each layout is
one :class:`Layout`: an ordered tuple of :class:`Field` (name, width, unit). Offsets,
sizes, the row encoders (:meth:`Layout.pack`) and the info decoding
(:func:`cable_env.simulation.info_from_row`) are derived from it. The module-level
integers (``P_MASS``, ``W_BASE``, …, ``P_SIZE``) are the offsets, generated from the
layouts: numba reads them as compile-time constants.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Field:
    """One named segment of a row: ``width`` floats in ``unit``."""

    name: str
    width: int = 1
    unit: str = ""
    doc: str = ""
    info: str | None = None  # output row only: the info key it is reported under
    kind: type = float  # output row only: how info reports it (float, bool or int)


class Layout:
    """An ordered set of fields; offsets follow from the widths, in declaration order."""

    def __init__(self, prefix: str, fields: Iterable[Field], size_name: str | None = None):
        self.prefix = prefix
        self.fields = tuple(fields)
        self.offsets: dict[str, int] = {}
        at = 0
        for f in self.fields:
            if f.name in self.offsets:
                raise ValueError(f"layout {prefix}: field {f.name!r} declared twice")
            self.offsets[f.name] = at
            at += f.width
        self.size = at
        self.size_name = size_name or f"{prefix}SIZE"

    def __getitem__(self, name: str) -> Field:
        return self.fields[list(self.offsets).index(name)]

    def slice(self, name: str) -> slice:
        first = self.offsets[name]
        return slice(first, first + self[name].width)

    def constants(self) -> dict[str, int]:
        """``PREFIX_NAME`` → offset for every field, and the size."""
        out = {f"{self.prefix}{name.upper()}": at for name, at in self.offsets.items()}
        out[self.size_name] = self.size
        return out

    def pack(self, values: Mapping[str, object] | None = None, **named: object) -> np.ndarray:
        """A row of zeros with the named fields filled; each value must have its width."""
        row = np.zeros(self.size)
        for name, value in {**(values or {}), **named}.items():
            if name not in self.offsets:
                raise KeyError(f"layout {self.prefix}: no field {name!r}")
            part = np.asarray(value, dtype=float).ravel()
            if part.size != self[name].width:
                raise ValueError(
                    f"layout {self.prefix}: field {name!r} has width {self[name].width}, "
                    f"got {part.size} values"
                )
            row[self.slice(name)] = part
        return row


# Plant row: the true (or nominal) plant of one robot. Filled by params.plant_row.
PLANT = Layout(
    "P_",
    (
        Field("mass", 1, "kg"),
        Field("gravity", 1, "m/s²"),
        Field("drag", 1, "kg/m", "½ ρ C_d A"),
        Field("damping", 1, "N·s/m"),
        Field("fext", 3, "N", "constant extra force"),
        Field("tmin", 1, "N"),
        Field("tmax", 1, "N"),
        Field("lag_half", 1, "", "exp(−h / (2 τ_a)); 0 when τ_a = 0"),
        Field("lag_full", 1, "", "exp(−h / τ_a); 0 when τ_a = 0"),
        Field("pulleys", 12, "m", "B_1..B_4"),
    ),
)

# Turbulence filter (TURB_FILTER): per axis (u, v, w) a two-state linear filter driven by
# white noise, discretised exactly over one control step (cable_env.sim.turbulence):
#   x⁺ = Φ x + G n, n ~ N(0, I₂), G = chol(Q_d);  output C x⁺;  stationary start x = S n.
TURB_FILTER_ROW = Layout(
    "TF_",
    (
        Field("phi", 4, "", "Φ11, Φ12, Φ21, Φ22"),
        Field("chol", 3, "state units", "G11, G21, G22: lower Cholesky factor of Q_d"),
        Field("out", 2, "m/s per state unit", "C1, C2"),
        Field("start", 3, "state units", "S11, S21, S22: Cholesky factor of the stationary law"),
    ),
)
MAX_GUSTS = 8

# Wind row: one robot's wind field (see cable_env.sim.wind). Filled by WindSpec.encode.
WIND = Layout(
    "W_",
    (
        Field("base", 1, "m/s", "V_b"),
        Field("heading", 1, "rad", "ψ at t = 0 (direction the wind blows toward)"),
        Field("turn", 1, "rad/s", "dψ/dt"),
        Field("rand_max", 1, "m/s", "V_nmax"),
        Field("rand_amp", 1, "m/s", "V_nmax · R, with R ~ U(−1, 1) drawn at reset"),
        Field("rand_omega", 1, "rad/s", "ω_n"),
        Field("rand_phase", 1, "rad", "φ_n, drawn at reset"),
        Field("ramp_start", 1, "s", "t_r1"),
        Field("ramp_peak", 1, "s", "t_r2"),
        Field("ramp_hold", 1, "s", "t_r3"),
        Field("ramp_amp", 1, "m/s", "V_rmax"),
        Field("eog_start", 1, "s"),
        Field("eog_period", 1, "s", "T"),
        Field("eog_amp", 1, "m/s", "V_gust"),
        Field("turb_sigma", 3, "m/s", "(u, v, w)"),
        Field("turb_kind", 1, "", "TURB_*: how the turbulence nodes are produced"),
        Field("turb_filter", 3 * TURB_FILTER_ROW.size, "", "per axis a TF_* row, axis-major"),
        Field("ngust", 1, "", "number of gusts used"),
        Field("cos_heading", 1, "", "cos ψ_0"),
        Field("sin_heading", 1, "", "sin ψ_0"),
        Field("rand_dc", 1, "", "cos(ω_n h / 2): half a substep's turn of the random term"),
        Field("rand_ds", 1, "", "sin(ω_n h / 2)"),
        Field("gust", 3 * MAX_GUSTS, "s, s, m/s", "MAX_GUSTS × (start, period, amplitude)"),
    ),
)

TURB_NONE = 0
TURB_FILTER = 1  # Dryden: the TF_* filters, fed with the N_TURB standard normals
TURB_SERIES = 2  # Kaimal: the N_TURB columns hold the precomputed node values (u, v, w)

TRAJ_SIZE = 28  # trajectory parameters (cable_env.sim.trajectories)

# Episode row: what else a robot's current scenario fixes.
EPISODE = Layout(
    "E_",
    (
        Field("steps", 1, "", "episode length in control steps (truncation)"),
        Field("pos_std", 1, "m"),
        Field("vel_std", 1, "m/s"),
        Field("ten_std", 1, "N"),
        Field("delay", 1, "control steps", "sensor delay k: measurements arrive k steps late"),
        Field("traj_kind", 1, "", "trajectory code (cable_env.sim.trajectories)"),
        Field("traj", TRAJ_SIZE, "", "trajectory parameters"),
    ),
)

# Sensor delay: a measurement (position 3, velocity 3, tensions 4) is kept this many
# control steps; [sensor] delay_steps may be at most MAX_DELAY_STEPS.
MAX_DELAY_STEPS = 15
MEAS_SIZE = 19  # q, q̇, T measured; q_d, q̇_d, q̈_d of the same step

# State row: what the simulation integrates and remembers between steps.
STATE = Layout(
    "S_",
    (
        Field("q", 3, "m"),
        Field("qd", 3, "m/s"),
        Field("t", 4, "N", "applied tensions"),
        Field("turb", 3, "m/s", "turbulence (u, v, w) at the current control step"),
        Field("prev_cmd", 4, "N", "tension command of the previous step"),
        Field("qmeas", 3, "m", "last measured position (the wrench-mode allocator's)"),
        Field("turb_x", 6, "", "turbulence filter state (2 per axis) at the current step"),
        Field(
            "meas_hist",
            (MAX_DELAY_STEPS + 1) * MEAS_SIZE,
            "m, m/s, N",
            "ring of the last MAX_DELAY_STEPS + 1 observations (measured q, q̇, T and the "
            "reference q_d, q̇_d, q̈_d of their step), slot = step mod size",
        ),
    ),
)

# Lane block: robots are integrated LANES at a time in structure-of-arrays form, so the
# compiler vectorises the RK4 across robots. Row r of a block holds one quantity for
# every lane: element r * LANES + lane of a flat scratch array.
LANES = 32
# State block (integrated; two of them alternate as RK4 input and output).
LANE_STATE = Layout(
    "A_",
    (Field("q", 3, "m"), Field("qd", 3, "m/s"), Field("t", 4, "N", "at the substep start")),
    size_name="A_STATE",
)
# Input block (constant over the control step); the wind samples, 3 (2 substeps + 1)
# rows sample-major, fill the rest of the block.
LANE_INPUT = Layout(
    "A_",
    (
        Field("cmd", 4, "N", "held tension command"),
        Field("pulleys", 12, "m"),
        Field("drag", 1, "kg/m"),
        Field("inv_mass", 1, "1/kg"),
        Field("gravity", 1, "m/s²"),
        Field("damping", 1, "N·s/m"),
        Field("fext", 3, "N"),
        Field("lag_half", 1, ""),
        Field("lag_full", 1, ""),
    ),
    size_name="A_WIND",
)

# Counters (stored as floats).
COUNTERS = Layout(
    "I_",
    (
        Field("step", 1, "", "control steps taken in this episode"),
        Field("row", 1, "", "next row of the noise buffer"),
        Field("active", 1, "", "0: skip this robot in the next step (it was just reset)"),
    ),
)

# Shared row: the physics settings (K_*), then the nominal plant row (P_*).
SETTINGS = Layout(
    "K_",
    (
        Field("dt", 1, "s"),
        Field("substeps", 1, ""),
        Field("mode", 1, "", "MODE_TENSION or MODE_WRENCH"),
        Field("wrench_scale", 1, "N", "per unit of the wrench action, per axis"),
    ),
)
SHARED = Layout("SHARED_", (Field("settings", SETTINGS.size), Field("nominal", PLANT.size)))

# Scratch of the wrench allocator and of the next turbulence node.
WORK = Layout(
    "WORK_",
    (
        Field("alloc", 40, "", "scratch floats of one allocation (cable_env.sim.allocation)"),
        Field("turb", 3, "m/s", "turbulence at the next control step"),
        Field("turb_x", 6, "", "turbulence filter state at the next control step"),
    ),
)

# A robot's float data is one row of the simulation's ``rows`` array: these segments.
ROW = Layout(
    "R_",
    (
        Field("state", STATE.size),
        Field("plant", PLANT.size),
        Field("wind", WIND.size),
        Field("episode", EPISODE.size),
        Field("work", WORK.size),
        Field("count", COUNTERS.size),
        Field("shared", SHARED.size, "", "the same for all robots"),
    ),
)

MODE_TENSION = 0
MODE_WRENCH = 1

# Noise buffer columns (standard normal draws). Each row belongs to one control-step node
# (row 0 of the block drawn at reset to node 0, the reset itself): TURB_FILTER reads the
# turb columns as standard normals (at node 0 they draw the stationary start),
# TURB_SERIES reads the turbulence (u, v, w) at that node itself, m/s.
NOISE = Layout(
    "N_",
    (
        Field("turb", 6, "", "turbulence draws"),
        Field("pos", 3, "", "position noise"),
        Field("vel", 3, "", "velocity noise"),
        Field("ten", 4, "", "tension noise"),
    ),
)

# Output row of one step, float64: what the physics reports, read by the task layer
# (observation, reward, termination) and decoded into the info dict.
OUTPUT = Layout(
    "O_",
    (
        Field("q", 3, "m", "position", info="q"),
        Field("qd", 3, "m/s", "velocity", info="qd"),
        Field("qref", 3, "m", "reference position", info="q_ref"),
        Field("qdref", 3, "m/s", "reference velocity", info="qd_ref"),
        Field("t", 4, "N", "applied tensions", info="tensions"),
        Field("tcmd", 4, "N", "tension command", info="tensions_cmd"),
        Field("windv", 3, "m/s", "wind velocity", info="wind_velocity"),
        Field("windf", 3, "N", "wind force on the payload", info="wind_force"),
        Field("windspeed", 1, "m/s", "V(t) along the heading", info="wind_speed"),
        Field("feasible", 1, "", "margin ≥ 0 (physics only)", info="feasible", kind=bool),
        Field("error", 1, "m", "‖q_d − q‖", info="error_m"),
        Field("wrench_err", 1, "N", "allocation residual", info="wrench_error"),
        Field("time", 1, "s", info="t"),
        Field("margin", 1, "N", "capacity margin of the reference's force", "reference_margin_n"),
        Field("saturated", 1, "", "the request was clipped", info="saturated", kind=bool),
        Field("failure", 1, "", "FAIL_* code", info="failure", kind=int),
        Field("qddref", 3, "m/s²", "reference acceleration"),
        Field("qmeas", 3, "m", "measured position"),
        Field("qdmeas", 3, "m/s", "measured velocity"),
        Field("tmeas", 4, "N", "measured applied tensions"),
        Field("refmeas", 9, "m, m/s, m/s²", "q_d, q̇_d, q̈_d of the measurement's step"),
        Field("cmd_change", 1, "N", "Σ_k |T_cmd,k − T_cmd,k(previous step)|"),
        Field("reward", 1, "", "written by the task layer"),
        Field("terminated", 1, "", "written by the task layer"),
        Field("truncated", 1, "", "written by the task layer"),
    ),
)

FAIL_NONE = 0
FAIL_FRAME = 1  # left the frame (x, y outside the pulley rectangle, or z above the pulleys)
FAIL_GROUND = 2  # z <= 0
FAIL_ERROR = 3  # tracking error beyond TaskParams.max_error (the task layer's test)
FAIL_NONFINITE = 4  # NaN or inf in the state

for _layout in (
    PLANT,
    TURB_FILTER_ROW,
    WIND,
    EPISODE,
    STATE,
    LANE_STATE,
    LANE_INPUT,
    COUNTERS,
    SETTINGS,
    SHARED,
    WORK,
    ROW,
    NOISE,
    OUTPUT,
):
    globals().update(_layout.constants())
del _layout
ALLOC_WORK = WORK["alloc"].width
N_TURB_SIZE = NOISE["turb"].width
