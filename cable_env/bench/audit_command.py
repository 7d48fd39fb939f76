"""``evaluate.py --audit``: the reference's capacity margin per scenario and seed, and the
track each scenario gets (:mod:`cable_env.bench.audit`); no policy is involved."""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from typing import Any

from cable_env.bench.reporting import run_meta, write_atomic
from cable_env.identity import scenario_hash

__all__ = ["NOT_WITH_AUDIT", "check_audit_flags", "run_audit"]

# Flags that choose, run, merge or distribute a policy: the audit involves none.
NOT_WITH_AUDIT = ("policy", "leaderboard", "model", "plot", "policies", "out", "merge", "ray")


def check_audit_flags(args: argparse.Namespace) -> None:
    """Refuse a policy flag with ``--audit`` (it would be ignored silently)."""
    given = [f"--{k}" for k in NOT_WITH_AUDIT if getattr(args, k, None) not in (None, False)]
    if given:
        raise ValueError(f"--audit involves no policy and takes no {'/'.join(given)}")


def run_audit(
    args: argparse.Namespace, scenarios: list[Any], seeds: list[int], ladders: Sequence[Any] = ()
) -> int:
    """Audit ``scenarios`` on ``seeds``, print the table (and each ladder's feasibility
    limit) and write ``--json`` if asked."""
    from cable_env.bench.audit import audit_scenario, format_audit_table
    from cable_env.bench.stress import feasibility

    t0 = time.perf_counter()
    audits = [audit_scenario(spec, seeds) for spec in scenarios]
    print(
        f"audit (the reference in the true wind, true plant; no controller), seeds "
        f"{' '.join(map(str, seeds))}, {time.perf_counter() - t0:.1f} s"
    )
    print(format_audit_table(audits))
    entries = {
        a.scenario: {"track": a.track, "initial_offset_m": a.initial_offset_m, "audit": a.to_json()}
        for a in audits
    }
    limits = {}
    for lad in ladders:
        limit, index = feasibility(lad, entries)
        limits[lad.name] = {**lad.to_json(), "feasibility_limit": limit, "feasibility_index": index}
        shown = "no level is feasible" if limit is None else f"{limit:g}"
        print(f"ladder {lad.name} ({lad.field}): feasibility limit {shown}")
    if args.json:
        result = {
            "scenarios": entries,
            **({"ladders": limits} if limits else {}),
            "meta": run_meta(seeds, {s.name: scenario_hash(s) for s in scenarios}),
        }
        write_atomic(args.json, json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0
