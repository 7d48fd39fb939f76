"""Where code came from: the git commit of a source folder, for results and run folders."""

from __future__ import annotations

import subprocess
from pathlib import Path

__all__ = ["git_sha"]


def git_sha(folder: str | Path | None = None) -> str | None:
    """HEAD of the git repository holding ``folder``, or None outside one (or without git).

    Args:
        folder: a folder inside the repository; by default this package's own source, so
            the answer does not depend on the working directory.
    """
    where = Path(__file__).resolve().parent if folder is None else Path(folder)
    try:
        res = subprocess.run(
            ["git", "-C", str(where), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout.strip() if res.returncode == 0 else None
