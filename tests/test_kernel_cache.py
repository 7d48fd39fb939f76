"""The on-disk kernel cache never runs stale physics.

numba keys a cached function to the file that defines it, while the env's compiled step
(``task/step.py``) inlines the kernel and its callees from ``sim/dynamics.py``: without
the stamp of ``cable_env/sim/kernel_cache.py`` (a digest of the ``sim`` folder) an edit
to ``dynamics.py`` alone would leave the old machine code in force. Here a copy of the
package compiles and caches in a temp dir (in-tree cache, no ``NUMBA_CACHE_DIR``), is
rerun unedited (it must load from the cache), has a docstring of ``env.py`` (outside the
digest) edited and is rerun (it must still load), then has its gravity term changed in
``dynamics.py`` and is rerun (it must recompile and show the new physics).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import cable_env

# Hold the payload still in calm air for 0.2 s with the tensions that balance gravity
# (computed at reset by the allocator, which the edit below leaves alone), then report
# the drop and how the step kernel was obtained.
PROBE = """
import json, numpy as np, gymnasium as gym
import cable_env
from cable_env.task import step
env = gym.make("CableRobot-v0", scenario="calm")
_, info = env.reset(seed=0)
p = env.unwrapped.params
z0 = float(info["q"][2])
hold = (2 * (info["tensions_cmd"] - p.tension_min) / (p.tension_max - p.tension_min) - 1)
for _ in range(20):
    _, _, _, _, info = env.step(hold.astype(np.float32))
stats = step.step_serial.stats
print(json.dumps({
    "package": cable_env.__file__,
    "dz": float(info["q"][2]) - z0,
    "hits": sum(stats.cache_hits.values()),
    "misses": sum(stats.cache_misses.values()),
}))
"""

GRAVITY_LINE = "    return fx * c[13], fy * c[13], fz * c[13] - c[14]\n"
DOUBLE_GRAVITY = "    return fx * c[13], fy * c[13], fz * c[13] - 2.0 * c[14]\n"


def probe(root: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_CACHE_DIR")}
    env["PYTHONPATH"] = str(root)
    done = subprocess.run(
        [sys.executable, "-c", PROBE],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_an_edit_to_an_inlined_callee_recompiles_and_an_unedited_rerun_loads(tmp_path):
    source = Path(cable_env.__file__).resolve().parent
    copy = tmp_path / "cable_env"
    shutil.copytree(source, copy, ignore=shutil.ignore_patterns("__pycache__"))
    dynamics = copy / "sim" / "dynamics.py"
    text = dynamics.read_text(encoding="utf-8")
    assert text.count(GRAVITY_LINE) == 1, "the gravity term of dynamics.accel moved"

    first = probe(tmp_path)
    assert Path(first["package"]).resolve().parent == copy  # the copy ran, not the tree
    assert first["misses"] >= 1 and first["hits"] == 0  # compiled here, cache was empty
    # Held at balance, the payload barely moves in 0.2 s.
    assert abs(first["dz"]) < 1e-3

    again = probe(tmp_path)
    assert again["hits"] >= 1 and again["misses"] == 0  # loaded, not recompiled
    assert again["dz"] == first["dz"]

    env_file = copy / "env.py"
    env_text = env_file.read_text(encoding="utf-8")
    env_file.write_text(env_text.replace('"""', '"""Edited. ', 1), encoding="utf-8")
    docs = probe(tmp_path)
    assert docs["hits"] >= 1 and docs["misses"] == 0  # outside sim/: nothing recompiles

    dynamics.write_text(text.replace(GRAVITY_LINE, DOUBLE_GRAVITY), encoding="utf-8")
    edited = probe(tmp_path)
    assert edited["misses"] >= 1 and edited["hits"] == 0  # the stale entry was not used
    # Gravity 2 g against tensions that balance 1 g: a free fall of g for 0.2 s, less the
    # small restoring pull of the cables as the payload drops, ½ g t² ≈ 0.196 m.
    assert -0.2 < edited["dz"] < -0.15


def test_a_registered_folders_kernels_are_stamped_with_its_sources_and_the_physics(tmp_path):
    """``baselines`` registers its folder: the MPC's step kernel (which links the Riccati
    and condensing kernels of other files and inlines the physics' allocation) carries a
    stamp that changes with any file of the folder, so an edit to ``riccati.py`` alone
    recompiles it. A file outside every registered folder is left to numba."""
    import baselines.mpc
    from cable_env.sim import kernel_cache

    locator = baselines.mpc._qp_kernel._cache._impl.locator
    assert isinstance(locator, kernel_cache.PackageInTreeLocator)
    assert locator.get_source_stamp()[0] == kernel_cache.source_digest()

    folder = tmp_path / "pkg"
    folder.mkdir()
    (folder / "kernels.py").write_text("def f():\n    return 1\n")
    (folder / "callee.py").write_text("X = 1\n")
    outside = tmp_path / "other.py"
    outside.write_text("def g():\n    return 2\n")

    def f():
        return 1

    assert kernel_cache.PackageInTreeLocator.from_function(f, str(folder / "kernels.py")) is None
    kernel_cache.register(folder)
    try:
        found = kernel_cache.PackageInTreeLocator.from_function(f, str(folder / "kernels.py"))
        before = found.get_source_stamp()
        assert before == (kernel_cache.source_digest(), kernel_cache.source_digest(folder))
        (folder / "callee.py").write_text("X = 2\n")  # only a callee's file changes
        assert found.get_source_stamp() != before
        assert kernel_cache.PackageInTreeLocator.from_function(f, str(outside)) is None
    finally:
        kernel_cache._REGISTERED.remove(folder.resolve())
