"""The audit of a scenario (``docs/design.md`` §9): what a perfect controller could achieve.

No controller is involved. For each evaluation seed the scenario's true wind
(:func:`cable_env.preview.wind_series`, the very wind the environment blows with that
seed) acts on a payload that follows the reference exactly; the cable force it needs,

    f(t) = m q̈_d + m g e_z − F_w(V_w, q̇_d) + c q̇_d − F_ext        (true plant:
    damping c and extra force F_ext, zero unless the scenario's plant sets them),

is compared with what the cables can produce at q_d(t) (:mod:`cable_env.sim.capacity`). A
negative capacity margin at some step means no bounded tensions hold the payload on the
reference there: nobody can track that scenario, whatever the controller.

The audit assigns each scenario its track, from the physics and never by hand:

- ``survival``: some seed's reference is infeasible at some step (margin < 0);
- ``reaching``: feasible throughout, but the start is more than :data:`REACH_OFFSET_M`
  off the reference;
- ``tracking``: feasible throughout and starting on the reference.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cable_env.bench.scoring import TRACK_NAMES
from cable_env.preview import reference_wrench, wind_series
from cable_env.scenarios import RandomGustScenarios, Scenario, ScenarioLike
from cable_env.sim.capacity import capacity_margin

__all__ = [
    "REACH_OFFSET_M",
    "ScenarioAudit",
    "SeedAudit",
    "assign_track",
    "audit_scenario",
    "format_audit_table",
]

REACH_OFFSET_M = 0.01  # a start more than 1 cm off the reference: reaching


@dataclass(frozen=True)
class SeedAudit:
    """The reference's capacity margin along one seed's episode."""

    seed: int
    min_margin_n: float  # min over steps, N
    infeasible_fraction: float  # share of control steps with margin < 0
    margin_n: np.ndarray  # (K,) margin at t_k = k·dt, k = 1..K (the evaluator's step grid), N


@dataclass(frozen=True)
class ScenarioAudit:
    """The audit of one scenario over the evaluation seeds, and the track it assigns."""

    scenario: str
    seeds: tuple[int, ...]
    per_seed: tuple[SeedAudit, ...]
    track: str
    min_margin_n: float  # min over seeds, N
    infeasible_fraction: float  # mean over seeds
    initial_offset_m: float  # ‖start − q_d(0)‖ (max over seeds for generators), m

    def to_json(self) -> dict:
        """The ``audit`` entry of a scenario in the result files (``docs/design.md`` §9)."""
        return {
            "min_margin_n": self.min_margin_n,
            "infeasible_fraction": self.infeasible_fraction,
            "per_seed": {
                str(s.seed): {
                    "min_margin_n": s.min_margin_n,
                    "infeasible_fraction": s.infeasible_fraction,
                }
                for s in self.per_seed
            },
        }


def assign_track(per_seed: Sequence[SeedAudit], initial_offset_m: float) -> str:
    """``survival`` if any seed's margin is negative at any step; else ``reaching`` if the
    start is more than :data:`REACH_OFFSET_M` off the reference; else ``tracking``."""
    if not per_seed:
        raise ValueError("assign_track: no seeds audited")
    # A non-finite margin (a wind that blew up) counts as infeasible, never as feasible.
    tracking, reaching, survival = TRACK_NAMES[:3]
    if any(not np.all(np.asarray(s.margin_n) >= 0.0) for s in per_seed):
        return survival
    if initial_offset_m > REACH_OFFSET_M:
        return reaching
    return tracking


def _check_force(spec: ScenarioLike, seed: int, force: np.ndarray, wind: np.ndarray) -> None:
    """Refuse a wind whose force on the payload overflows (no plant can be simulated in it)."""
    if np.isfinite(force).all():
        return
    with np.errstate(over="ignore", invalid="ignore"):
        speed = float(np.nanmax(np.abs(wind))) if np.isfinite(wind).any() else math.inf
    raise ValueError(
        f"scenario {spec.name!r} ({spec.source}) seed {seed}: the wind force on the payload "
        f"is not a finite number (wind speeds up to {speed:.3g} m/s); no episode can be "
        "simulated in it"
    )


def audit_scenario(spec: ScenarioLike, seeds: Sequence[int]) -> ScenarioAudit:
    """Audit ``spec`` (a scenario or a generator, resolved by the caller) on ``seeds``.

    A name or a path is resolved once at the edge
    (:func:`cable_env.scenarios.resolve_scenario`), and that object passed down here.

    Raises:
        TypeError: ``spec`` is not a scenario object.
        ValueError: no seeds, a negative or duplicate seed, or a wind whose force on the
            payload is not finite (naming the scenario and its file).
    """
    if not isinstance(spec, (Scenario, RandomGustScenarios)):
        raise TypeError(
            f"audit_scenario takes a resolved scenario (resolve_scenario), got {spec!r}"
        )
    seeds = list(seeds)
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"audit: duplicate seeds in {seeds}")
    winds, drawn = wind_series(spec, seeds)
    per_seed = []
    offsets = []
    for i, (seed, sc) in enumerate(zip(seeds, drawn, strict=True)):
        k = np.arange(1, sc.steps + 1)
        with np.errstate(over="ignore", invalid="ignore"):  # an overflow is refused below
            q_d, force = reference_wrench(sc, k * sc.plant.dt, winds[i, 1 : sc.steps + 1])
        _check_force(spec, int(seed), force, winds[i])
        margin = capacity_margin(q_d, force, sc.plant)
        per_seed.append(
            SeedAudit(
                seed=int(seed),
                min_margin_n=float(margin.min()),
                infeasible_fraction=float(np.mean(~(margin >= 0.0))),
                margin_n=margin,
            )
        )
        offsets.append(float(np.linalg.norm(sc.initial_offset)))
    offset = max(offsets)
    return ScenarioAudit(
        scenario=spec.name,
        seeds=tuple(int(s) for s in seeds),
        per_seed=tuple(per_seed),
        # A ladder's level is scored on its ladder (the stress track), whatever its margin.
        track="stress" if getattr(spec, "ladder", None) else assign_track(per_seed, offset),
        min_margin_n=min(s.min_margin_n for s in per_seed),
        infeasible_fraction=float(np.mean([s.infeasible_fraction for s in per_seed])),
        initial_offset_m=offset,
    )


def _cell(s: SeedAudit) -> str:
    text = f"{s.min_margin_n:.2f}"
    if s.infeasible_fraction > 0:
        text += f" ({100 * s.infeasible_fraction:.1f} %)"
    return text


def format_audit_table(audits: Sequence[ScenarioAudit]) -> str:
    """A Markdown table: one row per scenario, its track and margins, a column per seed.

    A seed's cell is its minimum margin in N, followed by the share of its steps with a
    negative margin when there are any.
    """
    if not audits:
        raise ValueError("format_audit_table: no audits")
    seeds = audits[0].seeds
    head = ["scenario", "track", "min margin [N]", "infeasible", "start offset [m]"]
    same = all(a.seeds == seeds for a in audits)
    head += [f"seed {s}" for s in seeds] if same else ["per seed"]
    lines = [
        "| " + " | ".join(head) + " |",
        "|---|---|" + "---:|" * (len(head) - 2),
    ]
    for a in audits:
        cells = [_cell(s) for s in a.per_seed]
        if not same:
            cells = [", ".join(f"{s.seed}: {c}" for s, c in zip(a.per_seed, cells, strict=True))]
        row = [
            f"`{a.scenario}`",
            a.track,
            f"{a.min_margin_n:.2f}",
            f"{a.infeasible_fraction:.3f}",
            f"{a.initial_offset_m:.2f}",
            *cells,
        ]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)
