"""The git commit that results and run folders record."""

from __future__ import annotations

import subprocess
from pathlib import Path

from cable_env.bench.provenance import git_sha

ROOT = Path(__file__).resolve().parent.parent


def test_git_sha_is_the_head_of_the_folder_s_repository(tmp_path):
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                          text=True)  # fmt: skip
    if head.returncode != 0:  # an unpacked release, no repository: nothing to compare
        assert git_sha() is None
    else:
        assert git_sha() == git_sha(ROOT / "tests") == head.stdout.strip()
    assert git_sha(tmp_path) is None  # a temp folder is no repository
    assert git_sha(tmp_path / "absent") is None
