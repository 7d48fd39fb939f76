"""A batch of N robots: the arrays, the random draws, and calls into the compiled kernel.

Both :class:`~cable_env.env.CableRobotEnv` (N = 1) and
:class:`~cable_env.vector_env.CableRobotVectorEnv` are thin adapters over this class, so
one robot of a vector env and a single env seeded alike produce identical numbers.

Randomness: robot i draws everything from its own generator ``rngs[i]`` (the single
env's ``np_random``), in a fixed order at reset (scenario choice, the random wind
component's R and φ_n, a Kaimal episode's whole turbulence series, a block of noise).
Dryden turbulence normals and sensor noise for the next ``noise_chunk`` control steps are
drawn as one block per robot and refilled when used up, which keeps the Python work per
step independent of N; the block's row 0 at reset draws the stationary turbulence start.
A Kaimal robot's block carries its series' node values instead of turbulence normals.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cable_env.scenarios import DEFAULT_SCENARIO, ScenarioError, ScenarioLike, resolve_scenario
from cable_env.scenarios import Scenario as _Scenario
from cable_env.sim import layout as L
from cable_env.sim.allocation import PARALLEL_MIN_BATCH
from cable_env.sim.dynamics import lane_block_size
from cable_env.sim.params import PlantParams, plant_row
from cable_env.sim.turbulence import kaimal_amplitudes, kaimal_series
from cable_env.task.reward import TaskParams
from cable_env.task.step import reset, step_parallel, step_serial

__all__ = ["ACTION_MODES", "EncodedScenario", "ScenarioPool", "Simulation", "real_actions"]

ACTION_MODES = ("tension", "wrench")
NOISE_CHUNK = 100  # control steps of noise drawn at once per robot


@dataclass(frozen=True)
class EncodedScenario:
    """A concrete scenario flattened into kernel rows (computed once per scenario)."""

    scenario: _Scenario
    plant: np.ndarray
    wind: np.ndarray
    episode: np.ndarray
    sigma: np.ndarray  # stationary turbulence std (u, v, w), m/s
    q0: np.ndarray
    qd0: np.ndarray
    # Kaimal: Fourier amplitudes of the episode's turbulence synthesis (3, M/2 + 1), or None.
    spectrum: np.ndarray | None = None

    @property
    def turbulent(self) -> bool:
        return bool(self.sigma.any())

    @property
    def noisy(self) -> bool:
        return self.scenario.sensor.noisy


@functools.lru_cache(maxsize=512)
def encode_scenario(scenario: _Scenario) -> EncodedScenario:
    p = scenario.plant
    episode = np.zeros(L.E_SIZE)
    episode[L.E_STEPS] = scenario.steps
    episode[L.E_POS_STD] = scenario.sensor.position_std
    episode[L.E_VEL_STD] = scenario.sensor.velocity_std
    episode[L.E_TEN_STD] = scenario.sensor.tension_std
    episode[L.E_DELAY] = scenario.sensor.delay_steps
    kind, traj = scenario.trajectory.encode()
    episode[L.E_TRAJ_KIND] = kind
    episode[L.E_TRAJ :] = traj
    q0, qd0 = scenario.initial_state()
    wind = scenario.wind.encode(p.dt, p.substeps)
    spectrum = None
    if wind[L.W_TURB_KIND] == L.TURB_SERIES:  # nodes 0 … steps of the episode
        spectrum = kaimal_amplitudes(
            wind[L.W_TURB_SIGMA : L.W_TURB_SIGMA + 3],
            scenario.wind.turbulence_time_constants(),
            p.dt,
            scenario.steps + 1,
        )
    return EncodedScenario(
        scenario=scenario,
        plant=plant_row(p),
        wind=wind,
        episode=episode,
        sigma=wind[L.W_TURB_SIGMA : L.W_TURB_SIGMA + 3].copy(),
        q0=q0,
        qd0=qd0,
        spectrum=spectrum,
    )


class ScenarioPool:
    """What an environment draws its episodes from: one scenario, a generator, or several.

    With several entries each reset picks one uniformly with the robot's generator; a
    generator entry is then sampled with the same generator. With ``per_robot`` (a list
    of one entry per robot) robot i always runs entry i: the pick draws nothing, so robot
    i's episode is the one a single-scenario env of entry i gives with the same seed.
    """

    def __init__(
        self,
        spec: str | Path | ScenarioLike | Sequence[str | Path | ScenarioLike] | None,
        per_robot: bool = False,
    ):
        if spec is None:  # not given (as in ``reset(options={"scenario": None})``)
            spec = DEFAULT_SCENARIO
        if isinstance(spec, (str, Path, _Scenario)) or hasattr(spec, "sample"):
            entries = [resolve_scenario(spec)]
        elif not isinstance(spec, Sequence):
            raise ScenarioError(
                "scenario: expected a name, a .toml path, a Scenario or a list of these, "
                f"got {type(spec).__name__} {spec!r}"
            )
        else:
            entries = [resolve_scenario(s) for s in spec]
        if not entries:
            raise ValueError("scenario: an empty list of scenarios")
        first = entries[0]
        for other in entries[1:]:
            if other.nominal != first.nominal:
                raise ValueError(
                    f"scenario: {other.name!r} and {first.name!r} tell controllers different "
                    "nominal plants; they cannot share one environment"
                )
            if (other.plant.dt, other.plant.substeps) != (first.plant.dt, first.plant.substeps):
                raise ValueError(
                    f"scenario: {other.name!r} and {first.name!r} use different control steps"
                )
        self.entries = entries
        self.per_robot = bool(per_robot)
        self.nominal: PlantParams = first.nominal
        self.dt = first.plant.dt
        self.substeps = first.plant.substeps

    @property
    def names(self) -> list[str]:
        return [e.name for e in self.entries]

    @property
    def needs_noise(self) -> bool:
        """Whether any episode may draw turbulence or sensor noise (generators may)."""
        return any(
            not isinstance(e, _Scenario) or e.turbulent or e.sensor.noisy for e in self.entries
        )

    def check_robots(self, num_robots: int) -> None:
        """Raise unless a per-robot pool has exactly one entry per robot."""
        if self.per_robot and len(self.entries) != num_robots:
            raise ValueError(
                f"per_robot_scenarios: expected a list of {num_robots} scenarios (one per "
                f"robot), got {len(self.entries)}"
            )

    def entry(self, robot: int) -> ScenarioLike:
        """Robot ``robot``'s entry: its own in a per-robot pool, else the first (what a
        robot's plant and frame are taken from before it draws)."""
        return self.entries[robot] if self.per_robot else self.entries[0]

    def draw(self, rng: np.random.Generator, robot: int = 0) -> _Scenario:
        """The concrete scenario of robot ``robot``'s next episode, drawn with ``rng``."""
        if self.per_robot or len(self.entries) == 1:
            entry = self.entry(robot)
        else:
            entry = self.entries[int(rng.integers(len(self.entries)))]
        return entry.sample(rng)


def real_actions(action: object) -> np.ndarray:
    """``action`` as float64, refused unless it holds real numbers.

    A complex action would lose its imaginary part with only a warning, and an object
    array (``None`` entries) would become NaN: both are refused naming what they hold.
    Size is not checked here: a huge finite action is clipped by the step like any
    action beyond [−1, 1].

    Raises:
        ValueError: complex, object, string or other non-numeric entries.
    """
    a = np.asarray(action)
    if a.dtype.kind not in "fiub":
        if a.dtype.kind == "c":
            what = f"complex numbers ({a.dtype})"
        elif a.dtype.kind == "O":
            kinds = sorted({type(v).__name__ for v in a.ravel().tolist()})
            what = f"Python objects ({', '.join(kinds)})"
        else:
            what = f"{a.dtype} entries"
        raise ValueError(f"action holds {what}; actions must be real numbers")
    return a.astype(np.float64, copy=False)


class Simulation:
    """State, parameters and compiled stepping of ``num_robots`` robots."""

    def __init__(
        self,
        num_robots: int,
        pool: ScenarioPool,
        action_mode: str = "tension",
        task: TaskParams | None = None,
        noise_chunk: int = NOISE_CHUNK,
    ) -> None:
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}")
        if not isinstance(num_robots, (int, np.integer)) or num_robots < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_robots!r}")
        n = int(num_robots)
        self.n = n
        self.action_mode = action_mode
        self.action_dim = 4 if action_mode == "tension" else 3
        self.task = task if task is not None else TaskParams()
        self.rows = np.zeros((n, L.R_SIZE))
        self._make_views()
        self.ints[:, L.I_ACTIVE] = 1
        self.noise_chunk = noise_chunk
        self.noise = np.zeros((n, 1, L.N_SIZE))
        self.rngs: list[np.random.Generator | None] = [None] * n
        self.encoded: list[EncodedScenario | None] = [None] * n
        # Kaimal robots: the episode's turbulence at every node, (steps + 1, 3) m/s.
        self.turbulence_series: list[np.ndarray | None] = [None] * n
        self._step = step_parallel if n >= PARALLEL_MIN_BATCH else step_serial
        self.set_pool(pool)

    _VIEWS = ("state", "plant", "wind", "episode", "ints", "shared")

    def _make_views(self) -> None:
        """Named views of the segments of ``rows`` (the kernel sees only ``rows``)."""
        r = self.rows
        self.state = r[:, L.R_STATE : L.R_PLANT]
        self.plant = r[:, L.R_PLANT : L.R_WIND]
        self.wind = r[:, L.R_WIND : L.R_EPISODE]
        self.episode = r[:, L.R_EPISODE : L.R_WORK]
        self.ints = r[:, L.R_COUNT : L.R_SHARED]  # counters, stored as floats
        self.shared = r[:, L.R_SHARED :]

    def __getstate__(self) -> dict:
        # Views would unpickle as copies detached from ``rows``: rebuild them instead.
        return {k: v for k, v in self.__dict__.items() if k not in self._VIEWS}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._make_views()

    # ----------------------------------------------------------------------- settings
    def set_pool(self, pool: ScenarioPool) -> None:
        pool.check_robots(self.n)
        self.pool = pool
        self.nominal = pool.nominal
        settings = L.SETTINGS.pack(
            dt=pool.dt,
            substeps=pool.substeps,
            mode=L.MODE_TENSION if self.action_mode == "tension" else L.MODE_WRENCH,
            wrench_scale=self.task.wrench_scale,
        )
        self.shared[:] = L.SHARED.pack(settings=settings, nominal=plant_row(pool.nominal))
        self.task_row = self.task.row()
        n_blocks = -(-self.n // L.LANES)
        self.blocks = np.zeros((n_blocks, lane_block_size(pool.substeps)))
        # Noise blocks only for pools that draw noise; otherwise one row of zeros that the
        # kernel reads forever (a deterministic pool then costs no memory for noise).
        self.noisy = pool.needs_noise
        chunk = self.noise_chunk if self.noisy else 1
        if self.noise.shape[1] != chunk:
            self.noise = np.zeros((self.n, chunk, L.N_SIZE))

    @property
    def dt(self) -> float:
        return float(self.shared[0, L.K_DT])

    # -------------------------------------------------------------------------- reset
    def _refill(self, i: int, node: int) -> None:
        """Fill robot ``i``'s noise block; its row 0 belongs to control-step node ``node``."""
        enc, rng, buf = self.encoded[i], self.rngs[i], self.noise[i]
        chunk = buf.shape[0]
        series = self.turbulence_series[i]
        if series is not None:  # past the episode's end (no autoreset) it repeats
            buf[:, L.N_TURB : L.N_TURB + 3] = series[(node + np.arange(chunk)) % len(series)]
        elif enc.turbulent:
            buf[:, L.N_TURB : L.N_TURB + L.N_TURB_SIZE] = rng.standard_normal(
                (chunk, L.N_TURB_SIZE)
            )
        if enc.noisy:
            buf[:, L.N_POS :] = rng.standard_normal((chunk, L.N_SIZE - L.N_POS))
        self.ints[i, L.I_ROW] = 0

    def reset_robots(
        self,
        idx: np.ndarray,
        obs: np.ndarray,
        out: np.ndarray,
        q0: np.ndarray | None = None,
        qd0: np.ndarray | None = None,
    ) -> None:
        """Start new episodes for robots ``idx``, writing their observation and info rows.

        ``q0`` and ``qd0`` are (len(idx), 3) overrides of the scenario's start, or None.
        """
        for j, i in enumerate(idx):
            rng = self.rngs[i]
            enc = encode_scenario(self.pool.draw(rng, int(i)))
            self.encoded[i] = enc
            self.plant[i] = enc.plant
            self.wind[i] = enc.wind
            self.episode[i] = enc.episode
            r, phase = rng.uniform(-1.0, 1.0), rng.uniform(0.0, 2.0 * math.pi)
            self.wind[i, L.W_RAND_AMP] = enc.wind[L.W_RAND_MAX] * r
            self.wind[i, L.W_RAND_PHASE] = phase
            s = self.state[i]
            s[:] = 0.0
            # Kaimal: the whole episode's turbulence now; Dryden draws with the noise
            # block, whose row 0 gives the stationary start (kernel.reset_one).
            self.turbulence_series[i] = (
                None
                if enc.spectrum is None
                else kaimal_series(enc.spectrum, enc.scenario.steps + 1, rng)
            )
            s[L.S_Q : L.S_Q + 3] = enc.q0 if q0 is None else q0[j]
            s[L.S_QD : L.S_QD + 3] = enc.qd0 if qd0 is None else qd0[j]
            self.noise[i] = 0.0
            self._refill(i, 0)
        reset(np.asarray(idx, dtype=np.int64), self.rows, self.noise, obs, out)

    # --------------------------------------------------------------------------- step
    def step(self, action: np.ndarray, obs: np.ndarray, out: np.ndarray) -> None:
        """Advance every active robot one control step (``action`` is (N, action_dim))."""
        need = self._step(self.rows, self.noise, action, obs, out, self.blocks, self.task_row)
        if need < 0:
            raise ValueError("action contains NaN or inf; actions must be finite")
        if need and self.noisy:
            for i in np.flatnonzero(self.ints[:, L.I_ROW] >= self.noise.shape[1]):
                self._refill(i, int(self.ints[i, L.I_STEP]) + 1)

    def check_start(
        self,
        q0: np.ndarray,
        name: str,
        idx: np.ndarray | None = None,
        pool: ScenarioPool | None = None,
    ) -> None:
        """Raise if any start position lies outside the frame or is not finite.

        ``q0`` holds one row per robot of ``idx`` (default: robot 0), each checked
        against the frame of the entry that robot runs in ``pool`` (default: the
        current one).
        """
        pool = self.pool if pool is None else pool
        robots = np.zeros(len(q0), dtype=np.int64) if idx is None else np.asarray(idx)
        plants = [pool.entry(int(i)).plant for i in robots]
        hi = np.array([[p.frame_length, p.frame_width, p.pulley_height] for p in plants])
        bad = ~np.isfinite(q0).all(axis=-1) | ((q0 <= 0) | (q0 >= hi)).any(axis=-1)
        if bad.any():
            raise ValueError(
                f"options[{name!r}] = {q0[bad][0].tolist()} is outside the frame "
                f"(0, {hi[bad][0].tolist()}) m"
            )


# The info dict, derived from the output row's declaration: every field with an info key.
_INFO = [(f.info, L.OUTPUT.slice(f.name), f.kind) for f in L.OUTPUT.fields if f.info]
INFO_KEYS = tuple(key for key, _, _ in _INFO)
_ARRAYS = tuple((key, cols) for key, cols, kind in _INFO if cols.stop - cols.start > 1)
_SCALARS = tuple(
    (key, cols.start, kind) for key, cols, kind in _INFO if cols.stop - cols.start == 1
)
_SCALAR_COLUMNS = np.array([c for _, c, _ in _SCALARS])


def _compile_info_from_row():
    """Generate :func:`info_from_row` from the declaration, spelled out with literal
    columns: it runs at every step of the single env, where a loop over the fields would
    cost a third of the step."""
    cols = [c for _, c, _ in _SCALARS]
    contiguous = cols == list(range(cols[0], cols[0] + len(cols)))
    pick = f"o[{cols[0]}:{cols[-1] + 1}]" if contiguous else "o[_SCALAR_COLUMNS]"
    names = [f"s{j}" for j in range(len(_SCALARS))]
    cast = {bool: "{} > 0.5", int: "int({})", float: "{}"}
    body = [f"    {', '.join(names)}, = {pick}.tolist()", "    return {"]
    body += [f"        {key!r}: o[{c.start}:{c.stop}]," for key, c in _ARRAYS]
    body += [
        f"        {key!r}: {cast[kind].format(name)},"
        for (key, _, kind), name in zip(_SCALARS, names, strict=True)
    ]
    source = "def info_from_row(o):\n" + "\n".join(body) + "\n    }\n"
    scope = {"_SCALAR_COLUMNS": _SCALAR_COLUMNS}
    exec(compile(source, f"<info_from_row of {__name__}>", "exec"), scope)
    fn = scope["info_from_row"]
    fn.__doc__ = "The info dict of one robot: views into its fresh output row ``o``, and scalars."
    fn.__module__ = __name__
    return fn


info_from_row = _compile_info_from_row()


def info_from_rows(o: np.ndarray) -> dict:
    """The batched info dict of an output array: arrays with a leading robot axis."""
    info = {key: o[:, cols] for key, cols in _ARRAYS}
    for key, c, kind in _SCALARS:
        col = o[:, c]
        info[key] = col > 0.5 if kind is bool else (col.astype(np.int64) if kind is int else col)
    return info
