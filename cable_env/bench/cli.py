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
from cable_env.bench.files import check_output_dir, check_output_file
from cable_env.bench.metrics import aggregate
from cable_env.bench.reporting import (
    format_table,
    leaderboard_doc,
    plot_scenario,
    run_meta,
    write_atomic,
    write_leaderboard,
)
from cable_env.bench.scoring import BASELINE, REFERENCE, TRACKS
from cable_env.scenarios import (
    DEFAULT_SCENARIO,
    load_scenario,
    resolve_scenario,
    scenario_names,
)

__all__ = ["build_parser", "run_evaluate"]

PolicyFactory = Callable[..., Any]
FIGURE_POLICIES = ("smc", "msmc")  # the paper's comparison, drawn beside the evaluated policy


class _OneLineParser(argparse.ArgumentParser):
    """argparse whose errors are a single ``error: ...`` line (exit status 2)."""

    def error(self, message: str) -> None:
        self.exit(2, f"error: {message}\n")


DEFAULT_POLICY = "msmc"
DEFAULT_OUT = "leaderboard"
# Bytes a rollout keeps per robot and control step (19 float64 trace values and a flag,
# see ``evaluation.rollout``), doubled for the figures' recorded runs.
TRACE_BYTES_PER_STEP = 160
MEMORY_SHARE = 0.8  # of the memory available now that one evaluation may plan to use


def build_parser(description: str) -> argparse.ArgumentParser:
    """The ``evaluate.py`` flags; list-valued flags accumulate when repeated."""
    p = _OneLineParser(description=description)
    p.add_argument("--policy", default=None, help=f"policy to evaluate (default: {DEFAULT_POLICY})")
    p.add_argument(
        "--preset",
        default="tuned",
        choices=["tuned", "paper"],
        help="gain preset of the classical controllers",
    )
    # "extend": a repeated flag adds to the list (one --scenario-file per file works).
    p.add_argument(
        "--scenario", nargs="+", action="extend", metavar="NAME", help="registered scenario names"
    )
    p.add_argument(
        "--scenario-file", nargs="+", action="extend", metavar="PATH", help="scenario TOML files"
    )
    p.add_argument("--split", choices=["train", "test"], help="every scenario of a split")
    p.add_argument(
        "--seeds",
        nargs="+",
        action="extend",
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
        "--audit",
        action="store_true",
        help="no policy: each scenario's capacity margin per seed and the track it assigns",
    )
    p.add_argument(
        "--policies",
        nargs="+",
        action="extend",
        metavar="NAME",
        help="with --leaderboard: only these policies",
    )
    p.add_argument(
        "--out",
        metavar="DIR",
        default=None,
        help=f"with --leaderboard: its folder (default: {DEFAULT_OUT})",
    )
    p.add_argument(
        "--merge",
        metavar="RESULTS",
        help="with --leaderboard: add the entry in RESULTS (a --json file of evaluate.py on "
        "the leaderboard's scenarios and seeds) to the leaderboard in --out",
    )
    p.add_argument(
        "--ray",
        nargs="?",
        const="local",
        metavar="ADDRESS",
        help="with --leaderboard: run the policy × scenario grid as Ray tasks, on a local "
        "Ray or the cluster at ADDRESS (e.g. auto); the results are the serial run's",
    )
    return p


def _scenarios(args: argparse.Namespace, default_split: str | None) -> list:
    """The scenarios asked for: names are looked up, ``--scenario-file`` paths are read.

    Raises:
        ValueError: ``--split`` given with scenarios, an unknown name, a bad file, or two
            scenarios of the same name (their results would overwrite each other).
    """
    names = list(args.scenario or [])
    paths = list(args.scenario_file or [])
    if args.split and (names or paths):
        raise ValueError("give --split or --scenario/--scenario-file, not both")
    if args.split or (not names and not paths and default_split):
        names = scenario_names(args.split or default_split)
    if not names and not paths:
        names = [DEFAULT_SCENARIO]
    # Every --scenario-file is a file, whatever its suffix (--scenario takes names, and
    # .toml paths as it always has).
    chosen = [(resolve_scenario(n), f"--scenario {n}") for n in names]
    chosen += [(load_scenario(path), str(path)) for path in paths]
    origin: dict[str, str] = {}
    for spec, where in chosen:
        if spec.name in origin:
            raise ValueError(
                f"scenario name {spec.name!r} is given twice ({origin[spec.name]} and {where}); "
                "results are keyed by name, so every scenario needs its own"
            )
        origin[spec.name] = where
    return [spec for spec, _ in chosen]


def _seeds(args: argparse.Namespace) -> list[int]:
    """The episode seeds: non-negative and each given once (a repeat narrows the CI falsely)."""
    seeds = list(DEFAULT_SEEDS) if args.seeds is None else list(args.seeds)
    if not seeds or any(s < 0 for s in seeds):
        raise ValueError(f"--seeds must be non-negative integers, got {seeds}")
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeated:
        raise ValueError(
            f"--seeds: {' '.join(map(str, repeated))} given more than once; a repeated seed "
            "is the same episode again and makes the interval falsely narrow"
        )
    return seeds


def _paper_gain_policies() -> set[str] | None:
    """Policies with printed gains for ``--preset paper`` (None: the baselines are absent)."""
    try:
        from baselines.registry import PAPER_GAINS
    except ImportError:
        return None
    return set(PAPER_GAINS)


def _check_flags(args: argparse.Namespace) -> None:
    """Refuse flags that do not go together, so none is ignored silently."""
    if args.leaderboard:
        given = [
            flag
            for flag, value in (
                ("--json", args.json),
                ("--plot", args.plot),
                ("--policy", args.policy),
            )
            if value is not None
        ]
        if given:
            raise ValueError(
                f"--leaderboard does not take {'/'.join(given)}: it scores every policy "
                "(choose them with --policies) and writes its files into --out"
            )
    else:
        if args.policies:
            raise ValueError("--policies goes with --leaderboard; for one policy use --policy")
        if args.out is not None:
            raise ValueError(
                "--out goes with --leaderboard; for one policy use --json PATH or --plot DIR"
            )
    if args.preset == "paper":
        with_gains = _paper_gain_policies()
        if args.leaderboard:
            chosen = list(args.policies or [])
            if not chosen:
                raise ValueError(
                    "--leaderboard --preset paper needs --policies: the paper prints gains "
                    f"only for {', '.join(sorted(with_gains or []))}"
                )
        else:
            chosen = [args.policy or DEFAULT_POLICY]
        lacking = [n for n in chosen if with_gains is not None and n not in with_gains]
        if lacking:
            raise ValueError(
                f"--preset paper: the paper prints no gains for {', '.join(lacking)}; "
                f"it has gains for {', '.join(sorted(with_gains or []))}"
            )


def _check_outputs(args: argparse.Namespace) -> None:
    """Fail now, not after the evaluation, if an output cannot be written."""
    if args.json is not None:
        check_output_file(args.json)
    if args.plot is not None:
        check_output_dir(args.plot)
    if args.leaderboard:
        check_output_dir(args.out)


def _memory_available() -> int | None:
    """Bytes of memory available now (Linux ``MemAvailable``), None if unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _check_memory(scenarios: Sequence[Any], seeds: Sequence[int], figures: bool) -> None:
    """Estimate the traces of the largest scenario before allocating them."""
    available = _memory_available()
    if available is None:
        return
    for spec in scenarios:
        steps = max(1, round(spec.duration / spec.plant.dt))
        need = steps * len(seeds) * TRACE_BYTES_PER_STEP * (2 if figures else 1)
        if need > MEMORY_SHARE * available:
            raise ValueError(
                f"scenario {spec.name!r}: {steps} steps × {len(seeds)} seeds need about "
                f"{need / 2**30:.1f} GiB of traces, more than the {available / 2**30:.1f} GiB "
                "available; use fewer seeds or a shorter duration / longer dt"
            )


def error_message(exc: BaseException) -> str:
    """One line for ``error: ...``: the first line of the message, without its own 'Error:'."""
    text = str(exc).strip() or type(exc).__name__
    line = text.splitlines()[0].strip()
    while line.lower().startswith("error:"):
        line = line[len("error:") :].strip()
    return line or type(exc).__name__


def _is_user_policy(name: str) -> bool:
    """A user's controller, ``package.module:attribute`` (loaded by the policy factory)."""
    return ":" in name


def _probe_policy(make_policy: PolicyFactory, name: str, spec: Any, seed: int) -> None:
    """Build a user policy and run it on one observation, so a broken one fails up front."""
    import numpy as np
    from gymnasium.vector import AutoresetMode

    from cable_env.vector_env import CableRobotVectorEnv

    policy = make_policy(name, spec.nominal, spec.plant.dt, true_params=spec.plant)
    envs = CableRobotVectorEnv(1, scenario=spec, autoreset_mode=AutoresetMode.DISABLED)
    try:
        obs, info = envs.reset(seed=[seed])
        policy.reset(1)
        action = np.asarray(
            policy.predict(obs, deterministic=True, episode_start=np.ones(1, bool), info=info)
        )
    finally:
        envs.close()
    if action.shape != (1, 4) or not np.isfinite(action).all():
        raise ValueError(f"policy {name!r}: its first action is not 4 finite tensions")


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


def _audits(scenarios: Sequence[Any], seeds: Sequence[int]) -> dict[str, Any]:
    """The audit of each scenario on the evaluation seeds: once, shared by every policy."""
    from cable_env.bench.audit import audit_scenario

    return {spec.name: audit_scenario(spec, seeds) for spec in scenarios}


def _ray_part(make_policy, name, spec, seeds, model, preset, audit, cwd):
    """One (policy, scenario) cell of the leaderboard on a Ray worker: the serial calls."""
    import os

    os.chdir(cwd)  # relative model paths and user modules resolve as on the driver
    policy = make_policy(
        name, spec.nominal, spec.plant.dt, model=model, preset=preset, true_params=spec.plant
    )
    return evaluate(policy, [spec], seeds, audits={spec.name: audit})


def _ray_grid(address, entries, scenarios, seeds, make_policy, args, audits, bar):
    """``--ray``: every (policy, scenario) as a Ray task; ``{policy: {scenario: part}}``."""
    import os

    import ray
    from ray.exceptions import RayError, RayTaskError

    started = not ray.is_initialized()
    if started:
        ray.init(address=None if address == "local" else address, include_dashboard=False)
    try:
        task = ray.remote(_ray_part)
        cells = {}
        for name in entries:
            model = args.model if name == "residual" else None
            for spec in scenarios:
                ref = task.remote(
                    make_policy, name, spec, seeds, model, args.preset, audits[spec.name],
                    os.getcwd(),
                )  # fmt: skip
                cells[ref] = (name, spec.name)
        parts: dict[str, dict[str, Any]] = {name: {} for name in entries}
        pending = list(cells)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                part = ray.get(done[0])
            except RayTaskError as exc:  # the worker's own error, without Ray's traceback
                name, scenario = cells[done[0]]
                raise ValueError(f"scenario {scenario!r} ({name}): {exc.cause}") from None
            except RayError as exc:
                raise ValueError(f"--ray: {type(exc).__name__}: {exc}") from None
            name, scenario = cells[done[0]]
            parts[name][scenario] = part
            if bar is not None:
                bar.update(1)
    finally:
        if started:
            ray.shutdown()
    return parts


def _evaluate_policy(
    name, scenarios, seeds, make_policy, model, preset, bar=None, audits=None, parts=None
):
    """One policy on every scenario, in the layout of :func:`evaluate` plus provenance.

    ``parts`` maps scenario names to :func:`evaluate` results computed elsewhere (the
    Ray workers of ``--ray``); they are combined exactly as the ones computed here.
    """
    result: dict[str, Any] = {
        "policy": name,
        "scenarios": {},
        "per_scenario": {},
        "per_seed": {},
        "overall": {},
    }
    every: list[dict] = []
    labels: list[str] = []
    for spec in scenarios:
        policy = make_policy(
            name, spec.nominal, spec.plant.dt, model=model, preset=preset, true_params=spec.plant
        )
        result["privileged"] = bool(getattr(policy, "privileged", False))
        if hasattr(policy, "provenance"):  # a user's controller: where its code came from
            result["provenance"] = policy.provenance
        try:
            if parts is not None:
                part = parts[spec.name]
            else:
                part = evaluate(policy, [spec], seeds, audits=audits)
        except (ValueError, FloatingPointError) as exc:
            # Name the scenario and the policy (once: a metric's message names the first).
            where, message = f"scenario {spec.name!r}", error_message(exc)
            if message.startswith(where):
                raise ValueError(message.replace(where, f"{where} ({name})", 1)) from exc
            raise ValueError(f"{where} ({name}): {message}") from exc
        for key in ("scenarios", "per_scenario", "per_seed"):
            result[key].update(part[key])
        every.extend(part["per_episode"])
        labels.extend(f"scenario {spec.name!r} seed {s}" for s in seeds)
        if bar is not None:
            bar.update(1)
    result["overall"] = aggregate(every, labels=labels)
    result["episodes"] = len(every)
    return result


def run_evaluate(
    args: argparse.Namespace, make_policy: PolicyFactory, policy_names: Sequence[str]
) -> int:
    """Evaluate one policy or the whole leaderboard; returns the process exit status.

    Everything that can be checked before the work starts is: flags that do not go
    together, seeds, scenarios (files read, names unique, sizes bounded), output paths
    and the memory of the traces. Any refusal is one ``error: ...`` line and status 2.
    """
    try:
        if args.audit:
            return _audit(args)
        _check_flags(args)
        if args.leaderboard:
            args.out = DEFAULT_OUT if args.out is None else args.out
        elif args.policy is None:
            args.policy = DEFAULT_POLICY
        seeds = _seeds(args)
        _check_outputs(args)
        scenarios = _scenarios(args, default_split="test" if args.leaderboard else None)
        _check_memory(scenarios, seeds, figures=args.plot is not None)
        return _run(args, make_policy, list(policy_names))
    except KeyboardInterrupt:
        print("interrupted: files written before stay as they were", file=sys.stderr)
        return 130
    except MemoryError:
        print("error: out of memory; use fewer seeds or shorter scenarios", file=sys.stderr)
        return 2
    except (ValueError, OSError, json.JSONDecodeError) as exc:
        print(f"error: {error_message(exc)}", file=sys.stderr)
        return 2


def _run(args, make_policy: PolicyFactory, names: list[str]) -> int:
    if args.merge is not None:
        return _merge(args)
    seeds = _seeds(args)
    if args.ray and not args.leaderboard:
        raise ValueError("--ray goes with --leaderboard (one policy runs in one process)")
    if args.leaderboard:
        return _leaderboard(args, make_policy, names, seeds)
    if args.policy not in names and not _is_user_policy(args.policy):
        raise ValueError(f"unknown policy {args.policy!r}; available: {', '.join(names)}")
    scenarios = _scenarios(args, default_split=None)
    if _is_user_policy(args.policy):
        _probe_policy(make_policy, args.policy, scenarios[0], seeds[0])
    t0 = time.perf_counter()
    audits = _audits(scenarios, seeds)
    with _progress(len(scenarios), args.policy) as bar:
        result = _evaluate_policy(
            args.policy, scenarios, seeds, make_policy, args.model, args.preset, bar, audits
        )
    result["meta"] = run_meta(seeds, {s.name: scenario_hash(s) for s in scenarios})
    result["meta"]["wall_time_s"] = round(time.perf_counter() - t0, 1)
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
                if name not in names and not _is_user_policy(name):
                    continue
                model = args.model if name == args.policy else None
                policy = make_policy(
                    name,
                    spec.nominal,
                    spec.plant.dt,
                    model=model,
                    preset=args.preset,
                    true_params=spec.plant,
                )
                records[name] = rollout(policy, spec, seeds[:1], record=True).record
            plot_scenario(args.plot, spec.name, records)
        print(f"wrote figures into {args.plot}")
    return 0


def _print_ranking(doc: dict[str, Any]) -> None:
    """The headline of each track that has scenarios, one line per policy."""
    formats = {
        "tracking": (
            ("rmse_ratio_gmean", "RMSE ratio", 1.0, ".3g"),
            ("tv_ratio_gmean", "TV ratio", 1.0, ".3g"),
        ),
        "reaching": (
            ("reach_time_s", "reach [s]", 1.0, ".3g"),
            ("rmse_after_reach_m", "RMSE after [mm]", 1000.0, ".3g"),
        ),
        "survival": (
            ("failure_rate", "failures", 1.0, ".2f"),
            ("max_excursion_m", "max exc. [mm]", 1000.0, ".0f"),
        ),
    }
    for track in TRACKS:
        if not any(e["track"] == track for e in doc["scenarios"].values()):
            continue
        print(f"{track}:")
        for name in doc["ranking"][track]:
            entry = doc["policies"][name]["tracks"][track]
            rank = "-" if entry["rank"] is None else str(entry["rank"])
            cells = "  ".join(
                f"{label} {'-' if entry[key] is None else format(scale * entry[key], fmt):>8}"
                for key, label, scale, fmt in formats[track]
            )
            print(f"  {rank:>2}  {name:<14}  {cells}")


def _leaderboard(args, make_policy: PolicyFactory, names: list[str], seeds: list[int]) -> int:
    scenarios = _scenarios(args, default_split="test")
    entries = [n for n in names if n != "residual" or args.model]
    if args.policies:
        unknown = [n for n in args.policies if n not in names and not _is_user_policy(n)]
        if unknown:
            raise ValueError(f"unknown policy {unknown[0]!r}; available: {', '.join(names)}")
        entries = list(dict.fromkeys(args.policies))
    for name in entries:
        if _is_user_policy(name):
            _probe_policy(make_policy, name, scenarios[0], seeds[0])
    # The aggregates are ratios to msmc and scores between smc and the best privileged
    # policy: a leaderboard of other policies still runs the two references.
    added = [n for n in (REFERENCE, BASELINE) if n not in entries and n in names]
    entries += added
    if added:
        print(f"added the reference policies {', '.join(added)} (the aggregates need them)")
    t0 = time.perf_counter()
    audits = _audits(scenarios, seeds)
    results = {}
    with _progress(len(entries) * len(scenarios), "leaderboard") as bar:
        ray_parts = None
        if args.ray:
            ray_parts = _ray_grid(
                args.ray, entries, scenarios, seeds, make_policy, args, audits, bar
            )
        for name in entries:
            model = args.model if name == "residual" else None
            results[name] = _evaluate_policy(
                name, scenarios, seeds, make_policy, model, args.preset,
                None if args.ray else bar, audits, None if ray_parts is None else ray_parts[name],
            )  # fmt: skip
    meta = run_meta(seeds, {s.name: scenario_hash(s) for s in scenarios})
    meta["episodes_per_policy"] = len(scenarios) * len(seeds)
    meta["scenarios"] = [s.name for s in scenarios]
    meta["preset"] = args.preset
    meta["wall_time_s"] = round(time.perf_counter() - t0, 1)
    doc = leaderboard_doc(results, meta)
    paths = write_leaderboard(args.out, results, meta, doc=doc)
    _print_ranking(doc)
    print(
        f"{len(entries)} policies × {len(scenarios)} scenarios × {len(seeds)} seeds in "
        f"{meta['wall_time_s']} s; wrote {', '.join(str(p) for p in paths)}"
    )
    return 0


def _read_json(path: Any, what: str) -> dict[str, Any]:
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read {what} ({exc.strerror})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: {what} is not JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: {what} is not a JSON object")
    return doc


def _merge_mismatch(board: dict[str, Any], entry: dict[str, Any]) -> str | None:
    """The first way ``entry`` was not scored like ``board``: scenarios, hashes, seeds."""
    want = board["meta"].get("scenario_hashes") or {
        n: e.get("scenario_hash") for n, e in board["scenarios"].items()
    }
    got = entry["meta"].get("scenario_hashes") or {
        n: e.get("scenario_hash") for n, e in entry["scenarios"].items()
    }
    for name, digest in want.items():
        if name not in got:
            return f"it has no result on the leaderboard's scenario {name!r}"
        if got[name] != digest:
            return (
                f"scenario {name!r} differs: hash {str(got[name])[:12]}… against the "
                f"leaderboard's {str(digest)[:12]}…"
            )
    extra = [n for n in got if n not in want]
    if extra:
        return f"scenario {extra[0]!r} is not on the leaderboard"
    seeds, board_seeds = entry["meta"].get("seeds"), board["meta"].get("seeds")
    if seeds != board_seeds:
        return f"seeds {seeds} differ from the leaderboard's {board_seeds}"
    for name, scenario in board["scenarios"].items():
        if entry["scenarios"][name].get("seeds") != scenario.get("seeds"):
            return f"scenario {name!r} was scored on other seeds than the leaderboard's"
    return None


def _merge(args: argparse.Namespace) -> int:
    """``--leaderboard --merge RESULTS``: add one scored policy, recompute the aggregates."""
    import hashlib
    from pathlib import Path

    from cable_env.bench.reporting import results_from_leaderboard

    if not args.leaderboard:
        raise ValueError("--merge goes with --leaderboard (it adds an entry to one)")
    given = [
        f"--{k.replace('_', '-')}"
        for k in ("policies", "scenario", "scenario_file", "split", "seeds", "model", "ray")
        if getattr(args, k, None) not in (None, False)
    ]
    if given:
        raise ValueError(
            f"--merge takes no {'/'.join(given)}: the entry brings its own scenarios and seeds"
        )
    board_path = Path(args.out) / "leaderboard.json"
    if not board_path.is_file():
        raise ValueError(f"--merge: no leaderboard to add to ({board_path} not found)")
    board = _read_json(board_path, "the leaderboard")
    entry = _read_json(args.merge, "the results file")
    missing = [k for k in ("policy", "scenarios", "per_scenario", "per_seed", "overall", "meta")
               if k not in entry]  # fmt: skip
    if missing:
        raise ValueError(
            f"{args.merge}: not a results file of evaluate.py --json (no {missing[0]!r})"
        )
    if not all(k in board for k in ("meta", "scenarios", "policies")):
        raise ValueError(f"{board_path}: not a leaderboard.json (meta, scenarios, policies)")
    needed = ("privileged", "per_scenario", "per_seed", "overall", "episodes")
    for policy, held in board["policies"].items():
        lacking = [k for k in needed if k not in held]
        if lacking:
            raise ValueError(
                f"{board_path}: policy {policy!r} has no {lacking[0]!r} (a leaderboard "
                "written before per-seed values were kept); run it again to merge into it"
            )
    name = str(entry["policy"])
    if name in board["policies"]:
        raise ValueError(f"--merge: policy {name!r} is already on the leaderboard in {args.out}")
    mismatch = _merge_mismatch(board, entry)
    if mismatch is not None:
        raise ValueError(f"--merge: {args.merge} does not match the leaderboard: {mismatch}")
    results = results_from_leaderboard(board)
    results[name] = {
        key: entry[key]
        for key in ("policy", "scenarios", "per_scenario", "per_seed", "overall", "episodes")
        if key in entry
    }
    results[name]["privileged"] = bool(entry.get("privileged", False))
    results[name].setdefault(
        "episodes", sum(int(e.get("episodes", 0)) for e in entry["scenarios"].values())
    )
    if entry.get("provenance") is not None:
        results[name]["provenance"] = entry["provenance"]
    meta = {
        k: v
        for k, v in board["meta"].items()
        if k not in ("reference", "baseline", "bootstrap")  # leaderboard_doc adds them again
    }
    with open(args.merge, "rb") as f:
        digest = hashlib.sha256(f.read()).hexdigest()
    meta["merged"] = [
        *meta.get("merged", []),
        {
            "policy": name,
            "results_file": str(args.merge),
            "sha256": digest,
            "git_sha": entry["meta"].get("git_sha"),
        },
    ]
    doc = leaderboard_doc(results, meta)
    paths = write_leaderboard(args.out, results, meta, doc=doc)
    _print_ranking(doc)
    print(f"merged {name} into {len(results) - 1} policies; wrote {', '.join(map(str, paths))}")
    return 0


# Flags that choose or run a policy: the audit involves none.
_NOT_WITH_AUDIT = ("policy", "leaderboard", "model", "plot", "policies", "out")


def _audit(args: argparse.Namespace) -> int:
    """``--audit``: the reference's capacity margin per scenario and seed, and the tracks."""
    from cable_env.bench.audit import audit_scenario, format_audit_table

    given = [f"--{k}" for k in _NOT_WITH_AUDIT if getattr(args, k, None) not in (None, False)]
    if given:
        raise ValueError(f"--audit involves no policy and takes no {'/'.join(given)}")
    seeds = _seeds(args)
    if args.json is not None:
        check_output_file(args.json)
    scenarios = _scenarios(args, default_split=None)
    t0 = time.perf_counter()
    audits = [audit_scenario(spec, seeds) for spec in scenarios]
    print(
        f"audit (the reference in the true wind, true plant; no controller), seeds "
        f"{' '.join(map(str, seeds))}, {time.perf_counter() - t0:.1f} s"
    )
    print(format_audit_table(audits))
    if args.json:
        result = {
            "scenarios": {
                a.scenario: {
                    "track": a.track,
                    "initial_offset_m": a.initial_offset_m,
                    "audit": a.to_json(),
                }
                for a in audits
            },
            "meta": run_meta(seeds, {s.name: scenario_hash(s) for s in scenarios}),
        }
        write_atomic(args.json, json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0
