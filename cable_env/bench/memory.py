"""The memory a run may plan with, read once before it allocates anything large."""

from __future__ import annotations

__all__ = ["memory_available"]


def memory_available() -> int | None:
    """Bytes of memory available now (Linux ``MemAvailable``), None if unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None
