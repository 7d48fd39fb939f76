"""The bookkeeping of ``scripts/mutation.py`` on a session made here, without running a mutant."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
from scipy import stats

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("mutation_script", ROOT / "scripts" / "mutation.py")
mutation = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = mutation  # its dataclasses look their module up while defined
_spec.loader.exec_module(mutation)


def _session(path: Path, outcomes: list[str | None]) -> Path:
    """A cosmic-ray session of one mutant per outcome ('killed', 'survived', None = not run)."""
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import MutationSpec, TestOutcome, WorkerOutcome, WorkItem, WorkResult

    with use_db(str(path), WorkDB.Mode.create) as db:
        for i, outcome in enumerate(outcomes):
            spec = MutationSpec("m.py", "core/NumberReplacer", i, (i + 1, 0), (i + 1, 1))
            db.add_work_item(WorkItem(job_id=f"job{i}", mutations=(spec,)))
            if outcome is not None:
                result = WorkResult(WorkerOutcome.NORMAL, test_outcome=TestOutcome(outcome))
                db.set_result(f"job{i}", result)
    return path


def _counts(path: Path) -> dict:
    from cosmic_ray.work_db import WorkDB, use_db

    with use_db(str(path), WorkDB.Mode.open) as db:
        done = {job: r for job, r in db.results}
        return {
            "pending": len(list(db.pending_work_items)),
            "killed": sum(
                r.test_outcome is not None and r.test_outcome.value == "killed"
                for r in done.values()
            ),
            "survived": sum(
                r.test_outcome is not None and r.test_outcome.value == "survived"
                for r in done.values()
            ),
        }


def test_rerunning_survivors_sets_the_mutants_not_run_aside_and_back(tmp_path):
    path = _session(tmp_path / "s.sqlite", ["killed", "survived", None, "survived", None, "killed"])
    assert mutation.park_pending(path) == 2
    assert mutation.reopen_survivors(path) == 2
    # only the two survivors are pending now; the killed ones stay killed
    assert _counts(path) == {"pending": 2, "killed": 2, "survived": 0}
    mutation.unpark(path)
    assert _counts(path) == {"pending": 4, "killed": 2, "survived": 0}


@pytest.mark.parametrize(("killed", "scored"), [(45, 60), (10, 10), (0, 7), (262, 268)])
def test_wilson_interval_is_scipys(killed, scored):
    ref = stats.binomtest(killed, scored).proportion_ci(confidence_level=0.95, method="wilson")
    assert mutation.wilson(killed, scored) == pytest.approx((ref.low, ref.high), abs=1e-3)


def test_bad_arguments_are_one_line_errors(tmp_path, capsys):
    assert mutation.main(["--sample", "0"]) == 2
    assert "--sample must be in (0, 1]" in capsys.readouterr().err
    assert mutation.main(["--modules", "kernel"]) == 2
    assert "unknown module 'kernel'" in capsys.readouterr().err
    assert mutation.main(["--report", "--workdir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: no sessions in") and err.count("\n") == 1
