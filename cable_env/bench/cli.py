"""What ``evaluate.py`` does once its arguments are parsed (``docs/design.md`` §10): the
flags, their checks and the dispatch, and the run of one policy (table, JSON, figures).

The leaderboard, ``--merge`` and ``--ray`` are in :mod:`cable_env.bench.board`, the
audit command in :mod:`cable_env.bench.audit_command`, the run of one policy on every
scenario in :mod:`cable_env.bench.running`. Policies are built by the registry of
:mod:`cable_env.bench.policies` (a caller may hand in another factory and list of
names). The scenarios and seeds are parsed once per command and handed down.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import sys
import time
from collections.abc import Sequence
from typing import Any

from cable_env.bench import policies
from cable_env.bench.commandline import OneLineParser, error_message
from cable_env.bench.evaluation import DEFAULT_SEEDS, rollout
from cable_env.bench.files import check_output_dir, check_output_file
from cable_env.bench.memory import memory_available as _memory_available
from cable_env.bench.reporting import (
    format_ladders,
    format_table,
    plot_scenario,
    run_meta,
    write_atomic,
)
from cable_env.bench.running import PolicyFactory, audits, evaluate_policy, probe_policy, progress
from cable_env.bench.stress import LadderInfo
from cable_env.identity import scenario_hash
from cable_env.inputs import FolderLock, LockedError
from cable_env.ladders import (
    Ladder,
    get_ladder,
    ladder_names,
    load_ladder,
    read_scenario_file,
)
from cable_env.scenarios import (
    DEFAULT_SCENARIO,
    episode_steps,
    resolve_scenario,
    scenario_names,
)

__all__ = ["build_parser", "run_evaluate"]

FIGURE_POLICIES = ("smc", "msmc")  # the paper's comparison, drawn beside the evaluated policy


DEFAULT_POLICY = "msmc"
DEFAULT_PRESET = "tuned"
DEFAULT_OUT = "leaderboard"
# Bytes a rollout keeps per robot and control step (19 float64 trace values and a flag,
# see ``evaluation.rollout``), doubled for the figures' recorded runs.
TRACE_BYTES_PER_STEP = 160
MEMORY_SHARE = 0.8  # of the memory available now that one evaluation may plan to use


def build_parser(description: str) -> argparse.ArgumentParser:
    """The ``evaluate.py`` flags; list-valued flags accumulate when repeated."""
    p = OneLineParser(description=description)
    p.add_argument("--policy", default=None, help=f"policy to evaluate (default: {DEFAULT_POLICY})")
    p.add_argument(
        "--preset",
        default=None,
        choices=["tuned", "paper"],
        help=f"gain preset of the classical controllers (default: {DEFAULT_PRESET}; "
        "--merge takes the leaderboard's)",
    )
    # "extend": a repeated flag adds to the list (one --scenario-file per file works).
    p.add_argument(
        "--scenario", nargs="+", action="extend", metavar="NAME", help="registered scenario names"
    )
    p.add_argument(
        "--scenario-file", nargs="+", action="extend", metavar="PATH", help="scenario TOML files"
    )
    p.add_argument(
        "--ladder",
        nargs="+",
        action="extend",
        metavar="NAME",
        help="built-in ladders (every level)",
    )
    p.add_argument(
        "--ladder-file",
        nargs="+",
        action="extend",
        metavar="PATH",
        help="ladder files: a scenario file with a [ladder] table",
    )
    p.add_argument(
        "--split", choices=["train", "test"], help="every scenario and ladder of a split"
    )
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
    p.add_argument(
        "--model",
        nargs="+",
        action="extend",
        metavar="PATH",
        help="trained model of a learned policy (with --leaderboard: one per learned "
        "policy, each file given to the policy it is a model of)",
    )
    p.add_argument(
        "--trust-pickle",
        action="store_true",
        help="with --model: let its files unpickle (runs their code; docs/security.md)",
    )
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
        help="with --leaderboard: run each policy's batches of scenarios as Ray tasks, on a "
        "local Ray or the cluster at ADDRESS (e.g. auto); the results are the serial run's",
    )
    return p


def _scenarios(args: argparse.Namespace, default_split: str | None) -> tuple[list, list]:
    """The scenarios asked for, ladder levels included, and the ladders.

    Names are looked up; ``--scenario-file`` and ``--ladder-file`` paths are read (a
    scenario file with a ``[ladder]`` table is a ladder). A split is its scenarios and
    its ladders.

    Raises:
        ValueError: ``--split`` given with scenarios or ladders, an unknown name, a bad
            file, or two scenarios or ladders of the same name (their results would
            overwrite each other).
    """
    names = list(args.scenario or [])
    paths = list(args.scenario_file or [])
    ladder_given = list(getattr(args, "ladder", None) or [])
    ladder_paths = list(getattr(args, "ladder_file", None) or [])
    if args.split and (names or paths or ladder_given or ladder_paths):
        raise ValueError(
            "give --split or --scenario/--scenario-file/--ladder/--ladder-file, not both"
        )
    nothing = not (names or paths or ladder_given or ladder_paths)
    split = args.split or (default_split if nothing else None)
    if split:
        names, ladder_given = scenario_names(split), ladder_names(split)
    elif nothing:
        names = [DEFAULT_SCENARIO]
    # Every --scenario-file is a file, whatever its suffix (--scenario takes names, and
    # .toml paths as it always has).
    chosen = [(resolve_scenario(n), f"--scenario {n}") for n in names]
    # A ladder's level named on its own is a standalone scenario: the audit gives its track.
    chosen = [
        (dataclasses.replace(spec, ladder=None) if getattr(spec, "ladder", None) else spec, where)
        for spec, where in chosen
    ]
    ladders: list[tuple[Ladder, str]] = [(get_ladder(n), f"--ladder {n}") for n in ladder_given]
    for path in paths:
        spec = read_scenario_file(path)
        (ladders if isinstance(spec, Ladder) else chosen).append((spec, str(path)))
    ladders += [(load_ladder(path), str(path)) for path in ladder_paths]
    seen: dict[str, str] = {}
    for lad, where in ladders:
        if lad.name in seen:
            raise ValueError(
                f"ladder name {lad.name!r} is given twice ({seen[lad.name]} and {where}); "
                "results are keyed by name, so every ladder needs its own"
            )
        seen[lad.name] = where
    chosen += [(level, where) for lad, where in ladders for level in lad.scenarios]
    # Letter case aside: "Paper" beside "paper" would share their figures' file names on a
    # case-insensitive file system, and reads as one scenario twice.
    origin: dict[str, tuple[str, str]] = {}
    for spec, where in chosen:
        key = spec.name.casefold()
        if key in origin:
            first, place = origin[key]
            raise ValueError(
                f"scenario name {spec.name!r} is given twice ({place} and {where}); "
                "results are keyed by name, so every scenario needs its own"
                + ("" if first == spec.name else f" (it differs from {first!r} only in case)")
            )
        origin[key] = (spec.name, where)
    return [spec for spec, _ in chosen], [LadderInfo.of(lad) for lad, _ in ladders]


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


# Flags that name a file or folder: an empty one would be the current folder.
PATH_FLAGS = ("json", "plot", "out", "merge", "model", "scenario_file")


def _check_paths(args: argparse.Namespace) -> None:
    """Refuse an empty path (to the OS it is the current folder, never what was meant)."""
    for key in PATH_FLAGS:
        value = getattr(args, key, None)
        for path in value if isinstance(value, list) else [value]:
            if isinstance(path, str) and not path.strip():
                flag = f"--{key.replace('_', '-')}"
                raise ValueError(f"{flag} {path!r}: the path is empty; name a file or folder")


def _check_flags(args: argparse.Namespace) -> None:
    """Refuse flags that do not go together, so none is ignored silently."""
    if args.merge is not None:
        if not args.leaderboard:
            raise ValueError("--merge goes with --leaderboard (it adds an entry to one)")
        if args.preset is not None:
            raise ValueError(
                "--merge takes no --preset: the entry is scored with the leaderboard's "
                "preset (its meta), and a results file of another preset is refused"
            )
        return
    if args.ray and not args.leaderboard:
        raise ValueError("--ray goes with --leaderboard (one policy runs in one process)")
    if args.ray:
        from cable_env.bench.board import ray_installed

        if not ray_installed():
            raise ValueError(
                "--ray needs Ray, which is not installed: pip install -e '.[sweep]' "
                "(or run the leaderboard without --ray)"
            )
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
        with_gains = policies.preset_names("paper")
        if args.leaderboard:
            chosen = list(args.policies or [])
            if not chosen:
                raise ValueError(
                    "--leaderboard --preset paper needs --policies: the paper prints gains "
                    f"only for {', '.join(sorted(with_gains))}"
                )
        else:
            chosen = [args.policy or DEFAULT_POLICY]
        lacking = [n for n in chosen if n not in with_gains]
        if lacking:
            raise ValueError(
                f"--preset paper: the paper prints no gains for {', '.join(lacking)}; "
                f"it has gains for {', '.join(sorted(with_gains))}"
            )


def _check_outputs(args: argparse.Namespace) -> None:
    """Fail now, not after the evaluation, if an output cannot be written."""
    if args.json is not None:
        check_output_file(args.json)
    if args.plot is not None:
        check_output_dir(args.plot)
    if args.leaderboard:
        check_output_dir(args.out)


def _check_memory(scenarios: Sequence[Any], seeds: Sequence[int], figures: bool) -> None:
    """Estimate the traces of the largest scenario before allocating them."""
    available = _memory_available()
    if available is None:
        return
    for spec in scenarios:
        steps = episode_steps(spec.duration, spec.plant.dt)
        need = steps * len(seeds) * TRACE_BYTES_PER_STEP * (2 if figures else 1)
        limit = MEMORY_SHARE * available
        if need > limit:
            raise ValueError(
                f"scenario {spec.name!r}: {steps} steps × {len(seeds)} seeds need about "
                f"{need / 2**30:.1f} GiB of traces, more than the {limit / 2**30:.1f} GiB a run "
                f"may use ({100 * MEMORY_SHARE:.0f} % of the {available / 2**30:.1f} GiB "
                "available); use fewer seeds or a shorter duration / longer dt"
            )


def run_evaluate(
    args: argparse.Namespace,
    make_policy: PolicyFactory = policies.make_policy,
    policy_names: Sequence[str] | None = None,
) -> int:
    """Evaluate one policy or the whole leaderboard; returns the process exit status.

    ``policy_names`` defaults to the registered ones (read only when a command needs them).

    Everything that can be checked before the work starts is: flags that do not go
    together, seeds, scenarios (files read, names unique, sizes bounded), output paths
    and the memory of the traces. Any refusal is one ``error: ...`` line and status 2.
    """
    try:
        from cable_env.bench import audit_command  # inside: a Ctrl-C here is status 130 too

        _check_paths(args)
        # Only with the flag: a stand-in factory need not know the keyword.
        if getattr(args, "trust_pickle", False):
            if args.model is None:
                raise ValueError("--trust-pickle goes with --model (it is about model files)")
            make_policy = functools.partial(make_policy, trust_pickle=True)
        if args.audit:
            audit_command.check_audit_flags(args)
            seeds = _seeds(args)
            if args.json is not None:
                check_output_file(args.json)
            scenarios, ladders = _scenarios(args, default_split=None)
            return audit_command.run_audit(args, scenarios, seeds, ladders)
        _check_flags(args)
        if args.model is not None and len(args.model) > 1 and not args.leaderboard:
            raise ValueError(
                "--model: one policy takes one model; several go with --leaderboard, "
                "one per learned policy"
            )
        if args.leaderboard:
            args.out = DEFAULT_OUT if args.out is None else args.out
        elif args.policy is None:
            args.policy = DEFAULT_POLICY
        if args.merge is not None:  # the entry brings its scenarios, seeds and preset
            _check_outputs(args)
            return _run(args, make_policy, _names(policy_names), [], [], [])
        args.preset = DEFAULT_PRESET if args.preset is None else args.preset
        seeds = _seeds(args)
        _check_outputs(args)
        scenarios, ladders = _scenarios(args, default_split="test" if args.leaderboard else None)
        _check_memory(scenarios, seeds, figures=args.plot is not None)
        return _run(args, make_policy, _names(policy_names), scenarios, seeds, ladders)
    except KeyboardInterrupt:
        return interrupted()
    except MemoryError:
        print("error: out of memory; use fewer seeds or shorter scenarios", file=sys.stderr)
        return 2
    except (ValueError, OSError, LockedError) as exc:
        print(f"error: {error_message(exc)}", file=sys.stderr)
        return 2


def interrupted() -> int:
    """After a Ctrl-C: say so and return 130, whatever further Ctrl-Cs arrive.

    Further SIGINTs are ignored from here on: a second Ctrl-C during the message, the
    clean-up or the interpreter's exit would otherwise end the process by the signal
    instead of with status 130.
    """
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    print("interrupted: files written before stay as they were", file=sys.stderr)
    return 130


def _names(given: Sequence[str] | None) -> list[str]:
    return policies.policy_names() if given is None else list(given)


def _run(
    args: argparse.Namespace,
    make_policy: PolicyFactory,
    names: list[str],
    scenarios: list[Any],
    seeds: list[int],
    ladders: list[LadderInfo],
) -> int:
    """Dispatch a checked command; ``scenarios`` (ladder levels included), ``seeds`` and
    ``ladders`` are parsed already."""
    from cable_env.bench import board

    if args.merge is not None or args.leaderboard:
        if args.merge is not None:
            board.merge_target(args.out)  # no folder is made (for its lock) to refuse in
        # One writer per leaderboard folder: a second run or merge is refused at once,
        # naming the first one's PID, instead of one of their entries being lost.
        with FolderLock(args.out, "the leaderboard folder"):
            if args.merge is not None:
                return board.merge(args, make_policy, names)
            return board.leaderboard(args, make_policy, names, scenarios, seeds, ladders)
    if args.policy not in names and not policies.is_user_policy(args.policy):
        raise ValueError(f"unknown policy {args.policy!r}; available: {', '.join(names)}")
    if policies.is_user_policy(args.policy):
        probe_policy(make_policy, args.policy, scenarios[0], seeds[0])
    model = args.model[0] if args.model else None
    t0 = time.perf_counter()
    shared = audits(scenarios, seeds)
    with progress(len(scenarios), args.policy) as bar:
        result = evaluate_policy(
            args.policy, scenarios, seeds, make_policy, model, args.preset, bar, shared,
            ladders=ladders,
        )  # fmt: skip
    meta = run_meta(seeds, {s.name: scenario_hash(s) for s in scenarios})
    meta["preset"] = args.preset
    meta["wall_time_s"] = round(time.perf_counter() - t0, 1)
    result = dataclasses.replace(result, meta=meta)
    print(
        f"policy {args.policy} ({args.preset} gains), seeds {' '.join(map(str, seeds))}, "
        f"{result.episodes} episodes, {time.perf_counter() - t0:.1f} s"
    )
    print(format_table(result))
    if ladders:
        print(format_ladders(result))
    if args.json:
        write_atomic(args.json, json.dumps(result.to_json(), indent=2) + "\n")
        print(f"wrote {args.json}")
    if args.plot:
        # The standalone scenarios; ladder levels only when the run is ladders alone.
        for spec in [s for s in scenarios if not getattr(s, "ladder", None)] or scenarios:
            records = {}
            for name in dict.fromkeys([*FIGURE_POLICIES, args.policy]):
                if name not in names and not policies.is_user_policy(name):
                    continue
                policy = make_policy(
                    name,
                    spec.nominal,
                    spec.plant.dt,
                    model=model if name == args.policy else None,
                    preset=args.preset,
                    true_params=spec.plant,
                )
                records[name] = rollout(policy, spec, seeds[:1], record=True).record
            plot_scenario(args.plot, spec.name, records)
        print(f"wrote figures into {args.plot}")
    return 0
