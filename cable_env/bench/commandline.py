"""What every command line of the project shares (``docs/design.md`` §10): bad input is one
``error: ...`` line and a non-zero exit, never a traceback.

Light on purpose (argparse only), so ``train.py`` and ``sweep.py`` parse their flags and
refuse bad ones before importing the simulator or torch.
"""

from __future__ import annotations

import argparse

__all__ = ["OneLineParser", "error_message"]


class OneLineParser(argparse.ArgumentParser):
    """argparse whose errors are a single ``error: ...`` line (exit status 2)."""

    def error(self, message: str) -> None:
        self.exit(2, f"error: {message}\n")


def error_message(exc: BaseException) -> str:
    """One line for ``error: ...``: the first line of the message, without its own 'Error:'."""
    text = str(exc).strip() or type(exc).__name__
    line = text.splitlines()[0].strip()
    while line.lower().startswith("error:"):
        line = line[len("error:") :].strip()
    return line or type(exc).__name__
