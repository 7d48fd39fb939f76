"""Aggregates over scenarios that no single scenario dominates, with stratified intervals.

A mean over tasks is made by its outliers (Agarwal et al. 2021, "Deep RL at the edge of
the statistical precipice"; the rliable library). So the headline of each track (§9) is
built from per-(scenario, seed) quantities that are comparable across scenarios:

- ``rmse_ratio``: RMSE of the policy / RMSE of ``msmc`` on the same scenario and seed,
  aggregated as a geometric mean (a ratio of 2 and one of ½ cancel);
- ``tv_ratio``: the same for the tension total variation (the price paid in chattering);
- ``score``: 100 (RMSE_smc − RMSE) / (RMSE_smc − RMSE_best-privileged), 0 at classical
  SMC and 100 at the best privileged policy of that (scenario, seed), aggregated as an
  interquartile mean (IQM: the mean of the middle 50 %, robust to a few wild episodes).
  A (scenario, seed) whose span RMSE_smc − RMSE_best-privileged is below
  :data:`MIN_SCORE_SPAN` × RMSE_smc has no usable scale and is left out of the score
  (the tracking entry counts ``score_pairs_used`` and ``score_pairs_dropped``);
- ``prob_improvement``: per scenario, the probability that a random episode of the
  policy has a lower RMSE than a random episode of ``msmc`` (ties count ½; the
  Mann-Whitney statistic), averaged over scenarios.

Reaching and survival headlines are means of per-scenario means of their per-episode
metrics (each scenario weighs the same).

Every interval is a 95 % percentile interval of :func:`stratified_bootstrap`, which
resamples seeds with replacement *within* each scenario (never across: a scenario keeps
its number of episodes in every resample) and applies the same resampled seeds to every
array of that scenario, so paired quantities stay paired. The bootstrap is seeded: the
same inputs give the same intervals. rliable itself is not used (it does not import with
pandas 3); the statistics are a few lines of NumPy and SciPy each.

Ranking within a track (:func:`rank`): by the headline, lower first; headlines equal to
three significant digits (the precision of the ratios in the tables) are ordered by the
secondary metric (the TV ratio for tracking, the RMSE after reach for reaching, the max
excursion for survival); policies equal in both, to three significant digits, share a
rank (competition ranking: 1, 1, 3) and are listed by name. A policy without a headline
(its reference was not run) is not ranked.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

from cable_env.bench import stress
from cable_env.bench.metrics import METRICS

__all__ = [
    "BASELINE",
    "REFERENCE",
    "TRACKS",
    "TRACK_NAMES",
    "Headline",
    "Track",
    "gmean",
    "iqm",
    "leave_one_out",
    "leave_one_out_from_leaderboard",
    "mean_of_means",
    "normalised_scores",
    "probability_of_improvement",
    "rank",
    "stratified_bootstrap",
    "track_scores",
]

REFERENCE = "msmc"  # ratios and the probability of improvement are against this policy
BASELINE = "smc"  # score 0 of the normalised score (the paper's classical comparison)
RESAMPLES = 2000
LEVEL = 0.95
RANK_DIGITS = 3  # significant digits of a headline in the tables; equal there = a tie
# Smallest span RMSE_smc − RMSE_best-privileged of a scored (scenario, seed), as a fraction
# of RMSE_smc. Below it the privileged edge over smc is of the order of the seed-to-seed
# spread of an RMSE, and dividing by it multiplies every RMSE difference by more than 20
# (1 % of RMSE_smc would move the score by 20 points): the score would be noise.
MIN_SCORE_SPAN = 0.05

Strata = Sequence[np.ndarray]  # one array per scenario, seeds on axis 0


# ------------------------------------------------------------ the declaration
@dataclass(frozen=True)
class Headline:
    """One headline of a track: a value per policy, with its 95 % interval.

    ``key`` is its JSON name in ``tracks[track]``, ``ci_key`` its interval's.
    A headline that summarises a per-episode metric names it in ``metric`` (its value is
    the mean over the track's scenarios of each scenario's mean) and takes the metric's
    display unit, scale and direction; the tracking headlines are the aggregates of
    :func:`_tracking` (``metric`` None).
    """

    key: str
    label: str  # Markdown and CSV header, without the unit
    short: str  # console
    fmt: str = "#.3g"
    metric: str | None = None
    better: str | None = None  # default: the metric's ("lower" without one)
    interval: str = ""  # JSON name of the 95 % interval (default: ``key + "_ci95"``)

    @property
    def ci_key(self) -> str:
        return self.interval or f"{self.key}_ci95"

    @property
    def source(self) -> Any:
        return METRICS[self.metric] if self.metric is not None else None

    @property
    def unit(self) -> str:
        return "1" if self.metric is None else self.source.shown_unit

    @property
    def scale(self) -> float:
        return 1.0 if self.metric is None else self.source.scale

    @property
    def direction(self) -> str:
        if self.better is not None:
            return self.better
        return "lower" if self.metric is None else (self.source.better or "lower")

    def header(self, short: bool = False) -> str:
        """``label [unit]`` (the console's ``short [unit]``); no brackets for a number."""
        name = self.short if short else self.label
        return name if self.unit == "1" else f"{name} [{self.unit}]"


@dataclass(frozen=True)
class Track:
    """A track of ``docs/design.md`` §9: its headlines, the first ``rank_by`` of which rank it."""

    name: str
    title: str  # the Markdown section heading
    headlines: tuple[Headline, ...]
    rank_by: int = 2
    note: str = ""  # Markdown paragraph after the table
    intervals: bool = True  # its headlines carry 95 % intervals

    @property
    def ranking(self) -> tuple[Headline, ...]:
        return self.headlines[: self.rank_by]

    def header(self, headline: Headline) -> str:
        """A table header of ``headline``: its name, unit and, with intervals, "(95 % CI)"."""
        return f"{headline.header()} (95 % CI)" if self.intervals else headline.header()


TRACKS: tuple[Track, ...] = (
    Track(
        "tracking",
        "Tracking track: feasible references, starting on them. Headline: the geometric "
        f"mean over (scenario, seed) of the RMSE ratio to {REFERENCE} on the same seed",
        (
            Headline("rmse_ratio_gmean", f"RMSE ratio to {REFERENCE}", "RMSE ratio",
                     interval="rmse_ratio_ci95"),
            Headline("tv_ratio_gmean", f"TV ratio to {REFERENCE}", "TV ratio",
                     interval="tv_ratio_ci95"),
            Headline("score_iqm", "score IQM", "score", fmt=".1f", better="higher"),
            Headline("prob_improvement", f"P(better than {REFERENCE})", "P(better)",
                     fmt=".2f", better="higher"),
        ),
        note=f"score: 100 (RMSE_{BASELINE} − RMSE) / (RMSE_{BASELINE} − RMSE of the best "
        f"privileged policy), per (scenario, seed), interquartile mean. P(better than "
        f"{REFERENCE}): per scenario the chance that a random episode beats a random "
        f"{REFERENCE} episode on RMSE (ties ½), averaged over scenarios. Figure: `pareto.png`.",
    ),
    Track(
        "reaching",
        "Reaching track: feasible references, starting off them. Headline: the reach time "
        "(into 5 cm for good), then the RMSE after it",
        (
            Headline("reach_time_s", "reach time", "reach", metric="settling_time_s"),
            Headline("rmse_after_reach_m", "RMSE after reach", "RMSE after",
                     metric="rmse_after_reach_m"),
        ),
    ),
    Track(
        "survival",
        "Survival track: some seed's reference needs more than the cables can give. "
        "Headline: the failure rate, then the max excursion",
        (
            Headline("failure_rate", "failure rate", "failures", fmt=".2f",
                     metric="failure_rate"),
            Headline("max_excursion_m", "max excursion", "max exc.", fmt=".0f",
                     metric="max_error_m"),
            Headline("time_beyond_10cm_s", "time beyond 10 cm", "beyond 10 cm", fmt=".2f",
                     metric="time_beyond_10cm_s"),
            Headline("recovery_time_s", "recovery time", "recovery", fmt=".2f",
                     metric="recovery_time_s"),
        ),
        note="Alone these scenarios do not separate the policies (all fail the storms, "
        "none the short gusts); the stress track's ladders rank the hard regime.",
    ),
    Track(
        "stress",
        "Stress track: ladders, one disturbance from mild to severe. Headline: the "
        "tolerance fraction (per ladder the share of its levels tolerated, mean over "
        "ladders), then the geometric mean RMSE over every level",
        (
            Headline("tolerance_fraction", "tolerance fraction", "tolerance", fmt=".2f",
                     better="higher"),
            Headline("rmse_gmean_m", "RMSE gmean over levels", "RMSE gmean",
                     metric="rmse_m"),
        ),
        intervals=False,
        note=f"Tolerance: the highest level such that at it and every milder level no "
        f"episode fails and the mean RMSE over the seeds is ≤ "
        f"{stress.RMSE_LIMIT_M * 1000:g} mm. Figure: `fragility.png`.",
    ),
)  # fmt: skip
TRACK_NAMES = tuple(t.name for t in TRACKS)


# ------------------------------------------------------------ pure aggregates
# Each takes the strata (one array per scenario) with the seeds on the last axis (the
# second-to-last for (seed, 2) pairs) and reduces them like a NumPy reduction: leading
# axes are kept, so the bootstrap evaluates all its resamples in one call.
def _result(x: np.ndarray) -> Any:
    return float(x) if np.ndim(x) == 0 else x


def _pooled(strata: Strata) -> np.ndarray:
    return np.concatenate([np.asarray(s, dtype=float) for s in strata], axis=-1)


def gmean(strata: Strata) -> Any:
    """Geometric mean of every value of every scenario (values > 0)."""
    return _result(np.exp(np.mean(np.log(_pooled(strata)), axis=-1)))


def iqm(strata: Strata) -> Any:
    """Interquartile mean of every value of every scenario (25 % trimmed each side)."""
    return _result(stats.trim_mean(_pooled(strata), 0.25, axis=-1))


def mean_of_means(strata: Strata) -> Any:
    """Mean over scenarios of each scenario's mean (each scenario weighs the same)."""
    return _result(np.mean([np.mean(s, axis=-1) for s in strata], axis=0))


def probability_of_improvement(strata: Strata) -> Any:
    """Mean over scenarios of P(X < Y) + ½ P(X = Y), each stratum an (n, 2) array [X, Y].

    X and Y are independent random episodes of the policy and of the reference in that
    scenario; lower is better (an RMSE), so X < Y is an improvement.
    """
    per_scenario = []
    for s in strata:
        s = np.asarray(s, dtype=float)
        x, y = s[..., :, None, 0], s[..., None, :, 1]
        per_scenario.append(np.mean((x < y) + 0.5 * (x == y), axis=(-2, -1)))
    return _result(np.mean(per_scenario, axis=0))


def stratified_bootstrap(
    statistic: Callable[[Strata], Any],
    strata: Strata,
    resamples: int = RESAMPLES,
    level: float = LEVEL,
    seed: int = 0,
) -> tuple[float, list[float]]:
    """``statistic(strata)`` and its percentile interval, seeds resampled per scenario.

    Each resample draws, for every scenario independently, as many rows (seeds, axis 0
    of its array) as it has, with replacement; the statistic gets all resamples at once,
    a leading axis of length ``resamples`` on every scenario's array (see the aggregates
    above), and returns one value per resample.

    Returns:
        The point estimate and ``[lo, hi]``.
    """
    strata = [np.asarray(s, dtype=float) for s in strata]
    if not strata or any(len(s) == 0 for s in strata):
        raise ValueError("stratified_bootstrap needs at least one non-empty scenario")
    rng = np.random.default_rng(seed)
    point = float(statistic(strata))
    resampled = [s[rng.integers(0, len(s), size=(resamples, len(s)))] for s in strata]
    values = np.asarray(statistic(resampled), dtype=float)
    lo, hi = np.quantile(values, [(1 - level) / 2, 1 - (1 - level) / 2])
    # A degenerate interval (every resample equal) is the point itself, not its rounding.
    return point, [min(float(lo), point), max(float(hi), point)]


def normalised_scores(
    rmse: np.ndarray,
    rmse_baseline: np.ndarray,
    rmse_best: np.ndarray,
    min_span: float = MIN_SCORE_SPAN,
) -> np.ndarray:
    """100 (baseline − rmse) / (baseline − best); NaN where the span is too small.

    The span baseline − best must be positive and at least ``min_span`` × baseline (see
    :data:`MIN_SCORE_SPAN`); elsewhere the score is NaN (left out).
    """
    rmse_baseline = np.asarray(rmse_baseline, dtype=float)
    span = rmse_baseline - np.asarray(rmse_best, dtype=float)
    usable = (span > 0) & (span >= min_span * rmse_baseline)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(usable, 100.0 * (rmse_baseline - rmse) / span, np.nan)


# --------------------------------------------------------------- the tracks
def _interval(statistic, strata, seed) -> tuple[float | None, list[float] | None]:
    if not strata:
        return None, None
    return stratified_bootstrap(statistic, strata, seed=seed)


def _values(per_seed, policy, scenario, metric) -> np.ndarray:
    return np.asarray(per_seed[policy][scenario][metric], dtype=float)


def _tracking(per_seed, policy, scenarios, privileged, reference, baseline, seed) -> dict:
    ref_ok = reference in per_seed
    ratios, tv_ratios, pairs, scores = [], [], [], []
    dropped = 0
    for s in scenarios:
        rmse = _values(per_seed, policy, s, "rmse_m")
        if ref_ok:
            ref = _values(per_seed, reference, s, "rmse_m")
            ratios.append(rmse / ref)
            tv = _values(per_seed, policy, s, "tension_tv_n_per_s")
            tv_ratios.append(tv / _values(per_seed, reference, s, "tension_tv_n_per_s"))
            pairs.append(np.column_stack([rmse, ref]))
        best = [_values(per_seed, p, s, "rmse_m") for p in per_seed if privileged.get(p)]
        if baseline in per_seed and best:
            score = normalised_scores(
                rmse, _values(per_seed, baseline, s, "rmse_m"), np.min(best, axis=0)
            )
            dropped += int(np.sum(~np.isfinite(score)))
            if np.isfinite(score).any():
                scores.append(score[np.isfinite(score)])
    ratio, ratio_ci = _interval(gmean, ratios, seed)
    tv, tv_ci = _interval(gmean, tv_ratios, seed)
    score, score_ci = _interval(iqm, scores, seed)
    poi, poi_ci = _interval(probability_of_improvement, pairs, seed)
    return {
        "rmse_ratio_gmean": ratio,
        "rmse_ratio_ci95": ratio_ci,
        "tv_ratio_gmean": tv,
        "tv_ratio_ci95": tv_ci,
        "score_iqm": score,
        "score_iqm_ci95": score_ci,
        "prob_improvement": poi,
        "prob_improvement_ci95": poi_ci,
        "score_episodes": int(sum(len(s) for s in scores)),
        # (scenario, seed) pairs with a usable span, and those below MIN_SCORE_SPAN
        "score_pairs_used": int(sum(len(s) for s in scores)),
        "score_pairs_dropped": dropped,
        "per_scenario_rmse_ratio_gmean": (
            {s: gmean([r]) for s, r in zip(scenarios, ratios, strict=True)} if ref_ok else None
        ),
    }


def track_scores(
    per_seed: Mapping[str, Mapping[str, Mapping[str, Sequence[float]]]],
    tracks: Mapping[str, str],
    privileged: Mapping[str, bool],
    reference: str = REFERENCE,
    baseline: str = BASELINE,
    seed: int = 0,
    seeds: Mapping[str, Mapping[str, Sequence[int]]] | None = None,
    ladders: Sequence[stress.LadderInfo] = (),
) -> dict[str, dict[str, dict[str, Any]]]:
    """Every policy's headline per track, with intervals and ranks.

    Args:
        per_seed: ``{policy: {scenario: {metric: [value per seed]}}}``, every policy on
            the same seeds in the same order.
        tracks: ``{scenario: track}`` from the audit.
        privileged: ``{policy: bool}``.
        reference: the ratios' denominator (absent: ratios and P(improvement) are None).
        baseline: score 0 of the normalised score (absent: the score is None).
        seed: of the bootstrap.
        seeds: ``{policy: {scenario: [seed, ...]}}``, the seeds the values are of; when
            given, every policy's list must equal the others' on each scenario (pairs are
            matched by position, so equal counts are not enough).
        ladders: the ladders whose levels are the ``stress`` scenarios.

    Returns:
        ``{policy: {track: {headline, headline_ci95, ..., "scenarios", "rank"}}}``.
    """
    unknown = sorted(set(tracks.values()) - set(TRACK_NAMES))
    if unknown:
        raise ValueError(f"unknown track {unknown[0]!r}; tracks are {', '.join(TRACK_NAMES)}")
    by_track = {t: sorted(s for s, tr in tracks.items() if tr == t) for t in TRACK_NAMES}
    for policy, scenarios in per_seed.items():
        missing = sorted(set(tracks) - set(scenarios))
        if missing:
            raise ValueError(f"policy {policy!r} has no results on scenario {missing[0]!r}")
    seed_counts = {
        (s, len(next(iter(v.values())))) for p in per_seed.values() for s, v in p.items()
    }
    if len({s for s, _ in seed_counts}) != len(seed_counts):
        raise ValueError("every policy must be scored on the same seeds of each scenario")
    if seeds is not None:
        first: dict[str, tuple[str, list[int]]] = {}
        for policy in per_seed:
            for s, lst in (seeds.get(policy) or {}).items():
                lst = [int(x) for x in lst]
                other, known = first.setdefault(s, (policy, lst))
                if lst != known:
                    raise ValueError(
                        f"scenario {s!r}: policy {policy!r} was scored on seeds {lst}, "
                        f"policy {other!r} on {known}: every policy needs the same seeds"
                    )
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for policy in per_seed:
        entry: dict[str, dict[str, Any]] = {}
        for track in TRACKS:
            scenarios = by_track[track.name]
            if track.name == "tracking":  # ratios and scores across policies: _tracking
                entry[track.name] = _tracking(
                    per_seed, policy, scenarios, privileged, reference, baseline, seed
                )
                continue
            if track.name == "stress":  # per ladder, from the levels in order
                entry[track.name] = _stress(per_seed[policy], ladders)
                continue
            res: dict[str, Any] = {}
            for h in track.headlines:  # each the mean of scenario means of its metric
                strata = [_values(per_seed, policy, s, h.metric) for s in scenarios]
                res[h.key], res[h.ci_key] = _interval(mean_of_means, strata, seed)
            entry[track.name] = res
        for track in TRACK_NAMES:
            entry[track]["scenarios"] = by_track[track]
        out[policy] = entry
    for track in TRACKS:
        ranks = rank({p: _rank_keys(out[p][track.name], track) for p in out})
        for p in out:
            out[p][track.name]["rank"] = ranks[p]
    return out


def _stress(
    per_seed: Mapping[str, Mapping[str, Sequence[float]]], ladders: Sequence[stress.LadderInfo]
) -> dict[str, Any]:
    """One policy's stress headlines and per-ladder curves (``docs/design.md`` §9)."""
    out: dict[str, Any] = {"ladders": {}}
    fractions, logs = [], []
    for lad in ladders:
        c = stress.curves(lad, per_seed)
        level, index = stress.tolerance(lad, c["rmse_m"], c["failure_rate"])
        fractions.append(0.0 if index is None else (index + 1) / len(lad.levels))
        logs += [math.log(max(r, 1e-12)) for r in c["rmse_m"]]
        out["ladders"][lad.name] = {
            "tolerance": level,
            "tolerance_index": index,
            "levels": list(lad.levels),
            **c,
        }
    out["tolerance_fraction"] = float(np.mean(fractions)) if fractions else None
    out["tolerance_fraction_ci95"] = None  # one value per ladder: no seeds to resample
    out["rmse_gmean_m"] = float(math.exp(np.mean(logs))) if logs else None
    out["rmse_gmean_m_ci95"] = None
    return out


def _rank_keys(entry: Mapping[str, Any], track: Track) -> tuple[float | None, ...]:
    """The values ``track`` ranks by, signed so that lower is better."""
    keys = []
    for h in track.ranking:
        value = entry[h.key]
        keys.append(value if value is None or h.direction == "lower" else -value)
    return tuple(keys)


def _rounded(x: float | None) -> float:
    return math.inf if x is None else float(f"{x:.{RANK_DIGITS}g}")


def rank(keys: Mapping[str, tuple[float | None, ...]]) -> dict[str, int | None]:
    """Competition ranks (1, 1, 3) by the keys in order, lower first (see module docstring).

    Keys are compared at :data:`RANK_DIGITS` significant digits; a policy whose first key
    is None gets None.
    """
    order = sorted(keys, key=lambda p: (*(_rounded(k) for k in keys[p]), p))
    out: dict[str, int | None] = {}
    previous, previous_rank = None, 0
    for position, p in enumerate(order, start=1):
        if keys[p][0] is None:
            out[p] = None
            continue
        key = tuple(_rounded(k) for k in keys[p])
        previous_rank = previous_rank if key == previous else position
        out[p], previous = previous_rank, key
    return out


# ------------------------------------------------------------- leave one out
def leave_one_out(ratios: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Relative change of the geometric-mean ratio when each scenario is left out.

    ``ratios`` maps a scenario to its per-seed ratios; the value for scenario s is
    gmean(all but s) / gmean(all) − 1 (one scenario alone: 0, nothing is left to compare).
    """
    if len(ratios) < 2:
        return dict.fromkeys(ratios, 0.0)
    everything = gmean(list(ratios.values()))
    return {s: gmean([r for t, r in ratios.items() if t != s]) / everything - 1.0 for s in ratios}


def leave_one_out_from_leaderboard(
    doc: Mapping[str, Any], reference: str = REFERENCE
) -> dict[str, dict[str, float]]:
    """:func:`leave_one_out` of every policy's RMSE ratio over a leaderboard's tracking track.

    Reads ``scenarios[name]["track"]`` and ``policies[name]["per_seed"]`` of a v2
    ``leaderboard.json``.
    """
    tracking = sorted(s for s, e in doc["scenarios"].items() if e["track"] == "tracking")
    policies = doc["policies"]
    if reference not in policies:
        raise ValueError(f"the leaderboard has no {reference!r} to take ratios against")
    ref = policies[reference]["per_seed"]
    return {
        name: leave_one_out(
            {
                s: np.asarray(p["per_seed"][s]["rmse_m"], dtype=float)
                / np.asarray(ref[s]["rmse_m"], dtype=float)
                for s in tracking
            }
        )
        for name, p in policies.items()
    }
