"""Guarded access to files a user names: capped text reads and one writer per folder.

Every file the project reads on a user's say-so (scenario, ladder, config, sweep and merge
files) goes through :func:`read_text`: an empty path, a folder, a FIFO or a device is
refused before it is opened, and a file larger than the cap is refused instead of being
read into memory. Every folder the project writes a set of results into (a leaderboard, a
training run) is held with :class:`FolderLock` while it writes, so that a second writer is
refused in one line that names the holder instead of interleaving with it.

Every name a user gives that ends up in a file name or a report (a scenario's, a
policy's) is checked by :func:`name_problem`: ASCII letters, digits and ``-_.@:`` only,
starting with a letter, a digit or ``_``, at most :data:`MAX_NAME_LENGTH` characters. So
no name holds a path separator, a ``..``, a control character, a space, or Markdown and
HTML syntax.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import re
import stat
from pathlib import Path

__all__ = [
    "DEFAULT_TEXT_LIMIT",
    "MAX_NAME_LENGTH",
    "NAME_CHARACTERS",
    "FolderLock",
    "InputError",
    "LockedError",
    "decode_text",
    "name_problem",
    "read_bytes",
    "read_text",
]

# Scenario, config and merge files are kilobytes; a leaderboard.json is about a megabyte.
DEFAULT_TEXT_LIMIT = 64 * 2**20  # bytes
LOCK_NAME = ".lock"
NAME_CHARACTERS = "letters, digits and - _ . @ :"  # how the messages describe the set
MAX_NAME_LENGTH = 100  # characters; a derived file name stays well under 255 bytes
_SAFE_NAME = re.compile(r"[A-Za-z0-9_.@:-]+")


class InputError(ValueError):
    """A file that cannot be read as asked; the message names it and says why."""


class LockedError(RuntimeError):
    """A folder another live process is writing into."""


def _check_path(path: str | Path, what: str) -> Path:
    if isinstance(path, str) and not path.strip():
        raise InputError(f"{what}: the path is empty")
    return Path(path)


def name_problem(name: object) -> str | None:
    """Why ``name`` is not a safe scenario or policy name, or None when it is one.

    A safe name is 1 to :data:`MAX_NAME_LENGTH` ASCII letters, digits and ``-_.@:``,
    starting with a letter, a digit or ``_``: it can be part of a file name in any folder
    (no separator, no ``..``, no hidden file), is printed as it is in tables, Markdown and
    HTML, and reads as neither a command-line flag nor a spreadsheet formula.
    """
    if not isinstance(name, str):
        return f"must be a string, got {type(name).__name__}"
    if not name:
        return "must not be empty"
    if len(name) > MAX_NAME_LENGTH:
        return f"is {len(name)} characters long; at most {MAX_NAME_LENGTH}"
    if _SAFE_NAME.fullmatch(name) is None:
        bad = next(c for c in name if _SAFE_NAME.fullmatch(c) is None)
        return f"holds {bad!r}; a name has only {NAME_CHARACTERS}"
    if name.startswith("."):
        return "must not start with a dot"
    if name[0] in "-@:":  # a flag on a command line, a formula in a spreadsheet's CSV
        return f"must start with a letter, a digit or '_', not {name[0]!r}"
    return None


def read_bytes(path: str | Path, what: str = "file", limit: int = DEFAULT_TEXT_LIMIT) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes.

    Raises :class:`InputError` naming the file for an empty path, a missing file, a folder,
    a FIFO, socket or device, and a file over the cap.
    """
    path = _check_path(path, what)
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise InputError(f"{what} not found: {path}") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read {what} ({exc.strerror})") from None
    if stat.S_ISDIR(info.st_mode):
        raise InputError(f"{path}: is a folder, not a {what}")
    if not stat.S_ISREG(info.st_mode):
        raise InputError(f"{path}: is not a regular file (a FIFO, socket or device); refused")
    if info.st_size > limit:
        raise InputError(
            f"{path}: {info.st_size} bytes is larger than the {limit} bytes a {what} may have"
        )
    try:
        # O_NONBLOCK: a regular file replaced by a FIFO after the check still cannot hang.
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
        with os.fdopen(fd, "rb") as handle:
            data = handle.read(limit + 1)
    except OSError as exc:
        raise InputError(f"{path}: cannot read {what} ({exc.strerror})") from None
    if len(data) > limit:
        raise InputError(f"{path}: larger than the {limit} bytes a {what} may have")
    return data


def read_text(path: str | Path, what: str = "file", limit: int = DEFAULT_TEXT_LIMIT) -> str:
    """The UTF-8 text of a regular file of at most ``limit`` bytes (a leading BOM dropped).

    Raises :class:`InputError` naming the file for everything :func:`read_bytes` refuses,
    and for text that is not UTF-8.
    """
    return decode_text(read_bytes(path, what, limit), path)


def decode_text(data: bytes, path: str | Path) -> str:
    """``data`` read from ``path`` as UTF-8 (a leading BOM dropped), or :class:`InputError`."""
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(
            f"{path}: not UTF-8 text (byte {exc.start} is {data[exc.start]:#04x})"
        ) from None


class FolderLock:
    """An exclusive ``fcntl.flock`` on ``FOLDER/.lock`` for as long as the context lasts.

    The lock file records the holder's PID. A second process (or a second lock in this one)
    gets :class:`LockedError` naming that PID at once, without waiting. The kernel drops the
    lock when the holder exits, however it exits, so a crashed run leaves no stale lock.
    """

    def __init__(self, folder: str | Path, what: str = "folder") -> None:
        self.folder = Path(folder)
        self.what = what
        self._fd: int | None = None

    @property
    def path(self) -> Path:
        return self.folder / LOCK_NAME

    def holder(self) -> int | None:
        """The PID written by the live holder of the lock, or None when it is free."""
        if not self.path.is_file():
            return None
        try:
            fd = os.open(self.path, os.O_RDWR)
        except OSError:
            return None
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                return _read_pid(fd) or -1
            fcntl.flock(fd, fcntl.LOCK_UN)
            return None
        finally:
            os.close(fd)

    def __enter__(self) -> FolderLock:
        self.folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            pid = _read_pid(fd)
            os.close(fd)
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            who = f"process {pid}" if pid else "another process"
            raise LockedError(
                f"{self.folder}: {self.what} is in use by {who} (lock {self.path}); "
                "wait for it to finish or write elsewhere"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return self

    def __exit__(self, *exc: object) -> None:
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.ftruncate(self._fd, 0)
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None
