"""The leaderboard commands of ``evaluate.py`` (``docs/design.md`` §9, §10): every policy on
the scenarios (serially or as a Ray grid), and ``--merge`` of one scored policy into a
leaderboard already written.

Like :mod:`cable_env.bench.cli`, this module needs neither the baselines nor the
learned agents: the caller's policy factory builds every policy (the registry's of
:mod:`cable_env.bench.policies` from ``evaluate.py``).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cable_env.bench import running, submissions
from cable_env.bench.evaluation import batches, evaluate
from cable_env.bench.policies import assign_models, is_user_policy, learned_names, policy_name
from cable_env.bench.reporting import leaderboard_doc, run_meta, write_leaderboard
from cable_env.bench.scoring import BASELINE, REFERENCE, TRACKS
from cable_env.identity import IDENTITY_VERSION, is_current_hash, scenario_hash

__all__ = ["leaderboard", "merge", "merge_target", "ray_installed"]


def _ray_part(make_policy, name, specs, seeds, model, preset, audits, cwd):
    """One (policy, batch of scenarios) cell of the leaderboard on a Ray worker: the
    serial calls of :func:`~cable_env.bench.running.evaluate_policy` for that batch."""
    import os

    os.chdir(cwd)  # relative model paths and user modules resolve as on the driver
    first = specs[0]
    policy = make_policy(
        name, first.nominal, first.plant.dt, model=model, preset=preset, true_params=first.plant
    )
    return evaluate(policy, specs, seeds, audits=audits)


def _ray_grid(address, entries, scenarios, seeds, make_policy, args, audits, bar, models):
    """``--ray``: every (policy, batch of scenarios) as a Ray task, the batches the serial
    run makes (:func:`~cable_env.bench.evaluation.batches`), so that every robot shares
    its env with the same others; ``{policy: {scenario: ScenarioResult}}``."""
    import os

    import ray
    from ray.exceptions import RayError, RayTaskError

    started = not ray.is_initialized()
    if started:
        ray.init(address=None if address == "local" else address, include_dashboard=False)
    try:
        # One CPU per task, and one thread in it: the compiled kernels (numba) and the
        # solver's pool would otherwise start a thread per core in every worker, and the
        # workers would fight over the cores. The answers do not depend on the count
        # (each robot's work is done whole by one thread).
        task = ray.remote(num_cpus=1, runtime_env={"env_vars": {"NUMBA_NUM_THREADS": "1"}})(
            _ray_part
        )
        cells = {}
        for name in entries:
            model = models.get(name)
            for chunk in batches(scenarios, len(seeds)):
                group = [scenarios[j] for j in chunk]
                ref = task.remote(
                    make_policy, name, group, seeds, model, args.preset,
                    {spec.name: audits[spec.name] for spec in group}, os.getcwd(),
                )  # fmt: skip
                cells[ref] = (name, group)
        parts: dict[str, dict[str, Any]] = {name: {} for name in entries}
        pending = list(cells)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            name, group = cells[done[0]]
            try:
                part = ray.get(done[0])
            except RayTaskError as exc:  # the worker's own error, without Ray's traceback
                raise running.named_error(exc.cause, group, name) from None
            except RayError as exc:
                raise ValueError(f"--ray: {type(exc).__name__}: {exc}") from None
            for result in part.scenarios:
                parts[name][result.name] = result
            if bar is not None:
                bar.update(len(group))
    finally:
        if started:
            ray.shutdown()
    return parts


def _print_ranking(doc: dict[str, Any]) -> None:
    """The ranking headlines of each track that has scenarios, one line per policy."""
    for track in TRACKS:
        if not any(e["track"] == track.name for e in doc["scenarios"].values()):
            continue
        print(f"{track.name}:")
        for name in doc["ranking"][track.name]:
            entry = doc["policies"][name]["tracks"][track.name]
            rank = "-" if entry["rank"] is None else str(entry["rank"])
            cells = "  ".join(
                f"{h.header(short=True)} "
                f"{'-' if entry[h.key] is None else format(h.scale * entry[h.key], h.fmt):>8}"
                for h in track.ranking
            )
            print(f"  {rank:>2}  {name:<14}  {cells}")


def _check_distinct(entries: list[str]) -> None:
    """Refuse two policies whose names in results are one in any letter case."""
    seen: dict[str, str] = {}
    for spec in entries:
        name = policy_name(spec)
        other = seen.setdefault(name.casefold(), spec)
        if other != spec:
            raise ValueError(
                f"--policies {other} and {spec} would both be named {name!r} (letter case "
                "aside) on the leaderboard; give one of them once"
            )


def ray_installed() -> bool:
    """Whether Ray can be imported (checked before any work; it is imported by the grid)."""
    import importlib.util

    try:
        return importlib.util.find_spec("ray") is not None
    except (ImportError, ValueError):
        return False


def leaderboard(
    args: argparse.Namespace,
    make_policy: running.PolicyFactory,
    names: list[str],
    scenarios: list[Any],
    seeds: list[int],
    ladders: Sequence[Any] = (),
) -> int:
    """``--leaderboard``: every chosen policy on ``scenarios`` × ``seeds``, files in --out
    (``ladders``: the ladders whose levels are among ``scenarios``).

    Each ``--model`` goes to the learned policy it is a model of (:func:`assign_models`);
    a learned policy is on the leaderboard when it has one."""
    models = assign_models(args.model)
    learned = learned_names()
    entries = [n for n in names if n not in learned or n in models]
    if args.policies:
        unknown = [n for n in args.policies if n not in names and not is_user_policy(n)]
        if unknown:
            raise ValueError(f"unknown policy {unknown[0]!r}; available: {', '.join(names)}")
        entries = list(dict.fromkeys(args.policies))
    _check_distinct(entries)
    for name in entries:
        if is_user_policy(name):
            running.probe_policy(make_policy, name, scenarios[0], seeds[0])
    # The aggregates are ratios to msmc and scores between smc and the best privileged
    # policy: a leaderboard of other policies still runs the two references.
    added = [n for n in (REFERENCE, BASELINE) if n not in entries and n in names]
    entries += added
    if added:
        print(f"added the reference policies {', '.join(added)} (the aggregates need them)")
    t0 = time.perf_counter()
    audits = running.audits(scenarios, seeds)
    results = {}
    with running.progress(len(entries) * len(scenarios), "leaderboard") as bar:
        ray_parts = None
        if args.ray:
            ray_parts = _ray_grid(
                args.ray, entries, scenarios, seeds, make_policy, args, audits, bar, models
            )
        for name in entries:
            model = models.get(name)
            result = running.evaluate_policy(
                name, scenarios, seeds, make_policy, model, args.preset,
                None if args.ray else bar, audits, None if ray_parts is None else ray_parts[name],
                ladders=ladders,
            )  # fmt: skip
            results[result.policy] = result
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
        if not is_current_hash(digest):
            return (
                f"the leaderboard's hash of scenario {name!r} ({str(digest)[:12]}…) is of an "
                f"older scenario identity than this version's (v{IDENTITY_VERSION}); "
                "regenerate the leaderboard with evaluate.py --leaderboard"
            )
        if not is_current_hash(got[name]):
            return (
                f"its hash of scenario {name!r} ({str(got[name])[:12]}…) is of an older "
                f"scenario identity than this version's (v{IDENTITY_VERSION}); score it "
                "again with this version of evaluate.py"
            )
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
        if entry["scenarios"].get(name, {}).get("seeds") != scenario.get("seeds"):
            return f"scenario {name!r} was scored on other seeds than the leaderboard's"
    return None


def _builtin_privileged(make_policy: running.PolicyFactory, name: str) -> bool:
    """Whether the registered policy ``name`` is privileged, from the registry itself.

    A policy that cannot be built without a trained model (``residual``) is a learned
    residual on an observation-only law: not privileged.
    """
    from cable_env.sim.params import PlantParams

    plant = PlantParams()
    try:
        policy = make_policy(name, plant, plant.dt, model=None, preset="tuned", true_params=plant)
    except (ValueError, OSError, TypeError):
        return False
    return bool(getattr(policy, "privileged", False))


def merge_target(out: str) -> Path:
    """The ``leaderboard.json`` in ``out`` a merge adds to; refused when there is none."""
    board_path = Path(out) / "leaderboard.json"
    if not board_path.is_file():
        raise ValueError(f"--merge: no leaderboard to add to ({board_path} not found)")
    return board_path


def merge(args: argparse.Namespace, make_policy: running.PolicyFactory, names: list[str]) -> int:
    """``--leaderboard --merge RESULTS``: add one scored policy, recompute the aggregates.

    The entry is scored with the leaderboard's preset (``meta.preset``; a results file of
    another preset is refused, ``--preset`` is not taken). Only its checked per-seed
    values are taken (:mod:`cable_env.bench.submissions`); every aggregate is recomputed.
    A registered policy's ``privileged`` flag comes from the registry, never from the
    file; a user's policy keeps the file's flag (shown with † when set).
    """
    from cable_env.inputs import DEFAULT_TEXT_LIMIT

    if not args.leaderboard:
        raise ValueError("--merge goes with --leaderboard (it adds an entry to one)")
    given = [
        f"--{k.replace('_', '-')}"
        for k in (
            "policies",
            "scenario",
            "scenario_file",
            "ladder",
            "ladder_file",
            "split",
            "seeds",
            "model",
            "ray",
        )
        if getattr(args, k, None) not in (None, False)
    ]
    if given:
        raise ValueError(
            f"--merge takes no {'/'.join(given)}: the entry brings its own scenarios and seeds"
        )
    board_path = merge_target(args.out)
    # Everything is read once and checked before anything is computed: the results file
    # is a claim (docs/security.md), and every aggregate is recomputed from checked values.
    board, _ = submissions.read_json(board_path, "leaderboard", DEFAULT_TEXT_LIMIT)
    entry, digest = submissions.read_json(args.merge, "results file")
    taken = submissions.check_board_layout(board, str(board_path))
    submissions.check_entry_layout(entry, str(args.merge))
    name = submissions.check_entry_name(entry["policy"], taken, names, str(args.merge))
    mismatch = _merge_mismatch(board, entry)
    if mismatch is not None:
        raise ValueError(f"--merge: {args.merge} does not match the leaderboard: {mismatch}")
    board_preset, entry_preset = board["meta"].get("preset"), entry["meta"].get("preset")
    if board_preset is not None and entry_preset is not None and entry_preset != board_preset:
        raise ValueError(
            f"--merge: {args.merge} was scored with --preset {entry_preset}, the leaderboard "
            f"in {args.out} with --preset {board_preset}"
        )
    privileged = _builtin_privileged(make_policy, name) if name in names else None
    scored = submissions.entry_result(entry, board, name, privileged, str(args.merge))
    results = submissions.board_results(board, str(board_path))
    results[name] = scored
    meta = {
        k: v
        for k, v in board["meta"].items()
        if k not in ("reference", "baseline", "bootstrap")  # leaderboard_doc adds them again
    }
    if not isinstance(meta.get("merged", []), list):
        raise ValueError(f"{board_path}: meta.merged is not a list of merged entries")
    meta["merged"] = [
        *meta.get("merged", []),
        {
            "policy": name,
            "results_file": str(args.merge),
            "sha256": digest,
            "git_sha": submissions.entry_git_sha(entry),
        },
    ]
    doc = leaderboard_doc(results, meta)
    paths = write_leaderboard(args.out, results, meta, doc=doc)
    _print_ranking(doc)
    print(f"merged {name} into {len(results) - 1} policies; wrote {', '.join(map(str, paths))}")
    return 0
