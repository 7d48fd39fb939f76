"""The output files (:mod:`cable_env.bench.files`): atomic, through symlinks, devices and
FIFOs written in place, the usual mode, sets replaced together.
"""

from __future__ import annotations

import contextlib
import os
import signal
import stat
import threading
import time
from pathlib import Path

import pytest
from clitools import file_mode

from cable_env.bench import files
from cable_env.bench.files import (
    OutputError,
    check_output_dir,
    check_output_file,
    save_via,
    write_atomic,
    write_together,
)


# ------------------------------------------------------------------------ output files
@pytest.fixture
def umask_027():
    old = os.umask(0o027)
    try:
        yield 0o027
    finally:
        os.umask(old)


def test_new_file_gets_the_usual_mode_not_0600(tmp_path, umask_027):
    out = write_atomic(tmp_path / "a" / "r.json", "{}\n")
    assert file_mode(out) == 0o666 & ~0o027
    assert out.read_text() == "{}\n"


def test_existing_file_keeps_its_mode(tmp_path):
    path = tmp_path / "r.json"
    path.write_text("old")
    os.chmod(path, 0o604)
    write_atomic(path, b"new")
    assert file_mode(path) == 0o604
    assert path.read_bytes() == b"new"


def test_symlink_is_written_through_to_its_target(tmp_path):
    real = tmp_path / "store" / "results.json"
    real.parent.mkdir()
    real.write_text("old")
    link = tmp_path / "results.json"
    link.symlink_to(real)
    assert write_atomic(link, "new") == real
    assert link.is_symlink()
    assert real.read_text() == "new"
    # The temporary file was made beside the target, not beside the link.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.json", "store"]
    assert [p.name for p in real.parent.iterdir()] == ["results.json"]


def test_dangling_symlink_creates_its_target(tmp_path):
    link = tmp_path / "out.json"
    link.symlink_to(tmp_path / "made" / "real.json")
    write_atomic(link, "x")
    assert link.is_symlink() and (tmp_path / "made" / "real.json").read_text() == "x"


def test_fifo_is_written_in_place_never_replaced(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()))
    reader.start()
    write_atomic(fifo, "through the pipe")
    reader.join(timeout=10)
    assert got == [b"through the pipe"]
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)


def test_dev_stdout_on_a_pipe_is_written_into_the_pipe():
    import subprocess
    import sys

    code = "from cable_env.bench.files import write_atomic; write_atomic('/dev/stdout', 'hi\\n')"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout == "hi\n"


@pytest.mark.skipif(
    not (os.path.exists("/dev/full") and stat.S_ISCHR(os.stat("/dev/full").st_mode)),
    reason="no /dev/full",
)
def test_full_device_is_one_line_error_and_stays_a_device():
    with pytest.raises(OutputError, match=r"^cannot write /dev/full: No space left on device$"):
        write_atomic("/dev/full", "x")
    assert stat.S_ISCHR(os.stat("/dev/full").st_mode)


def test_folder_as_output_file_is_an_error(tmp_path):
    with pytest.raises(OutputError, match="it is a folder"):
        write_atomic(tmp_path, "x")
    with pytest.raises(OutputError, match="it is a folder"):
        check_output_file(tmp_path)


def test_output_checks_before_the_work(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(OutputError, match="is not a folder"):
        check_output_file(blocker / "r.json")
    with pytest.raises(OutputError, match="not a folder"):
        check_output_dir(blocker)
    check_output_file(tmp_path / "new" / "deeper" / "r.json")
    check_output_dir(tmp_path / "new" / "deeper")
    assert not (tmp_path / "new").exists()  # a check makes nothing


def test_write_together_fails_before_replacing_anything(tmp_path):
    first = tmp_path / "a.md"
    first.write_text("old")
    (tmp_path / "blocker").write_text("")
    with pytest.raises(OutputError):
        write_together({first: "new", tmp_path / "blocker" / "b.csv": "new"})
    assert first.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.md", "blocker"]


def test_write_together_defers_ctrl_c_until_the_whole_set_is_replaced(tmp_path, monkeypatch):
    paths = [tmp_path / n for n in ("leaderboard.md", "leaderboard.csv", "leaderboard.json")]
    for p in paths:
        p.write_text("old")
    real_replace = os.replace
    calls = []

    def replace_then_interrupt(src, dst):
        real_replace(src, dst)
        calls.append(dst)
        if len(calls) == 1:
            signal.raise_signal(signal.SIGINT)  # a Ctrl-C between the renames

    monkeypatch.setattr(files.os, "replace", replace_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        write_together({p: "new" for p in paths})
    assert [p.read_text() for p in paths] == ["new", "new", "new"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in paths)


def test_write_together_refuses_a_fifo_nobody_reads_before_replacing_anything(tmp_path):
    fifo, regular = tmp_path / "pipe", tmp_path / "leaderboard.md"
    os.mkfifo(fifo)
    regular.write_text("old")
    outcome: list[BaseException | None] = []

    def attempt() -> None:
        try:
            write_together({regular: "new", fifo: "into the pipe"})
            outcome.append(None)
        except BaseException as exc:  # handed to the test thread
            outcome.append(exc)

    worker = threading.Thread(target=attempt, daemon=True)
    worker.start()
    worker.join(timeout=10)
    assert not worker.is_alive(), "write_together waited for a reader of the FIFO"
    assert isinstance(outcome[0], OutputError) and "FIFO that nobody reads" in str(outcome[0])
    assert regular.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["leaderboard.md", "pipe"]


def test_write_together_writes_a_read_fifo_before_deferring_the_signals(tmp_path, monkeypatch):
    fifo, regular = tmp_path / "pipe", tmp_path / "leaderboard.md"
    os.mkfifo(fifo)
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()))
    reader.start()
    time.sleep(0.2)  # the reader waits in open(): the FIFO has a reader
    real = files._signals_deferred
    written_before: list[bool] = []

    @contextlib.contextmanager
    def deferred():  # the FIFO is written and closed before the signals are held
        reader.join(timeout=10)
        written_before.append(bool(got) and got[-1] == b"into the pipe")
        with real():
            yield

    monkeypatch.setattr(files, "_signals_deferred", deferred)
    write_together({regular: "new", fifo: "into the pipe"})
    assert written_before == [True] and regular.read_text() == "new"


def test_save_via_keeps_the_suffix_and_the_mode(tmp_path, umask_027):
    seen = []

    def writer(tmp: Path) -> None:
        seen.append(tmp)
        tmp.write_bytes(b"\x89PNG")

    out = save_via(tmp_path / "fig.png", writer)
    assert seen[0].parent == tmp_path and seen[0].suffix == ".png"
    assert out.read_bytes() == b"\x89PNG" and file_mode(out) == 0o640
    assert [p.name for p in tmp_path.iterdir()] == ["fig.png"]


def test_save_via_leaves_no_temp_file_when_the_writer_fails(tmp_path):
    def broken(tmp: Path) -> None:
        tmp.write_bytes(b"half")
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError):
        save_via(tmp_path / "m.zip", broken)
    assert list(tmp_path.iterdir()) == []
