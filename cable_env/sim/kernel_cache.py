"""Compiled-kernel cache keyed to the physics folder, so no edit leaves it stale.

numba keys a function's on-disk cache to the source of the file that *defines* it. The
step kernel inlines callees from other files (dynamics, wind, trajectories, allocation),
so an edit to ``dynamics.py`` alone would leave ``kernel.py``'s cached machine code in
force: the tests would run the old physics. Here every compiled function of
:mod:`cable_env.sim` gets one stamp instead, a digest of that folder's sources (exactly
the folder: the task layer, the envs and the benchmark are not in it, so a docstring
edit there recompiles nothing). Any edit in the physics changes the stamp of every
cached function, and numba recompiles them on the next call instead of loading stale
code.

Compiled task code above the physics (:mod:`cable_env.task`, which inlines the kernel and
reads its row layouts) is stamped with the same digest joined to the digest of its own
folder, so an edit to either recompiles it.

A package above this one whose compiled functions call the physics' (``baselines``: the
MPC's step kernel inlines the tension allocation and links its Riccati and condensing
kernels) calls :func:`register` with its folder before its compiled modules load: its
functions are stamped with this folder's digest joined to the digest of its own folder.

:func:`install` puts the locators first in numba's list; importing :mod:`cable_env.sim`
calls it before any compiled module is imported. Functions outside the package and the
registered folders are untouched.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from numba.core import caching

__all__ = ["install", "register", "source_digest"]

SIM_DIR = Path(__file__).resolve().parent
PACKAGE_DIR = SIM_DIR.parent  # compiled task modules above sim/ are stamped too

# numba renamed its locator classes in 0.63 (the leading underscore went away).
_IMPL = getattr(caching, "CacheImpl", None) or caching._CacheImpl
_IN_TREE = getattr(caching, "InTreeCacheLocator", None) or caching._InTreeCacheLocator
_USER_DIR = getattr(caching, "UserProvidedCacheLocator", None) or caching._UserProvidedCacheLocator


_memo: dict[tuple, str] = {}


def source_digest(folder: Path = SIM_DIR) -> str:
    """SHA-256 over the paths and contents of the ``.py`` files of ``folder`` (default:
    :mod:`cable_env.sim`).

    Recomputed whenever any file's size or modification time changes (an edit made while
    a process runs is seen by the next compilation in it).
    """
    files = sorted(folder.rglob("*.py"))
    stats = [(p, os.stat(p)) for p in files]
    key = tuple((str(p), st.st_mtime_ns, st.st_size) for p, st in stats)
    if key not in _memo:
        h = hashlib.sha256()
        for p in files:
            h.update(str(p.relative_to(folder)).encode())
            h.update(b"\0")
            h.update(p.read_bytes())
            h.update(b"\0")
        _memo[key] = h.hexdigest()
    return _memo[key]


# Folders of other packages registered for the stamp (see register).
_REGISTERED: list[Path] = []


def register(folder: str | Path) -> None:
    """Stamp the compiled functions defined under ``folder`` (another package, whose
    kernels call the physics') with the sim digest and the digest of ``folder``, so an
    edit to either recompiles them. Call it before that package's compiled modules are
    imported (idempotent)."""
    folder = Path(folder).resolve()
    if folder not in _REGISTERED:
        _REGISTERED.append(folder)


def _root(py_file: str) -> tuple[Path, Path] | None:
    """(the package or registered folder holding ``py_file``, its path relative to it)."""
    try:
        path = Path(py_file).resolve()
    except OSError:
        return None
    for root in (PACKAGE_DIR, *_REGISTERED):
        if path.is_relative_to(root):
            return root, path.relative_to(root)
    return None


class _PackageStamp:
    """Mixin: a compiled function in sim/ is stamped with the sim digest; one in another
    subpackage with that digest and its own subpackage's; one in a plain module of the
    package with the sim digest and its file's own stamp; one in a registered folder
    with the sim digest and that folder's."""

    def get_source_stamp(self):
        root, rel = _root(self._py_file)
        if root != PACKAGE_DIR:  # a registered folder
            return source_digest(), source_digest(root)
        if rel.parts[0] == "sim":
            return source_digest()
        if len(rel.parts) > 1:
            return source_digest(), source_digest(PACKAGE_DIR / rel.parts[0])
        return source_digest(), super().get_source_stamp()

    @classmethod
    def from_function(cls, py_func, py_file):
        if _root(py_file) is None:
            return None
        return super().from_function(py_func, py_file)


class PackageUserDirLocator(_PackageStamp, _USER_DIR):
    """``NUMBA_CACHE_DIR`` set by the user: cache there, with the package stamp."""


class PackageInTreeLocator(_PackageStamp, _IN_TREE):
    """The default: cache in the package's ``__pycache__``, with the package stamp."""


def install() -> None:
    """Put the package locators first in numba's search (idempotent)."""
    classes = _IMPL._locator_classes
    for cls in (PackageInTreeLocator, PackageUserDirLocator):
        if cls not in classes:
            classes.insert(0, cls)
