"""Residual policies on top of MSMC (filled in by the residual-agent work)."""

from __future__ import annotations


def load_residual_policy(model, params, dt):
    raise ValueError("residual agents are not available yet")
