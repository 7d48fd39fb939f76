"""Output files written so that an interruption never leaves a torn or foreign file.

Every file the benchmark writes (results JSON, the leaderboard, figures, a run folder's
``config.yaml``/``args.json``/``best.json``/``command.txt``/``profile.json``, models and
checkpoints) goes through this module (``docs/design.md`` §10):

- **Through the target.** A symlink is followed and its target is replaced (atomically,
  at the target's own location); the link itself stays. A path that is not a regular
  file (``/dev/null``, ``/dev/stdout``, a FIFO) is written in place and never replaced
  by a regular file; a full device (``/dev/full``) is an :class:`OutputError`.
- **Atomic.** A regular file is written to a temporary file in its own folder (same
  file system, so the rename is atomic), flushed to disk, then renamed over the target:
  a reader sees the old file or the new one, never a truncated one.
- **The usual mode.** A file that exists keeps its mode (and, when we run as root, its
  owner); a new one gets ``0o666 & ~umask`` like any ``open(path, "w")``, not the 0600
  of :func:`tempfile.mkstemp`.
- **A set together.** :func:`write_together` writes every temporary file of a set first
  and then does only the renames, with SIGINT and SIGTERM deferred until the last one:
  a Ctrl-C or a ``kill`` cannot split the set. What it cannot stop is a SIGKILL or a
  power loss *during* the renames (a few microseconds for the three leaderboard files):
  then some targets are new and the rest old, each file whole. A folder swap would
  close that window, but it would replace the figures and user files that share the
  leaderboard folder, so the benchmark takes the rename window instead.
"""

from __future__ import annotations

import contextlib
import errno as errno_codes
import os
import secrets
import signal
import stat
import tempfile
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path

__all__ = [
    "OutputError",
    "check_output_dir",
    "check_output_file",
    "file_in",
    "resolve_target",
    "save_via",
    "write_atomic",
    "write_together",
]

_DEFERRED_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class OutputError(OSError):
    """An output file that cannot be written; ``str()`` is one line naming the file."""

    def __init__(self, path: str | Path, reason: str, code: int | None = None) -> None:
        super().__init__(code if code is not None else errno_codes.EIO, reason, str(path))
        self.path = Path(path)
        self.reason = reason

    def __str__(self) -> str:
        return f"cannot write {self.path}: {self.reason}"


def _reason(exc: OSError) -> str:
    return exc.strerror or str(exc)


def resolve_target(path: str | Path) -> Path:
    """The file a write to ``path`` lands in: symlinks (also dangling ones) followed.

    A device or pipe reached through links (``/dev/stdout`` → ``/proc/self/fd/1`` →
    ``pipe:[...]``) is kept as given: it is opened, not named, so the path that opens
    it is the one to use.
    """
    try:
        mode = os.stat(path).st_mode
    except OSError:
        mode = None
    if mode is not None and not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        return Path(os.path.abspath(os.fspath(path)))
    return Path(os.path.realpath(os.fspath(path)))


def _is_regular_or_missing(target: Path) -> bool:
    try:
        return stat.S_ISREG(target.stat().st_mode)
    except (FileNotFoundError, NotADirectoryError):
        return True  # nothing there yet (a missing folder is reported when writing)


def _as_bytes(data: str | bytes) -> bytes:
    return data.encode("utf-8") if isinstance(data, str) else bytes(data)


def _write_fd(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


def _open_in_place(target: Path, shown: str | Path, reader_now: bool) -> int:
    """Open a device or FIFO for writing (no truncation of a device).

    With ``reader_now`` a FIFO is opened with O_NONBLOCK: one that nobody reads is an
    error now (ENXIO) instead of an open that waits for a reader forever; the descriptor
    is then made blocking again for the write.
    """
    flags = os.O_WRONLY
    fifo = False
    with contextlib.suppress(OSError):  # gone meanwhile: the open below reports it
        fifo = stat.S_ISFIFO(os.stat(target).st_mode)
    try:
        fd = os.open(target, flags | (os.O_NONBLOCK if fifo and reader_now else 0))
    except OSError as exc:
        if exc.errno == errno_codes.ENXIO and fifo:
            raise OutputError(shown, "it is a FIFO that nobody reads", exc.errno) from exc
        raise OutputError(shown, _reason(exc), exc.errno) from exc
    if fifo and reader_now:
        os.set_blocking(fd, True)
    return fd


def _write_in_place(
    target: Path, data: bytes, shown: str | Path, fd: int | None = None, reader_now: bool = False
) -> None:
    """Write into a device or FIFO without replacing it (``fd``: opened already)."""
    if fd is None:
        fd = _open_in_place(target, shown, reader_now)
    try:
        _write_fd(fd, data)
    except OSError as exc:
        raise OutputError(shown, _reason(exc), exc.errno) from exc
    finally:
        os.close(fd)


def _prepare_folder(target: Path, shown: str | Path) -> None:
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError) as exc:
        raise OutputError(shown, f"{target.parent} is not a folder", exc.errno) from exc
    except OSError as exc:
        raise OutputError(shown, _reason(exc), exc.errno) from exc
    if target.is_dir():
        raise OutputError(shown, "it is a folder", errno_codes.EISDIR)


def _temp_path(target: Path) -> Path:
    # The target's suffix is kept at the end: matplotlib picks the format from it and
    # SB3's save() appends ".zip" to a name without it.
    return target.with_name(f".{target.stem}.{secrets.token_hex(4)}.tmp{target.suffix}")


def _adopt_metadata(tmp: Path, target: Path) -> None:
    """Give the temporary file the existing target's mode (and owner, as root)."""
    try:
        st = target.stat()
    except FileNotFoundError:
        return  # a new file keeps the mode open() gave it: 0o666 & ~umask
    os.chmod(tmp, stat.S_IMODE(st.st_mode))
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        with contextlib.suppress(OSError):
            os.chown(tmp, st.st_uid, st.st_gid)


def _stage(target: Path, data: bytes, shown: str | Path) -> Path:
    """Write ``data`` to a fresh temporary file beside ``target``; returns its path."""
    _prepare_folder(target, shown)
    tmp = _temp_path(target)
    try:
        # 0o666 through os.open: the kernel applies the umask, as for any new file.
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        try:
            _write_fd(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        _adopt_metadata(tmp, target)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError) and not isinstance(exc, OutputError):
            raise OutputError(shown, _reason(exc), exc.errno) from exc
        raise
    return tmp


def _commit(tmp: Path, target: Path, shown: str | Path) -> None:
    try:
        os.replace(tmp, target)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise OutputError(shown, _reason(exc), exc.errno) from exc


def write_atomic(path: str | Path, data: str | bytes) -> Path:
    """Replace the file at ``path`` by ``data`` (text is written as UTF-8).

    Args:
        path: the output; a symlink is written through to its target, a device or FIFO
            is written in place.
        data: the whole new content.

    Returns:
        The file actually written (``path`` with symlinks resolved).

    Raises:
        OutputError: the file or its folder cannot be written (one line naming it).
    """
    target = resolve_target(path)
    payload = _as_bytes(data)
    if not _is_regular_or_missing(target):
        if target.is_dir():
            raise OutputError(path, "it is a folder", errno_codes.EISDIR)
        _write_in_place(target, payload, path)
        return target
    _commit(_stage(target, payload, path), target, path)
    return target


@contextlib.contextmanager
def _signals_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM until the block ends, then deliver them in order."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield  # only the main thread may install handlers; nothing to defer there
        return
    pending: list[int] = []
    previous = {}
    for sig in _DEFERRED_SIGNALS:
        previous[sig] = signal.signal(sig, lambda signum, _frame: pending.append(signum))
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for sig in pending:
            signal.raise_signal(sig)


def write_together(files: Mapping[str | Path, str | bytes]) -> list[Path]:
    """Replace a set of files so that a Ctrl-C or SIGTERM cannot leave old and new mixed.

    Every temporary file is written first (an error there leaves every target as it
    was); devices and FIFOs, which are written in place and cannot be undone, come next,
    with the signals still live (a FIFO must have a reader already: a write that blocks
    stays interruptible by Ctrl-C); then the renames run with SIGINT/SIGTERM deferred.
    A SIGKILL or power loss during the renames can still leave some targets new and the
    rest old (see the module docstring); every file is whole either way.

    Args:
        files: output path → its whole new content.

    Returns:
        The files written, in the order given (symlinks resolved).

    Raises:
        OutputError: a file or its folder cannot be written. Raised while staging or
            writing a device/FIFO, no regular file was replaced; raised by a rename (rare:
            every folder was checked when staging), the files renamed before it are new.
    """
    plan: list[tuple[str | Path, Path, bytes]] = []
    seen: set[Path] = set()
    for path, data in files.items():
        target = resolve_target(path)
        if target in seen:
            raise OutputError(path, "the same file is named twice in one set")
        seen.add(target)
        plan.append((path, target, _as_bytes(data)))
    staged: list[tuple[str | Path, Path, Path | None, bytes]] = []
    try:
        for shown, target, payload in plan:
            if _is_regular_or_missing(target):
                staged.append((shown, target, _stage(target, payload, shown), payload))
            elif target.is_dir():
                raise OutputError(shown, "it is a folder", errno_codes.EISDIR)
            else:
                staged.append((shown, target, None, payload))
        for shown, target, tmp, payload in staged:
            if tmp is None:
                _write_in_place(target, payload, shown, reader_now=True)
        with _signals_deferred():
            for shown, target, tmp, _ in staged:
                if tmp is not None:
                    _commit(tmp, target, shown)
    finally:
        for _, _, tmp, _ in staged:
            if tmp is not None:
                tmp.unlink(missing_ok=True)
    return [target for _, target, _ in plan]


def save_via(path: str | Path, save: Callable[[Path], object]) -> Path:
    """Atomically produce a file with a writer that insists on a path of its own.

    For binary outputs made by a library: ``save_via(p, fig.savefig)`` for a figure,
    ``save_via(p, model.save)`` for an SB3 model or checkpoint. ``save`` writes to a
    temporary path in the target's folder (with the target's suffix, so the library
    picks the same format); that file then replaces the target like
    :func:`write_atomic` does (through symlinks; devices are written in place).

    Args:
        path: the output file.
        save: called once with the temporary path.

    Returns:
        The file actually written.

    Raises:
        OutputError: the file or its folder cannot be written.
    """
    target = resolve_target(path)
    in_place = not _is_regular_or_missing(target)
    if in_place and target.is_dir():
        raise OutputError(path, "it is a folder", errno_codes.EISDIR)
    # A device has no folder of ours to stage in: the system's temporary folder serves.
    staging = Path(tempfile.gettempdir()) / target.name if in_place else target
    if not in_place:
        _prepare_folder(target, path)
    tmp = _temp_path(staging)
    try:
        save(tmp)
        if not tmp.is_file():
            raise OutputError(path, f"the writer did not create {tmp.name}")
        if in_place:
            _write_in_place(target, tmp.read_bytes(), path)
            return target
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        _adopt_metadata(tmp, target)
        _commit(tmp, target, path)
    except OSError as exc:
        if isinstance(exc, OutputError):
            raise
        raise OutputError(path, _reason(exc), exc.errno) from exc
    finally:
        tmp.unlink(missing_ok=True)
    return target


def _check_not_empty(path: str | Path) -> None:
    # An empty path is the current folder to the OS: never what a user meant to name.
    if isinstance(path, str) and not path.strip():
        reason = "the path is empty; name a file or folder"
        raise OutputError(repr(path), reason, errno_codes.ENOENT)


def file_in(folder: str | Path, name: str) -> Path:
    """``folder / name``, refused unless it names a file directly inside ``folder``.

    For file names derived from a user's name (a scenario's figures): a name holding a
    separator, ``..`` or a leading dot would write elsewhere or hide the file.

    Raises:
        OutputError: ``name`` is not a plain file name.
    """
    folder = Path(folder)
    path = folder / name
    plain = name not in ("", ".", "..") and Path(name).name == name and "\0" not in name
    if not plain or name.startswith(".") or path.parent != folder:
        raise OutputError(path, f"{name!r} is not a file name inside {folder}")
    return path


def _nearest_existing(path: Path) -> Path:
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    return probe


def _check_folder_makeable(folder: Path, shown: str | Path, what: str) -> None:
    base = _nearest_existing(folder)
    if not base.is_dir():
        raise OutputError(shown, f"{base} is not a folder", errno_codes.ENOTDIR)
    if not os.access(base, os.W_OK | os.X_OK):
        verb = "is not writable" if base == folder else f"cannot be made ({base} is read-only)"
        raise OutputError(shown, f"{what} {folder} {verb}", errno_codes.EACCES)


def check_output_file(path: str | Path) -> None:
    """Fail now, before any work, if a later :func:`write_atomic` to ``path`` would.

    Raises:
        OutputError: ``path`` is empty or a folder, its folder cannot be made or
            written, or a device in its place is not writable.
    """
    _check_not_empty(path)
    target = resolve_target(path)
    if target.is_dir():
        raise OutputError(path, "it is a folder", errno_codes.EISDIR)
    if not _is_regular_or_missing(target):
        if not os.access(target, os.W_OK):
            raise OutputError(path, "permission denied", errno_codes.EACCES)
        return
    _check_folder_makeable(target.parent, path, "its folder")


def check_output_dir(path: str | Path) -> None:
    """Fail now if files cannot later be written into the folder ``path``.

    Raises:
        OutputError: ``path`` is empty or a file, or it cannot be made or written.
    """
    _check_not_empty(path)
    target = resolve_target(path)
    if target.exists() and not target.is_dir():
        raise OutputError(path, "it exists and is not a folder", errno_codes.ENOTDIR)
    _check_folder_makeable(target, path, "the folder")
