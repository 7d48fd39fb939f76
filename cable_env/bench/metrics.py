"""Per-episode metrics of a tracking run and their aggregation over seeds (§9).

Every function takes time series with the step axis first. The position error is
e_k = q_ref,k − q_k at the end of control step k (k = 1 … K, t_k = k dt).

An episode that fails (terminates early) is scored over the scenario's whole length:
its last position and velocity errors are held for the steps it did not live, so failing
early costs more than failing late and never less than tracking badly to the end. The
tension, feasibility and energy metrics cover the steps actually taken.

A numerical blow-up is scored the same way, where it arises: :func:`finite_trace`
replaces every non-finite sample by the last finite one and marks the episode failed, so
the metrics of an exploded episode are finite and it counts as a failure. An episode
that blows up at its first step has no finite error of its own: it is held at the
failure bound (``error_bound``, the 2 m at which the env terminates; the env's
``info["error_m"]`` reports a non-finite state as that bound too), never at the error at
reset, which is 0 for a start on the reference and would score the blow-up as perfect
tracking.

Feasibility is split in two, because they answer different questions:

- ``infeasible_fraction`` is physics: the share of steps whose *reference* wrench (the
  payload exactly on the reference, in the true wind) lies outside what the cables can
  produce, i.e. its capacity margin (``info["reference_margin_n"]``, the audit's margin)
  is negative. It is the same for every policy on the same seed.
- ``clipped_fraction`` is the controller's own demand: the share of steps where what it
  asked for was clipped to the cable bounds: by the environment (``info["saturated"]``)
  or, for a policy that allocates a force itself, by its own allocator (its
  ``last_feasible`` is False; :mod:`cable_env.bench.evaluation` records the union). A
  policy without an allocator is measured by the environment's flag alone, never read
  as 0 for lack of an attribute.

Track headlines (§9): reaching uses the settling time (the reach time: first entry into
the 5 cm band after which ‖e‖ stays in it) and ``rmse_after_reach_m``; survival uses
``failure_rate``, ``max_error_m`` (the max excursion), ``time_beyond_10cm_s`` and
``recovery_time_s`` (defined at :func:`recovery_time`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from cable_env.task.reward import TaskParams

__all__ = [
    "HF_CUTOFF_HZ",
    "METRICS",
    "RECOVERY_BAND_M",
    "REPORTS",
    "SETTLING_BAND_M",
    "Episode",
    "EpisodeTrace",
    "Metric",
    "Range",
    "aggregate",
    "check_finite",
    "episode_metrics",
    "finite_trace",
    "recovery_time",
    "rmse_after_reach",
    "settling_time",
]

SETTLING_BAND_M = 0.05  # settled (reached) once ‖e‖ stays within 5 cm to the end
RECOVERY_BAND_M = 0.10  # survival: beyond 10 cm counts as lost, back within as recovered
HF_CUTOFF_HZ = 5.0  # tension power above this counts as chattering
SATURATION_TOL_N = 1e-6
DEFAULT_ERROR_BOUND = TaskParams().max_error  # m, the env's failure bound


@dataclass(frozen=True, eq=False)  # arrays: compared by identity
class EpisodeTrace:
    """Time series of one episode, steps first (K steps lived)."""

    dt: float  # s
    error: np.ndarray  # (K, 3) q_ref − q, m
    velocity_error: np.ndarray  # (K, 3) q̇_ref − q̇, m/s
    tensions: np.ndarray  # (K, 4) applied, N
    tensions_cmd: np.ndarray  # (K, 4) commanded, N
    previous_cmd: np.ndarray  # (4,) command in force before the first step, N
    length_rates: np.ndarray  # (K, 4) L̇ = J q̇, m/s
    reference_margin: np.ndarray  # (≥ K,) capacity margin of the reference wrench, N
    saturated: np.ndarray  # (K,) bool, the controller's command was clipped
    rewards: np.ndarray  # (K,)
    failed: bool
    tension_min: float  # the plant's bounds, N
    tension_max: float  # N
    total_steps: int = 0  # the scenario's length in steps (0: the steps taken)
    initial_error: np.ndarray | None = None  # (3,) error at reset, m (its direction is
    # held, at the failure bound, if step 1 blew up)
    error_bound: float = DEFAULT_ERROR_BOUND  # m, the error at which the env terminates


def settling_time(err_norm: np.ndarray, dt: float, band: float = SETTLING_BAND_M) -> float:
    """Earliest t_k after which ‖e‖ ≤ band for every later step; t_K if it never settles."""
    outside = np.flatnonzero(err_norm > band)
    if outside.size == 0:
        return 0.0
    return float((outside[-1] + 1) * dt)


def rmse_after_reach(err_norm: np.ndarray, band: float = SETTLING_BAND_M) -> float:
    """RMS of ‖e‖ over the steps after the last one outside ``band``.

    An episode whose last step is outside the band never reached: it is censored at
    max(whole-episode RMS, ``band``). Every step after a reach is within the band, so a
    reaching episode scores at most ``band``: not reaching is never scored better than
    reaching late.
    """
    outside = np.flatnonzero(err_norm > band)
    after = err_norm[outside[-1] + 1 :] if outside.size else err_norm
    if after.size == 0:
        return max(float(np.sqrt(np.mean(err_norm**2))), band)
    return float(np.sqrt(np.mean(after**2)))


def recovery_time(
    err_norm: np.ndarray,
    margin: np.ndarray,
    dt: float,
    band: float = RECOVERY_BAND_M,
    failed_at: float | None = None,
) -> float:
    """Time from the end of the last negative-margin stretch until ‖e‖ ≤ band for good.

    With t_k = k dt: t_clear is t_j of the last step j whose reference margin is < 0 (0 if
    none), t_back is t_k of the last step k with ‖e‖ > band (0 if none). The recovery
    time is max(0, t_back − t_clear): 0 when the error is back within the band by the
    time the wind becomes holdable again (or never left it), and censored at the end of
    the episode, t_K − t_clear, when the error never comes back.

    A failed episode (``failed_at``: the time its failing step started, s) never
    recovered, whatever its held error and margin say: it is censored at t_K − t_clear,
    or t_K − ``failed_at`` when the margin does not clear before the end (a held env
    margin, negative at the failure), so it is never 0.
    """
    negative = np.flatnonzero(~(np.asarray(margin) >= 0.0))  # NaN counts as infeasible
    t_clear = float((negative[-1] + 1) * dt) if negative.size else 0.0
    if failed_at is not None:
        t_end = len(err_norm) * dt
        return t_end - (t_clear if t_clear < t_end else min(failed_at, t_end - dt))
    return max(0.0, settling_time(err_norm, dt, band) - t_clear)


def high_frequency_fraction(signal: np.ndarray, dt: float, cutoff: float = HF_CUTOFF_HZ) -> float:
    """Share of the power of ``signal`` (K, channels), mean removed, above ``cutoff`` Hz."""
    if len(signal) < 4:
        return 0.0
    x = signal - signal.mean(axis=0)
    power = np.abs(np.fft.rfft(x, axis=0)) ** 2
    freqs = np.fft.rfftfreq(len(x), dt)
    total = power[1:].sum()
    if total <= 0:
        return 0.0
    return float(power[freqs > cutoff].sum() / total)


def _held(x: np.ndarray, length: int) -> np.ndarray:
    """``x`` extended to ``length`` steps by repeating its last row."""
    if length <= len(x):
        return x
    return np.concatenate([x, np.repeat(x[-1:], length - len(x), axis=0)])


def _forward_filled(x: np.ndarray, first: np.ndarray) -> tuple[np.ndarray, bool]:
    """``x`` with each non-finite row replaced by the last finite one (``first`` before any).

    Returns the filled array and whether anything was replaced.
    """
    x = np.asarray(x, dtype=float)
    bad = ~np.isfinite(x.reshape(len(x), -1)).all(axis=1)
    if not bad.any():
        return x, False
    good = np.where(~bad, np.arange(len(x)), -1)
    last_good = np.maximum.accumulate(good)  # index of the last finite row so far, −1 if none
    padded = np.concatenate([np.asarray(first, dtype=float).reshape(1, *x.shape[1:]), x])
    return padded[last_good + 1], True


def _at_least(error: np.ndarray, bound: float) -> np.ndarray:
    """``error`` lengthened to norm ``bound`` if shorter (along (1, 1, 1) if it is 0)."""
    norm = float(np.linalg.norm(error))
    if norm >= bound:
        return error
    if norm == 0.0:
        return np.full(3, bound / math.sqrt(3.0))
    return error * (bound / norm)


def finite_trace(tr: EpisodeTrace) -> EpisodeTrace:
    """``tr`` with every non-finite sample replaced by the last finite one.

    A blown-up episode (the state or the tensions went to inf or NaN) is marked failed:
    from the blow-up on it holds its last finite error, as a failed episode does. Before
    the first finite sample the failure bound (``error_bound``, along the error at reset,
    ``initial_error``, or along (1, 1, 1) when that is 0), zero velocity error, zero
    cable rates and the command in force before the first step are held.

    Raises:
        ValueError: a blow-up at the first step of a trace without ``initial_error``.
    """
    first_error = tr.initial_error
    if first_error is None:
        if len(tr.error) and not np.isfinite(tr.error[0]).all():
            raise ValueError("the first step is not finite and the trace has no initial_error")
        first_error = np.zeros(3)
    else:
        first_error = _at_least(np.asarray(first_error, dtype=float), tr.error_bound)
    fields = {
        "error": first_error,
        "velocity_error": np.zeros(3),
        "tensions": tr.previous_cmd,
        "tensions_cmd": tr.previous_cmd,
        "length_rates": np.zeros(4),
        "rewards": np.zeros(1),
    }
    changed, blew_up = {}, False
    for name, first in fields.items():
        value, replaced = _forward_filled(getattr(tr, name), first)
        if replaced:
            changed[name] = value.reshape(getattr(tr, name).shape)
            blew_up = True
    if not blew_up:
        return tr
    return replace(tr, failed=True, **changed)


@dataclass(frozen=True, eq=False)  # arrays: compared by identity
class Episode:
    """What the metrics of one episode are computed from (built by :func:`episode_metrics`).

    ``error``, ``velocity_error`` and ``margin`` cover the scored steps (a failed
    episode's last values held to the scenario's end); ``trace`` is the finite trace of
    the steps lived.
    """

    trace: EpisodeTrace
    lived: int  # steps lived
    error: np.ndarray  # (scored, 3) m
    velocity_error: np.ndarray  # (scored, 3) m/s
    margin: np.ndarray  # (scored,) reference capacity margin, N
    t: np.ndarray  # (scored,) t_k = k dt, s
    norm: np.ndarray  # (scored,) ‖e‖, m
    cmd: np.ndarray  # (lived + 1, 4) commands, the one in force before step 1 first, N
    at_bound: np.ndarray  # (lived, 4) bool, a command at a cable bound

    @property
    def dt(self) -> float:
        return self.trace.dt

    @property
    def duration(self) -> float:  # s lived
        return self.lived * self.trace.dt


REPORTS = ("console", "markdown", "csv")  # the views a metric can ask to appear in


@dataclass(frozen=True)
class Range:
    """The values a metric can take; a results file (``--merge``) is checked against it."""

    low: float = 0.0
    high: float = math.inf
    low_open: bool = False  # ``low`` itself excluded

    def contains(self, x: float) -> bool:
        return (x > self.low if self.low_open else x >= self.low) and x <= self.high

    def __str__(self) -> str:
        if self.high < math.inf:
            return f"in [{self.low:g}, {self.high:g}]"
        if self.low == -math.inf:
            return "finite"
        return f"{'>' if self.low_open else '≥'} {self.low:g}"


NON_NEGATIVE = Range()
# A ratio to msmc is taken of it (a geometric mean of logs): 0 is no episode's value.
POSITIVE = Range(low_open=True)
FRACTION = Range(0.0, 1.0)
REAL = Range(-math.inf)


@dataclass(frozen=True)
class Metric:
    """One per-episode metric: everything the evaluator and every report know of it.

    Every metric is in the JSON results (``per_scenario`` and ``per_seed``, under
    ``key``); ``reports`` adds it to the console table (a column), the Markdown
    leaderboard (a per-scenario table) and the CSV (a column per scenario). A track's
    headline that summarises a metric names it (:data:`cable_env.bench.scoring.TRACKS`).
    """

    key: str  # the JSON name, with its SI unit as suffix
    unit: str  # SI unit ("1": dimensionless)
    description: str
    compute: Callable[[Episode], float] = field(repr=False)
    label: str = ""  # short name: console column, CSV/Markdown header (default: key)
    title: str = ""  # long name: Markdown section heading (default: label)
    display_unit: str = ""  # unit shown in reports (default: ``unit``)
    scale: float = 1.0  # SI value × scale = the value in ``display_unit``
    fmt: str = ".3f"  # format of a displayed value (Markdown)
    better: str | None = "lower"  # "lower", "higher" or None (a property, not a score)
    reports: frozenset[str] = frozenset()
    valid: Range = NON_NEGATIVE  # the values an episode can have

    def __post_init__(self) -> None:
        if self.better not in ("lower", "higher", None):
            raise ValueError(f"metric {self.key}: better is 'lower', 'higher' or None")
        unknown = set(self.reports) - set(REPORTS)
        if unknown:
            raise ValueError(f"metric {self.key}: unknown report {sorted(unknown)[0]!r}")

    @property
    def shown_unit(self) -> str:
        return self.display_unit or self.unit

    def header(self, long: bool = False) -> str:
        """``label [unit]`` (``title [unit]`` if ``long``); no brackets for a pure number."""
        name = (self.title or self.label or self.key) if long else (self.label or self.key)
        return name if self.shown_unit == "1" else f"{name} [{self.shown_unit}]"

    def shows_in(self, report: str) -> bool:
        return report in self.reports


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2)))


def _recovery(e: Episode) -> float:
    failed_at = (e.lived - 1) * e.dt if e.trace.failed else None
    return recovery_time(e.norm, e.margin, e.dt, failed_at=failed_at)


_CONSOLE_MD_CSV = frozenset(REPORTS)
_CONSOLE = frozenset({"console"})
_CONSOLE_MD = frozenset({"console", "markdown"})
_MM = {"display_unit": "mm", "scale": 1000.0}

# The metrics, in the order of tables and files. Adding one is one entry here.
METRICS: dict[str, Metric] = {
    m.key: m
    for m in (
        Metric("rmse_m", "m", "RMS of ‖q − q_d‖", lambda e: _rms(e.norm),
               label="RMSE", fmt=".1f", reports=_CONSOLE_MD_CSV, valid=POSITIVE, **_MM),
        Metric("rmse_x_m", "m", "RMS of the x error", lambda e: _rms(e.error[:, 0]),
               label="RMSE x", **_MM),
        Metric("rmse_y_m", "m", "RMS of the y error", lambda e: _rms(e.error[:, 1]),
               label="RMSE y", **_MM),
        Metric("rmse_z_m", "m", "RMS of the z error", lambda e: _rms(e.error[:, 2]),
               label="RMSE z", **_MM),
        Metric("max_error_m", "m", "largest ‖q − q_d‖ (the survival track's max excursion)",
               lambda e: float(e.norm.max()),
               label="max err", title="Max error", fmt=".0f", reports=_CONSOLE_MD, **_MM),
        Metric("iae_m_s", "m·s", "∫‖e‖ dt", lambda e: float(e.norm.sum() * e.dt), label="IAE"),
        Metric("itae_m_s2", "m·s²", "∫ t ‖e‖ dt", lambda e: float((e.t * e.norm).sum() * e.dt),
               label="ITAE"),
        Metric("vel_rmse_m_s", "m/s", "RMS of ‖q̇ − q̇_d‖",
               lambda e: float(np.sqrt(np.mean(np.sum(e.velocity_error**2, axis=1)))),
               label="vel RMSE", display_unit="mm/s", scale=1000.0, fmt=".1f",
               reports=_CONSOLE),
        Metric("settling_time_s", "s",
               f"first time after which ‖e‖ ≤ {SETTLING_BAND_M} m to the end (the reach time)",
               lambda e: settling_time(e.norm, e.dt), label="settling time"),
        Metric("rmse_after_reach_m", "m", "RMS of ‖e‖ after the settling time "
               "(whole episode if never)", lambda e: rmse_after_reach(e.norm),
               label="RMSE after reach", **_MM),
        Metric("time_beyond_10cm_s", "s", f"time with ‖e‖ > {RECOVERY_BAND_M} m",
               lambda e: float(np.count_nonzero(e.norm > RECOVERY_BAND_M) * e.dt),
               label="time beyond 10 cm", fmt=".2f"),
        Metric("recovery_time_s", "s",
               f"from the end of the last negative-margin stretch until ‖e‖ ≤ "
               f"{RECOVERY_BAND_M} m for good (censored at the end)", _recovery,
               label="recovery time", fmt=".2f"),
        Metric("tension_tv_n_per_s", "N/s", "Σ_k Σ_cables |ΔT_cmd| / duration (chattering)",
               lambda e: float(np.abs(np.diff(e.cmd, axis=0)).sum() / e.duration),
               label="TV", title="Tension total variation", fmt=".0f",
               reports=_CONSOLE_MD_CSV, valid=POSITIVE),
        Metric("tension_hf_fraction", "1", f"share of commanded-tension power above "
               f"{HF_CUTOFF_HZ} Hz", lambda e: high_frequency_fraction(e.trace.tensions_cmd, e.dt),
               label=f"HF >{HF_CUTOFF_HZ:g} Hz", reports=_CONSOLE, valid=FRACTION),
        Metric("tension_min_n", "N", "smallest applied tension",
               lambda e: float(e.trace.tensions.min()), label="min tension", better=None),
        Metric("tension_max_n", "N", "largest applied tension",
               lambda e: float(e.trace.tensions.max()), label="max tension", better=None),
        Metric("saturation_fraction", "1", "share of tension commands at a bound",
               lambda e: float(e.at_bound.mean()), label="at a bound", valid=FRACTION),
        Metric("infeasible_fraction", "1", "share of steps whose reference wrench margin is "
               "< 0 (physics)", lambda e: float(np.mean(~(e.margin[: e.lived] >= 0.0))),
               label="infeasible", better=None, reports=_CONSOLE, valid=FRACTION),
        Metric("clipped_fraction", "1", "share of steps the controller's demand was clipped "
               "(saturated)", lambda e: float(np.mean(np.asarray(e.trace.saturated, dtype=bool))),
               label="clipped", reports=_CONSOLE, valid=FRACTION),
        Metric("cable_energy_j", "J", "∫ Σ_k |T_k L̇_k| dt",
               lambda e: float(np.abs(e.trace.tensions * e.trace.length_rates).sum() * e.dt),
               label="cable energy"),
        Metric("failure_rate", "1", "episode terminated early (left the frame, fell, strayed "
               "2 m, blew up)", lambda e: float(e.trace.failed),
               label="failures", title="Failure rate", fmt=".2f", reports=_CONSOLE_MD,
               valid=FRACTION),
        Metric("return", "1", "sum of rewards", lambda e: float(e.trace.rewards.sum()),
               label="return", better="higher", valid=REAL),
    )
}  # fmt: skip


def episode_metrics(tr: EpisodeTrace) -> dict[str, float]:
    """Every metric of :data:`METRICS` for one episode (after :func:`finite_trace`)."""
    tr = finite_trace(tr)
    lived = len(tr.error)
    scored = max(tr.total_steps, lived) if tr.failed else lived
    error = _held(tr.error, scored)
    # The audit's margin covers the whole scenario; the env's covers the steps lived, and
    # is held like the error when the episode ended early.
    margin = _held(np.asarray(tr.reference_margin, dtype=float), scored)[:scored]
    episode = Episode(
        trace=tr,
        lived=lived,
        error=error,
        velocity_error=_held(tr.velocity_error, scored),
        margin=margin,
        t=tr.dt * np.arange(1, scored + 1),
        norm=np.linalg.norm(error, axis=1),
        cmd=np.vstack([tr.previous_cmd[None], tr.tensions_cmd]),
        at_bound=(tr.tensions_cmd <= tr.tension_min + SATURATION_TOL_N)
        | (tr.tensions_cmd >= tr.tension_max - SATURATION_TOL_N),
    )
    return {key: m.compute(episode) for key, m in METRICS.items()}


def check_finite(metrics: Mapping[str, float], scenario: str, seed: int) -> None:
    """Raise a one-line error naming the scenario, seed and metric of a non-finite value."""
    for name, value in metrics.items():
        if not math.isfinite(value):
            raise ValueError(f"scenario {scenario!r} seed {seed}: metric {name} is {value}")


def bootstrap_ci(
    values: np.ndarray, rng: np.random.Generator, resamples: int = 2000, level: float = 0.95
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean."""
    values = np.asarray(values, dtype=float)
    if len(values) == 1:
        return float(values[0]), float(values[0])
    idx = rng.integers(0, len(values), size=(resamples, len(values)))
    means = values[idx].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, 1 - (1 - level) / 2])
    return float(lo), float(hi)


def aggregate(
    per_episode: Sequence[Mapping[str, float]],
    seed: int = 0,
    labels: Sequence[str] | None = None,
) -> dict[str, dict]:
    """Mean, std (ddof 1; 0 for one episode) and 95 % bootstrap interval per metric.

    The bootstrap uses its own fixed seed, so the same episodes give the same interval.
    ``labels`` (one per episode, e.g. ``"scenario 'paper' seed 3"``) name the episode of
    a non-finite value in the error.
    """
    rng = np.random.default_rng(seed)
    out = {}
    for name in METRICS:
        values = np.array([m[name] for m in per_episode], dtype=float)
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            where = labels[bad[0]] if labels is not None else f"episode {bad[0]}"
            raise ValueError(f"{where}: metric {name} is {values[bad[0]]}")
        std = float(values.std(ddof=1)) if len(values) > 1 else 0.0
        lo, hi = bootstrap_ci(values, rng)
        out[name] = {"mean": float(values.mean()), "std": std, "ci95": [lo, hi]}
    return out
