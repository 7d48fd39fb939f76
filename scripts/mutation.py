"""Mutation testing of the core modules with cosmic-ray, one module and one mutant at a time.

    python scripts/mutation.py --list                        # mutants per module, no run
    python scripts/mutation.py --modules observer geometry   # run two modules
    python scripts/mutation.py                               # every core module (hours)

cosmic-ray mutates the source file on disk and runs a test command per mutant, which
suits the numba modules: the compiled kernels see the mutated source. (mutmut 3 instead
rewrites every function into a Python trampoline, which numba cannot compile.) Because
the files are edited in place, everything runs in a private copy of the tree (the files
git tracks plus untracked, non-ignored ones) under ``--workdir``; the checkout itself
is never touched.

Each mutant's tests get a fresh ``NUMBA_CACHE_DIR``, seeded with a copy of the cache
compiled once from the unmutated copy. That seed is only an accelerator: the kernel
cache stamps every compiled function with a digest of all physics sources
(``cable_env/_kernel_cache.py``, proved by ``tests/test_kernel_cache.py``), so a mutant
of a physics file recompiles every kernel, while a mutant of a pure-Python module
(observer, controllers, metrics, evaluation, …) loads the unchanged kernels.

By default the operators that only produce type errors on float arithmetic (bitwise
and shift replacements) and the decorator removal (dropping ``@njit`` changes speed,
not results) are left out; ``--all-operators`` keeps them. Results, the survivors'
diffs and a score table go to ``--workdir``/``mutation-report.md``; the table is also
printed. The mutation score is killed / (killed + survived); mutants that time out
count as killed (cosmic-ray's convention).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent  # cosmic-ray's console scripts live beside python


@dataclass(frozen=True)
class Target:
    """A module to mutate and the tests that guard it."""

    path: str  # relative to the repository root
    tests: tuple[str, ...]  # pytest arguments (files, ``-k`` expressions)


TARGETS = {
    "dynamics": Target(
        "cable_env/dynamics.py",
        (
            "tests/test_physics.py",
            "tests/test_seams.py",
            "-k",
            "physics or solve_ivp or cable or static",
        ),
    ),
    "wind": Target(
        "cable_env/wind.py", ("tests/test_wind.py", "tests/test_seams.py", "-k", "wind or gust")
    ),
    # geometry is plain numpy, but part of the kernel stamp: tests that call no compiled
    # code keep its mutants from recompiling every kernel.
    "geometry": Target(
        "cable_env/geometry.py",
        (
            "tests/test_physics.py",
            "tests/test_baselines.py",
            "tests/test_seams.py",
            "-k",
            "jacobian or geometry or (observer and not paper)",
        ),
    ),
    "allocation": Target(
        "cable_env/allocation.py",
        (
            "tests/test_allocation.py",
            "tests/test_physics.py",
            "tests/test_seams.py",
            "-k",
            "static or alloc or cable or bounded or feasible",
        ),
    ),
    "observer": Target(
        "baselines/observer.py",
        ("tests/test_baselines.py", "tests/test_seams.py", "-k", "observer"),
    ),
    "controllers": Target(
        "baselines/controllers.py",
        (
            "tests/test_baselines.py",
            "tests/test_seams.py",
            "-k",
            "baselines or msmc",
        ),
    ),
    "metrics": Target(
        "cable_env/bench/metrics.py", ("tests/test_metrics.py", "tests/test_evaluator_seams.py")
    ),
    "evaluation": Target(
        "cable_env/bench/evaluation.py",
        ("tests/test_metrics.py", "tests/test_evaluator_seams.py", "tests/test_cli.py"),
    ),
    "residual": Target("agents/residual.py", ("tests/test_agents.py",)),
    "audit": Target("cable_env/bench/audit.py", ("tests/test_audit.py", "tests/test_capacity.py")),
    "scoring": Target("cable_env/bench/scoring.py", ("tests/test_scoring.py",)),
}

# Operators whose mutants on float code are type errors, or change speed but not results.
EXCLUDED_OPERATORS = (
    r"core/ReplaceBinaryOperator_.*_(BitOr|BitAnd|BitXor|LShift|RShift)",
    r"core/ReplaceBinaryOperator_(BitOr|BitAnd|BitXor|LShift|RShift)_.*",
    r"core/RemoveDecorator",
)


def copy_tree(dest: Path) -> None:
    """Copy the files git knows (tracked, plus untracked non-ignored) into ``dest``."""
    listed = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
        cwd=ROOT,
        capture_output=True,
        check=True,
    ).stdout.split(b"\0")
    for raw in listed:
        if not raw:
            continue
        rel = Path(raw.decode())
        src = ROOT / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


def test_env(workdir: Path, cache_dir: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(workdir)  # the copy wins over the editable install
    env["NUMBA_CACHE_DIR"] = str(cache_dir)
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def pytest_command(tests: tuple[str, ...]) -> list[str]:
    return [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests]


def run_tests(workdir: Path, seed_cache: Path, tests: list[str]) -> int:
    """Run ``tests`` in ``workdir`` with a fresh cache dir seeded from ``seed_cache``."""
    fresh = Path(tempfile.mkdtemp(prefix="numba-", dir=workdir.parent))
    try:
        if seed_cache.is_dir():
            shutil.copytree(seed_cache, fresh, dirs_exist_ok=True)
        return subprocess.run(
            pytest_command(tuple(tests)),
            cwd=workdir,
            env=test_env(workdir, fresh),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            check=False,
        ).returncode
    finally:
        shutil.rmtree(fresh, ignore_errors=True)


def cosmic(*args: str, cwd: Path, capture: bool = False) -> str:
    done = subprocess.run(
        [str(BIN / "cosmic-ray"), *args],
        cwd=cwd,
        capture_output=capture,
        text=True,
        check=False,
    )
    if done.returncode != 0:
        detail = (done.stderr or "")[-500:] if capture else ""
        raise SystemExit(f"error: cosmic-ray {args[0]} failed (exit {done.returncode}) {detail}")
    return done.stdout or ""


def write_config(workdir: Path, name: str, target: Target, timeout: float, all_ops: bool) -> Path:
    test_command = shlex.join(
        [
            sys.executable,
            str(Path(__file__).resolve()),
            "_run-tests",
            "--workdir",
            str(workdir),
            "--",
            *target.tests,
        ]
    )
    excluded = [] if all_ops else list(EXCLUDED_OPERATORS)
    lines = [
        "[cosmic-ray]",
        f'module-path = "{target.path}"',
        f"timeout = {timeout}",
        "excluded-modules = []",
        f"test-command = {json.dumps(test_command)}",
        "",
        "[cosmic-ray.distributor]",
        'name = "local"',
        "",
        "[cosmic-ray.filters.operators-filter]",
        f"exclude-operators = {json.dumps(excluded)}",
        "",
    ]
    path = workdir / f"cosmic-ray-{name}.toml"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def session_rows(workdir: Path, session: Path) -> list[tuple[dict, dict | None]]:
    out = cosmic("dump", str(session), cwd=workdir, capture=True)
    return [tuple(json.loads(line)) for line in out.splitlines() if line.strip()]


def init_session(workdir: Path, name: str, config: Path) -> Path:
    session = workdir / f"session-{name}.sqlite"
    session.unlink(missing_ok=True)
    cosmic("init", str(config), str(session), cwd=workdir)
    # Mark excluded operators and lines tagged ``# pragma: no mutate`` as skipped.
    subprocess.run(
        [str(BIN / "cr-filter-operators"), str(session), str(config)], cwd=workdir, check=True
    )
    subprocess.run([str(BIN / "cr-filter-pragma"), str(session)], cwd=workdir, check=True)
    return session


def sample_session(session: Path, fraction: float, seed: int) -> None:
    """Keep a seeded random ``fraction`` of the pending mutants; mark the rest skipped.

    The physics modules have thousands of mutants, each a full recompilation: a sample
    gives an unbiased estimate of their score in a fraction of the time.
    """
    import random

    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import WorkerOutcome, WorkResult

    rng = random.Random(seed)
    with use_db(str(session), WorkDB.Mode.open) as db:
        for item in sorted(db.pending_work_items, key=lambda w: w.job_id):
            if rng.random() >= fraction:
                result = WorkResult(output="not sampled", worker_outcome=WorkerOutcome.SKIPPED)
                db.set_result(item.job_id, result)


def pending(rows) -> int:
    return sum(1 for _, result in rows if result is None)


def summarise(rows) -> dict:
    killed = survived = skipped = incompetent = 0
    survivors = []
    for item, result in rows:
        if result is None:
            continue
        if result["worker_outcome"] == "skipped":
            skipped += 1
        elif result["test_outcome"] == "survived":
            survived += 1
            survivors.append((item, result))
        elif result["test_outcome"] == "incompetent":
            incompetent += 1
        else:
            killed += 1
    scored = killed + survived
    return {
        "killed": killed,
        "survived": survived,
        "skipped": skipped,
        "incompetent": incompetent,
        "score": killed / scored if scored else float("nan"),
        "survivors": survivors,
    }


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "_run-tests":  # cosmic-ray's test command, one mutant
        parser = argparse.ArgumentParser(prog="mutation.py _run-tests")
        parser.add_argument("--workdir", type=Path, required=True)
        parser.add_argument("tests", nargs="*")
        args = parser.parse_args(argv[1:])
        return run_tests(args.workdir, args.workdir.parent / "seed-cache", args.tests)

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--modules", nargs="+", default=list(TARGETS), metavar="NAME")
    parser.add_argument(
        "--workdir",
        type=Path,
        default=Path(tempfile.gettempdir()) / "cable-mutation",
        help="scratch folder: the copy of the tree, sessions, caches, report",
    )
    parser.add_argument("--timeout", type=float, default=600.0, help="s per mutant's tests")
    parser.add_argument("--list", action="store_true", help="count mutants, run nothing")
    parser.add_argument("--all-operators", action="store_true")
    parser.add_argument(
        "--sample",
        type=float,
        default=1.0,
        metavar="FRACTION",
        help="run a seeded random share of each module's mutants (0 < FRACTION <= 1)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of --sample")
    args = parser.parse_args(argv)
    if not 0 < args.sample <= 1:
        print(f"error: --sample must be in (0, 1], got {args.sample}", file=sys.stderr)
        return 2
    unknown = [m for m in args.modules if m not in TARGETS]
    if unknown:
        print(
            f"error: unknown module {unknown[0]!r}; choose from {', '.join(TARGETS)}",
            file=sys.stderr,
        )
        return 2
    base = args.workdir.resolve()
    tree, seed = base / "tree", base / "seed-cache"
    if tree.exists():
        shutil.rmtree(tree)
    tree.mkdir(parents=True)
    copy_tree(tree)

    table = []
    report = ["# Mutation testing report", ""]
    for name in args.modules:
        target = TARGETS[name]
        if not (tree / target.path).is_file():
            print(f"{name}: {target.path} does not exist, skipped")
            continue
        missing = [t for t in target.tests if t.startswith("tests/") and not (tree / t).exists()]
        tests = tuple(t for t in target.tests if t not in missing)
        if missing:
            print(f"{name}: test files not found, left out: {', '.join(missing)}")
        target = Target(target.path, tests)
        config = write_config(tree, name, target, args.timeout, args.all_operators)
        session = init_session(tree, name, config)
        if args.sample < 1:
            sample_session(session, args.sample, args.seed)
        rows = session_rows(tree, session)
        todo = pending(rows)
        if args.list:
            table.append((name, target.path, todo, None, None))
            continue
        # Unmutated baseline: must pass, seeds the kernel cache and times one run.
        shutil.rmtree(seed, ignore_errors=True)
        seed.mkdir()
        start = time.monotonic()
        code = subprocess.run(
            pytest_command(target.tests),
            cwd=tree,
            env=test_env(tree, seed),
            stdout=subprocess.DEVNULL,
            check=False,
        ).returncode
        cold = time.monotonic() - start
        start = time.monotonic()
        run_tests(tree, seed, list(target.tests))
        warm = time.monotonic() - start
        if code != 0:
            print(
                f"error: {name}: the unmutated tests fail (exit {code}); fix them first",
                file=sys.stderr,
            )
            return 1
        print(
            f"{name}: {todo} mutants; baseline {cold:.0f} s cold, {warm:.0f} s warm "
            f"(expect about {todo * warm / 60:.0f} min)",
            flush=True,
        )
        start = time.monotonic()
        cosmic("exec", str(config), str(session), cwd=tree)
        elapsed = time.monotonic() - start
        s = summarise(session_rows(tree, session))
        table.append((name, target.path, s, elapsed, s["score"]))
        report += [f"## {name} ({target.path})", ""]
        report.append(
            f"killed {s['killed']}, survived {s['survived']}, skipped {s['skipped']}, "
            f"incompetent {s['incompetent']}, score {s['score']:.1%}, {elapsed / 60:.1f} min"
        )
        report.append("")
        for item, result in s["survivors"]:
            m = item["mutations"][0]
            report.append(f"### {m['operator_name']} at line {m['start_pos'][0]}")
            report += ["", "```diff", (result.get("diff") or "").strip(), "```", ""]

    if args.list:
        print(f"{'module':<12} {'path':<32} {'mutants':>8}")
        for name, path, todo, _, _ in table:
            print(f"{name:<12} {path:<32} {todo:>8}")
        return 0
    lines = [
        f"{'module':<12} {'killed':>7} {'survived':>9} {'score':>7} {'minutes':>8}",
    ]
    for name, _, s, elapsed, score in table:
        lines.append(
            f"{name:<12} {s['killed']:>7} {s['survived']:>9} {score:>7.1%} {elapsed / 60:>8.1f}"
        )
    print("\n".join(lines))
    (base / "mutation-report.md").write_text(
        "\n".join([*report, "## Scores", "", "```", *lines, "```", ""]), encoding="utf-8"
    )
    print(f"survivors and diffs: {base / 'mutation-report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
