"""Compiled-kernel cache keyed to every physics source file, so no edit leaves it stale.

numba keys a function's on-disk cache to the source of the file that *defines* it. The
step kernel inlines callees from other files (dynamics, wind, trajectories, allocation),
so an edit to ``dynamics.py`` alone would leave ``kernel.py``'s cached machine code in
force: the tests would run the old physics. Here every compiled function of the package
gets one stamp instead, a digest of all the package's physics sources (every ``.py``
file of :mod:`cable_env` outside :mod:`cable_env.bench`, which compiles nothing). Any
edit anywhere in the physics changes the stamp of every cached function, and numba
recompiles them on the next call (about 13 s once) instead of loading stale code.

:func:`install` puts the locators first in numba's list; ``import cable_env`` calls it
before any compiled module is imported. Functions outside the package are untouched.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from numba.core import caching

__all__ = ["install", "source_digest"]

PACKAGE_DIR = Path(__file__).resolve().parent
EXCLUDED = ("bench",)  # subpackages without compiled code

# numba renamed its locator classes in 0.63 (the leading underscore went away).
_IMPL = getattr(caching, "CacheImpl", None) or caching._CacheImpl
_IN_TREE = getattr(caching, "InTreeCacheLocator", None) or caching._InTreeCacheLocator
_USER_DIR = getattr(caching, "UserProvidedCacheLocator", None) or caching._UserProvidedCacheLocator


def _sources() -> list[Path]:
    return sorted(
        p for p in PACKAGE_DIR.rglob("*.py") if p.relative_to(PACKAGE_DIR).parts[0] not in EXCLUDED
    )


_memo: dict[tuple, str] = {}


def source_digest() -> str:
    """SHA-256 over the paths and contents of the package's physics sources.

    Recomputed whenever any file's size or modification time changes (an edit made while
    a process runs is seen by the next compilation in it).
    """
    files = _sources()
    stats = [(p, os.stat(p)) for p in files]
    key = tuple((str(p), st.st_mtime_ns, st.st_size) for p, st in stats)
    if key not in _memo:
        h = hashlib.sha256()
        for p in files:
            h.update(str(p.relative_to(PACKAGE_DIR)).encode())
            h.update(b"\0")
            h.update(p.read_bytes())
            h.update(b"\0")
        _memo.clear()
        _memo[key] = h.hexdigest()
    return _memo[key]


def _in_package(py_file: str) -> bool:
    try:
        rel = Path(py_file).resolve().relative_to(PACKAGE_DIR)
    except (OSError, ValueError):
        return False
    return rel.parts[0] not in EXCLUDED


class _PackageStamp:
    """Mixin: the source stamp of every function in the package is the package digest."""

    def get_source_stamp(self):
        return source_digest()

    @classmethod
    def from_function(cls, py_func, py_file):
        if not _in_package(py_file):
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
