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
cache stamps every compiled function with a digest of the physics folder ``cable_env/sim``
(``cable_env/sim/kernel_cache.py``, proved by ``tests/test_kernel_cache.py``), so a mutant
of a physics file recompiles every kernel, while a mutant of a pure-Python module
(observer, controllers, metrics, evaluation, …) loads the unchanged kernels.

By default the operators that only produce type errors on float arithmetic (bitwise
and shift replacements) and the decorator removal (dropping ``@njit`` changes speed,
not results) are left out; ``--all-operators`` keeps them. Results, the survivors'
diffs and a score table go to ``--workdir``/``mutation-report.md``; the table is also
printed. The mutation score is killed / (killed + survived); mutants that time out
count as killed (cosmic-ray's convention).

The physics modules (dynamics, wind, geometry, allocation) are compiled by numba, and a
recompilation costs 40-130 s per mutant. Their mutants' tests therefore run the kernels
as plain Python (``NUMBA_DISABLE_JIT=1``, 5-60 s per mutant): the same source, the same
float arithmetic. This can only under-count kills (a mutant that numba would refuse to
type is reported as killed under ``--jit``, and may survive as Python), so the score is a
lower bound. ``--jit`` restores compiled runs.

Sessions are kept in ``--workdir``. After adding tests, ``--rerun-survivors`` reruns
only the survivors of the stored sessions against the current tests; the mutated module
must be byte-identical to the one the session was made from (checked by digest). Since
tests are only added, a mutant killed before stays killed, and the table then gives the
score of the whole session.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shlex
import shutil
import signal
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
    # Part of the compiled physics: a mutant's tests run the kernels as Python
    # (NUMBA_DISABLE_JIT=1) unless --jit asks for a recompilation per mutant.
    physics: bool = False


TARGETS = {
    "dynamics": Target(
        "cable_env/sim/dynamics.py",
        (
            "tests/test_dynamics.py",
            "tests/test_dynamics_episode.py",
            "-k",
            "physics or solve_ivp or cable or static",
        ),
        physics=True,
    ),
    "wind": Target(
        "cable_env/sim/wind.py",
        (
            "tests/test_wind_episode.py",
            "tests/test_wind.py",
            "-k",
            # the turbulence statistics (their filters live in turbulence.py) take minutes
            # as Python; the whole-episode seams cover how wind.py adds them to the mean
            "(wind or gust) and not welch and not statistics_across and not generator",
        ),
        physics=True,
    ),
    # geometry is plain numpy, but part of the kernel stamp: tests that call no compiled
    # code keep its mutants from recompiling every kernel.
    "geometry": Target(
        "cable_env/sim/geometry.py",
        (
            "tests/test_dynamics.py",
            "tests/test_baselines.py",
            "tests/test_geometry.py",
            "tests/test_observer.py",
            "-k",
            "jacobian or geometry or (observer and not paper)",
        ),
        physics=True,
    ),
    "allocation": Target(
        "cable_env/sim/allocation.py",
        (
            "tests/test_allocation.py",
            "tests/test_dynamics.py",
            "tests/test_dynamics_episode.py",
            "-k",
            "static or alloc or cable or bounded or feasible",
        ),
        physics=True,
    ),
    "observer": Target(
        "baselines/observer.py",
        ("tests/test_baselines.py", "tests/test_observer.py", "-k", "observer"),
    ),
    "controllers": Target(
        "baselines/controllers.py",
        (
            "tests/test_controllers.py",
            "tests/test_baselines.py",
            "tests/test_controllers_msmc.py",
            "-k",
            "control_laws or baselines or msmc",
        ),
    ),
    "metrics": Target(
        "cable_env/bench/metrics.py", ("tests/test_metrics.py", "tests/test_evaluation.py")
    ),
    "evaluation": Target(
        "cable_env/bench/evaluation.py",
        ("tests/test_metrics.py", "tests/test_evaluation.py", "tests/test_board.py"),
    ),
    "residual": Target(
        "agents/residual.py",
        (
            "tests/test_residual.py",
            "tests/test_agents.py",
            "tests/test_residual_env.py",
            "-k",
            "not smoke or ppo",
        ),
    ),
    # The residual task itself: u = u_MSMC + s·a, its filter, rate limit and reward.
    "residual_env": Target(
        "agents/residual_env.py",
        (
            "tests/test_residual.py",
            "tests/test_residual_env.py",
            "tests/test_smoothness.py",
        ),
    ),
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


def test_env(workdir: Path, cache_dir: Path, interpreted: bool = False) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(workdir)  # the copy wins over the editable install
    env["NUMBA_CACHE_DIR"] = str(cache_dir)
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    if interpreted:
        env["NUMBA_DISABLE_JIT"] = "1"
    return env


def pytest_command(tests: tuple[str, ...]) -> list[str]:
    return [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests]


def run_tests(workdir: Path, seed_cache: Path, tests: list[str], interpreted: bool = False) -> int:
    """Run ``tests`` in ``workdir`` with a fresh cache dir seeded from ``seed_cache``."""
    fresh = Path(tempfile.mkdtemp(prefix="numba-", dir=workdir.parent))
    try:
        if seed_cache.is_dir():
            shutil.copytree(seed_cache, fresh, dirs_exist_ok=True)
        return subprocess.run(
            pytest_command(tuple(tests)),
            cwd=workdir,
            env=test_env(workdir, fresh, interpreted),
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


def write_config(
    workdir: Path, name: str, target: Target, timeout: float, all_ops: bool, interpreted: bool
) -> Path:
    test_command = shlex.join(
        [
            sys.executable,
            # the copy in the tree: editing the checkout's script cannot reach a running job
            str(workdir / "scripts" / "mutation.py"),
            "_run-tests",
            "--workdir",
            str(workdir),
            *(["--interpreted"] if interpreted else []),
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


def source_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def init_session(workdir: Path, session: Path, config: Path) -> None:
    session.unlink(missing_ok=True)
    cosmic("init", str(config), str(session), cwd=workdir)
    # Mark excluded operators and lines tagged ``# pragma: no mutate`` as skipped.
    subprocess.run(
        [str(BIN / "cr-filter-operators"), str(session), str(config)], cwd=workdir, check=True
    )
    subprocess.run([str(BIN / "cr-filter-pragma"), str(session)], cwd=workdir, check=True)


def reopen_survivors(session: Path) -> int:
    """Mark a finished session's surviving mutants pending again; return how many.

    Tests are only ever added, so a mutant the earlier tests killed stays killed: a rerun
    of the survivors against the current tests gives the score of the whole session.
    """
    from cosmic_ray.work_db import WorkDB, WorkResultStorage, use_db

    with use_db(str(session), WorkDB.Mode.open) as db, db._session_maker.begin() as s:
        query = s.query(WorkResultStorage).filter(WorkResultStorage.test_outcome == "survived")
        count = query.count()
        query.delete(synchronize_session=False)
    return count


PARKED = "parked: not run yet, set aside while the survivors rerun"


def park_pending(session: Path) -> int:
    """Set the mutants not run yet aside (as skipped), so that an exec runs only the
    reopened survivors; :func:`unpark` makes them pending again. Returns how many."""
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import WorkerOutcome, WorkResult

    with use_db(str(session), WorkDB.Mode.open) as db:
        items = list(db.pending_work_items)
        parked = WorkResult(output=PARKED, worker_outcome=WorkerOutcome.SKIPPED)
        for item in items:
            db.set_result(item.job_id, parked)
    return len(items)


def unpark(session: Path) -> None:
    from cosmic_ray.work_db import WorkDB, WorkResultStorage, use_db

    with use_db(str(session), WorkDB.Mode.open) as db, db._session_maker.begin() as s:
        s.query(WorkResultStorage).filter(WorkResultStorage.output == PARKED).delete(
            synchronize_session=False
        )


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


def wilson(killed: int, scored: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson's 95 % interval of the kill rate, for a score measured on a random sample
    of a module's mutants (``--sample`` or ``--budget``); conservative for a full run."""
    if scored == 0:
        return float("nan"), float("nan")
    p = killed / scored
    centre = (p + z * z / (2 * scored)) / (1 + z * z / scored)
    half = z * ((p * (1 - p) / scored + z * z / (4 * scored * scored)) ** 0.5)
    return centre - half / (1 + z * z / scored), centre + half / (1 + z * z / scored)


def pending(rows) -> int:
    return sum(1 for _, result in rows if result is None)


def summarise(rows) -> dict:
    killed = survived = skipped = incompetent = unsampled = 0
    survivors = []
    for item, result in rows:
        if result is None:
            continue
        if result["worker_outcome"] == "skipped":
            skipped += 1
            unsampled += result.get("output") == "not sampled"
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
        "unsampled": unsampled,
        "score": killed / scored if scored else float("nan"),
        "survivors": survivors,
    }


def exec_session(
    tree: Path, config: Path, session: Path, module: str, budget: float | None
) -> None:
    """``cosmic-ray exec``, stopped after ``budget`` minutes if one is given.

    A stopped run may leave the module mutated on disk: it is restored from the bytes
    read before the run, so the next module's tests see the real source.
    """
    original = (tree / module).read_bytes()
    proc = subprocess.Popen(
        [str(BIN / "cosmic-ray"), "exec", str(config), str(session)],
        cwd=tree,
        start_new_session=True,  # its test processes form one group, stopped together
    )
    try:
        code = proc.wait(timeout=None if budget is None else budget * 60.0)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        print(f"{module}: stopped after the {budget:g} min budget", flush=True)
        code = 0
    finally:
        if (tree / module).read_bytes() != original:
            (tree / module).write_bytes(original)
    if code != 0:
        raise SystemExit(f"error: cosmic-ray exec failed (exit {code})")


def score_lines(table) -> list[str]:
    """The score table: one row per module of ``(name, path, summary, seconds, score)``."""
    lines = [
        f"{'module':<12} {'killed':>7} {'survived':>9} {'not run':>8} {'score':>7} "
        f"{'95 % interval':>15} {'minutes':>8}",
    ]
    for name, _, s, elapsed, score in table:
        not_run = s["pending"] + s["unsampled"]
        # a sample's score estimates the module's; a complete run's is exact
        lo, hi = wilson(s["killed"], s["killed"] + s["survived"])
        interval = f"{lo:.0%}-{hi:.0%}" if not_run else "exact"
        minutes = "-" if elapsed is None else f"{elapsed / 60:.1f}"
        lines.append(
            f"{name:<12} {s['killed']:>7} {s['survived']:>9} {not_run:>8} {score:>7.1%} "
            f"{interval:>15} {minutes:>8}"
        )
    return lines


def report_sessions(base: Path, modules: list[str]) -> int:
    """Print the score table of the sessions stored in ``base``, running nothing."""
    table = []
    for name in modules:
        session = base / f"session-{name}.sqlite"
        if not session.is_file():
            continue
        rows = session_rows(base, session)
        s = summarise(rows)
        s["pending"] = pending(rows)
        table.append((name, TARGETS[name].path, s, None, s["score"]))
    if not table:
        print(f"error: no sessions in {base}", file=sys.stderr)
        return 2
    print("\n".join(score_lines(table)))
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "_run-tests":  # cosmic-ray's test command, one mutant
        parser = argparse.ArgumentParser(prog="mutation.py _run-tests")
        parser.add_argument("--workdir", type=Path, required=True)
        parser.add_argument("--interpreted", action="store_true")
        parser.add_argument("tests", nargs="*")
        args = parser.parse_args(argv[1:])
        seed = args.workdir.parent / "seed-cache"
        return run_tests(args.workdir, seed, args.tests, args.interpreted)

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
    parser.add_argument(
        "--report", action="store_true", help="the scores of the sessions in --workdir, run nothing"
    )
    parser.add_argument("--all-operators", action="store_true")
    parser.add_argument(
        "--sample",
        type=float,
        default=1.0,
        metavar="FRACTION",
        help="run a seeded random share of each module's mutants (0 < FRACTION <= 1)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of --sample")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue the sessions stored in --workdir: run the mutants not run yet "
        "(the mutated module must be unchanged); a module without one starts afresh",
    )
    parser.add_argument(
        "--rerun-survivors",
        action="store_true",
        help="run the survivors of the stored sessions again against the current tests "
        "(with --resume, also the mutants not run yet)",
    )
    parser.add_argument(
        "--budget",
        type=float,
        default=None,
        metavar="MINUTES",
        help="stop each module after this long; the mutants run so far are a uniform "
        "random sample (cosmic-ray runs them in random order), the rest stay pending",
    )
    parser.add_argument(
        "--jit",
        action="store_true",
        help="compile the kernels for every physics mutant (40-130 s each) instead of "
        "running them as Python with NUMBA_DISABLE_JIT=1",
    )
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
    if args.report:
        return report_sessions(base, args.modules)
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
        target = Target(target.path, tests, target.physics)
        interpreted = target.physics and not args.jit
        config = write_config(tree, name, target, args.timeout, args.all_operators, interpreted)
        # --list counts in a scratch session and leaves the stored ones alone.
        session = (tree if args.list else base) / f"session-{name}.sqlite"
        stamp = (tree if args.list else base) / f"session-{name}.sha256"
        digest = source_digest(tree / target.path)
        stored = session.is_file() and stamp.is_file()
        if args.rerun_survivors and not stored:
            print(f"error: {name}: no earlier session in {base} to rerun", file=sys.stderr)
            return 2
        if (args.resume or args.rerun_survivors) and stored and not args.list:
            if stamp.read_text().strip() != digest:
                print(
                    f"error: {name}: {target.path} changed since its session was made; "
                    "run it afresh without --resume/--rerun-survivors",
                    file=sys.stderr,
                )
                return 2
            if args.rerun_survivors:
                # only the survivors, unless --resume asks for the mutants not run yet too
                parked = 0 if args.resume else park_pending(session)
                print(f"{name}: {reopen_survivors(session)} survivors to rerun", flush=True)
                if parked:
                    print(f"{name}: {parked} mutants not run yet are left for --resume")
        else:
            stamp.unlink(missing_ok=True)
            init_session(tree, session, config)
            if args.sample < 1:
                sample_session(session, args.sample, args.seed)
            stamp.write_text(digest + "\n")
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
            env=test_env(tree, seed, interpreted),
            stdout=subprocess.DEVNULL,
            check=False,
        ).returncode
        cold = time.monotonic() - start
        start = time.monotonic()
        run_tests(tree, seed, list(target.tests), interpreted)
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
        try:
            exec_session(tree, config, session, target.path, args.budget)
        finally:
            unpark(session)
        elapsed = time.monotonic() - start
        rows = session_rows(tree, session)
        s = summarise(rows)
        s["pending"] = pending(rows)
        table.append((name, target.path, s, elapsed, s["score"]))
        section = [f"## {name} ({target.path})", ""]
        section.append(
            f"killed {s['killed']}, survived {s['survived']}, skipped {s['skipped']}, "
            f"incompetent {s['incompetent']}, not run yet {s['pending']}, "
            f"score {s['score']:.1%}, {elapsed / 60:.1f} min"
        )
        section.append("")
        for item, result in s["survivors"]:
            m = item["mutations"][0]
            section.append(f"### {m['operator_name']} at line {m['start_pos'][0]}")
            section += ["", "```diff", (result.get("diff") or "").strip(), "```", ""]
        # Each module's section as soon as it is done: a long run stopped later keeps it.
        (base / f"report-{name}.md").write_text("\n".join(section), encoding="utf-8")
        report += section

    if args.list:
        print(f"{'module':<12} {'path':<32} {'mutants':>8}")
        for name, path, todo, _, _ in table:
            print(f"{name:<12} {path:<32} {todo:>8}")
        return 0
    lines = score_lines(table)
    print("\n".join(lines))
    (base / "mutation-report.md").write_text(
        "\n".join([*report, "## Scores", "", "```", *lines, "```", ""]), encoding="utf-8"
    )
    print(f"survivors and diffs: {base / 'mutation-report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
