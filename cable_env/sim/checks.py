"""Validation of parameter dataclasses: one error format, ``Owner.field: message``."""

from __future__ import annotations

import math

__all__ = ["is_finite_number", "require"]


def require(ok: bool, owner: str, name: str, message: str) -> None:
    """Raise ``ValueError("owner.name: message")`` unless ``ok``."""
    if not ok:
        raise ValueError(f"{owner}.{name}: {message}")


def is_finite_number(value: object) -> bool:
    """A finite int or float, and not a bool."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
