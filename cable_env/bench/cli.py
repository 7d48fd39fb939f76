"""What ``evaluate.py`` does once its arguments are parsed (``DESIGN.md`` §10).

Kept apart from the policies: the caller passes a factory
``make_policy(name, params, dt, model, preset)`` and the list of registered names, so
this module needs neither the baselines nor the learned agents.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

from cable_env.bench.evaluation import DEFAULT_SEEDS, evaluate, rollout, scenario_hash
from cable_env.bench.metrics import aggregate
from cable_env.bench.reporting import (
    format_table,
    leaderboard_rows,
    plot_scenario,
    run_meta,
    write_atomic,
    write_leaderboard,
)
from cable_env.scenarios import DEFAULT_SCENARIO, resolve_scenario, scenario_names

__all__ = ["build_parser", "run_evaluate"]

PolicyFactory = Callable[..., Any]
FIGURE_POLICIES = ("smc", "msmc")  # the paper's comparison, drawn beside the evaluated policy


class _OneLineParser(argparse.ArgumentParser):
    """argparse whose errors are a single ``error: ...`` line (exit status 2)."""

    def error(self, message: str) -> None:
        self.exit(2, f"error: {message}\n")


def build_parser(description: str) -> argparse.ArgumentParser:
    p = _OneLineParser(description=description)
    p.add_argument("--policy", default="msmc", help="policy to evaluate (default: msmc)")
    p.add_argument(
        "--preset",
        default="tuned",
        choices=["tuned", "paper"],
        help="gain preset of the classical controllers",
    )
    p.add_argument("--scenario", nargs="+", metavar="NAME", help="registered scenario names")
    p.add_argument("--scenario-file", nargs="+", metavar="PATH", help="scenario TOML files")
    p.add_argument("--split", choices=["train", "test"], help="every scenario of a split")
    p.add_argument(
        "--seeds",
        nargs="+",
        type=int,
        metavar="S",
        help=f"episode seeds (default: {' '.join(map(str, DEFAULT_SEEDS))})",
    )
    p.add_argument("--json", metavar="PATH", help="write the metrics as JSON")
    p.add_argument("--plot", metavar="DIR", help="write PNG figures into DIR")
    p.add_argument("--model", metavar="PATH", help="trained model of a learned policy")
    p.add_argument(
        "--leaderboard", action="store_true", help="every registered policy on the test split"
    )
    p.add_argument(
        "--policies", nargs="+", metavar="NAME", help="with --leaderboard: only these policies"
    )
    p.add_argument(
        "--out",
        metavar="DIR",
        default="leaderboard",
        help="leaderboard folder (default: leaderboard)",
    )
    return p


def _scenarios(args: argparse.Namespace, default_split: str | None) -> list:
    chosen = list(args.scenario or []) + list(args.scenario_file or [])
    if args.split and chosen:
        raise ValueError("give --split or --scenario/--scenario-file, not both")
    if args.split or (not chosen and default_split):
        chosen = scenario_names(args.split or default_split)
    if not chosen:
        chosen = [DEFAULT_SCENARIO]
    return [resolve_scenario(s) for s in chosen]


def _seeds(args: argparse.Namespace) -> list[int]:
    seeds = list(DEFAULT_SEEDS) if args.seeds is None else list(args.seeds)
    if not seeds or any(s < 0 for s in seeds):
        raise ValueError(f"--seeds must be non-negative integers, got {seeds}")
    return seeds


def _progress(total: int, label: str):
    from tqdm import tqdm

    # Only for runs of many episodes, and only on a terminal.
    return tqdm(
        total=total,
        desc=label,
        unit="scenario",
        disable=None if total > 2 else True,
        file=sys.stderr,
        leave=False,
    )


def _evaluate_policy(name, scenarios, seeds, make_policy, model, preset, bar=None):
    result: dict[str, Any] = {"policy": name, "scenarios": {}, "overall": {}}
    every: list[dict] = []
    for spec in scenarios:
        policy = make_policy(name, spec.nominal, spec.plant.dt, model=model, preset=preset)
        result["privileged"] = bool(getattr(policy, "privileged", False))
        part = evaluate(policy, [spec], seeds)
        result["scenarios"].update(part["scenarios"])
        every.extend(part["per_episode"])
        if bar is not None:
            bar.update(1)
    result["overall"] = aggregate(every)
    result["episodes"] = len(every)
    return result


def run_evaluate(
    args: argparse.Namespace, make_policy: PolicyFactory, policy_names: Sequence[str]
) -> int:
    """Evaluate one policy or the whole leaderboard; returns the process exit status."""
    try:
        return _run(args, make_policy, list(policy_names))
    except KeyboardInterrupt:
        print("interrupted: files written before stay as they were", file=sys.stderr)
        return 130
    except (ValueError, OSError, json.JSONDecodeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _run(args, make_policy: PolicyFactory, names: list[str]) -> int:
    seeds = _seeds(args)
    if args.leaderboard:
        return _leaderboard(args, make_policy, names, seeds)
    if args.policy not in names:
        raise ValueError(f"unknown policy {args.policy!r}; available: {', '.join(names)}")
    scenarios = _scenarios(args, default_split=None)
    t0 = time.perf_counter()
    with _progress(len(scenarios), args.policy) as bar:
        result = _evaluate_policy(
            args.policy, scenarios, seeds, make_policy, args.model, args.preset, bar
        )
    result["meta"] = run_meta(seeds, {s.name: scenario_hash(s) for s in scenarios})
    print(
        f"policy {args.policy} ({args.preset} gains), seeds {' '.join(map(str, seeds))}, "
        f"{result['episodes']} episodes, {time.perf_counter() - t0:.1f} s"
    )
    print(format_table(result))
    if args.json:
        write_atomic(args.json, json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")
    if args.plot:
        for spec in scenarios:
            records = {}
            for name in dict.fromkeys([*FIGURE_POLICIES, args.policy]):
                if name not in names:
                    continue
                model = args.model if name == args.policy else None
                policy = make_policy(
                    name, spec.nominal, spec.plant.dt, model=model, preset=args.preset
                )
                records[name] = rollout(policy, spec, seeds[:1], record=True).record
            plot_scenario(args.plot, spec.name, records)
        print(f"wrote figures into {args.plot}")
    return 0


def _leaderboard(args, make_policy: PolicyFactory, names: list[str], seeds: list[int]) -> int:
    scenarios = _scenarios(args, default_split="test")
    entries = [n for n in names if n != "residual" or args.model]
    if args.policies:
        unknown = [n for n in args.policies if n not in names]
        if unknown:
            raise ValueError(f"unknown policy {unknown[0]!r}; available: {', '.join(names)}")
        entries = list(dict.fromkeys(args.policies))
    t0 = time.perf_counter()
    results = {}
    with _progress(len(entries) * len(scenarios), "leaderboard") as bar:
        for name in entries:
            model = args.model if name == "residual" else None
            results[name] = _evaluate_policy(
                name, scenarios, seeds, make_policy, model, args.preset, bar
            )
    meta = run_meta(seeds, {s.name: scenario_hash(s) for s in scenarios})
    meta["episodes_per_policy"] = len(scenarios) * len(seeds)
    meta["scenarios"] = [s.name for s in scenarios]
    meta["preset"] = args.preset
    meta["wall_time_s"] = round(time.perf_counter() - t0, 1)
    paths = write_leaderboard(args.out, results, meta)
    for row in leaderboard_rows(results):
        print(
            f"{row['rank']:>2}  {row['policy']:<11}  RMSE {1000 * row['rmse_m']:8.1f} mm  "
            f"TV {row['tension_tv_n_per_s']:8.0f} N/s  failures {row['failure_rate']:.2f}"
        )
    print(
        f"{len(entries)} policies × {len(scenarios)} scenarios × {len(seeds)} seeds in "
        f"{meta['wall_time_s']} s; wrote {', '.join(str(p) for p in paths)}"
    )
    return 0
