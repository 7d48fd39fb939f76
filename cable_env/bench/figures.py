"""Figures of the evaluator: the paper-style plots of a scenario and the Pareto view.

matplotlib is imported inside each function (Agg backend), so importing the evaluator
stays fast; every PNG is written through :mod:`cable_env.bench.files` (a scenario's
figures by ``save_via``, each name checked to stay in its folder; the Pareto view is
rendered to bytes, so the leaderboard writes it in one set with its tables).
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from cable_env.bench import files
from cable_env.bench.stress import RMSE_LIMIT_M

__all__ = ["fragility_png", "pareto_png", "plot_pareto", "plot_scenario"]

ERROR_FLOOR_M = 1e-6  # lowest ‖e‖ drawn on the log axis, m
# The figures of a scenario, each written as STEM_SCENARIO.png.
FIGURE_STEMS = ("wind", "tracking_position", "tracking_velocity", "error", "tensions", "path3d")


def plot_scenario(out_dir: str | Path, scenario: str, records: Mapping[str, Any]) -> list[Path]:
    """The paper-style figures of one scenario from recorded runs of several policies.

    ``records`` maps a policy name to the ``Rollout.record`` of its first seed (arrays of
    shape (steps, N, ...), robot 0 is drawn). Writes wind, position and velocity tracking
    per axis (desired vs each policy), the tracking error ‖e‖ against time (log axis: on
    a 6 m position axis the error is invisible), tensions and the 3-D path.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    out_dir = Path(out_dir)
    # Every file name is checked before the first is written: none may leave out_dir.
    names = {stem: files.file_in(out_dir, f"{stem}_{scenario}.png") for stem in FIGURE_STEMS}
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []

    def save(fig: Figure, stem: str) -> None:
        path = names[stem]
        files.save_via(path, lambda tmp: fig.savefig(tmp, dpi=110))
        paths.append(path)

    first = next(iter(records.values()))
    t = first["t"][:, 0]
    fig = Figure(figsize=(8, 3.2), layout="constrained")
    ax = fig.add_subplot()
    ax.plot(t, first["wind_speed"][:, 0], label="V(t) along the heading")
    ax.plot(
        t,
        np.linalg.norm(first["wind_velocity"][:, 0], axis=1),
        lw=0.8,
        label="‖V_w‖ with turbulence",
    )
    ax.set(xlabel="t [s]", ylabel="wind speed [m/s]", title=f"wind: {scenario}")
    ax.legend()
    save(fig, "wind")

    for key, ref_key, label, stem in (
        ("q", "q_ref", "position [m]", "tracking_position"),
        ("qd", "qd_ref", "velocity [m/s]", "tracking_velocity"),
    ):
        fig = Figure(figsize=(8, 7), layout="constrained")
        axes = fig.subplots(3, 1, sharex=True)
        for j, axis in enumerate("xyz"):
            axes[j].plot(t, first[ref_key][:, 0, j], "k--", lw=1.2, label="desired")
            for name, rec in records.items():
                axes[j].plot(rec["t"][:, 0], rec[key][:, 0, j], lw=1, label=name)
            axes[j].set_ylabel(f"{axis} {label}")
        axes[0].legend(ncol=len(records) + 1, fontsize=8)
        axes[-1].set_xlabel("t [s]")
        fig.suptitle(f"{label.split()[0]} tracking: {scenario}")
        save(fig, stem)

    fig = Figure(figsize=(8, 3.6), layout="constrained")
    ax = fig.add_subplot()
    for name, rec in records.items():
        # ‖e‖ is 0 only at an exact hit; the floor keeps such a sample on the log axis.
        ax.plot(rec["t"][:, 0], np.maximum(rec["error_m"][:, 0], ERROR_FLOOR_M), lw=1, label=name)
    ax.set_yscale("log")
    ax.set(xlabel="t [s]", ylabel="‖q − q_d‖ [m]", title=f"tracking error: {scenario}")
    ax.grid(True, which="both", lw=0.3)
    ax.legend(fontsize=8)
    save(fig, "error")

    fig = Figure(figsize=(8, 3.0 * len(records)), layout="constrained")
    axes = np.atleast_1d(fig.subplots(len(records), 1, sharex=True))
    for ax, (name, rec) in zip(axes, records.items(), strict=True):
        for k in range(4):
            ax.plot(rec["t"][:, 0], rec["tensions_cmd"][:, 0, k], lw=0.7, label=f"T{k + 1} cmd")
        ax.set(ylabel="tension [N]", title=name)
    axes[0].legend(ncol=4, fontsize=8)
    axes[-1].set_xlabel("t [s]")
    save(fig, "tensions")

    fig = Figure(figsize=(7, 5.5), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    ax.plot(*first["q_ref"][:, 0].T, "k--", lw=1, label="desired")
    for name, rec in records.items():
        ax.plot(*rec["q"][:, 0].T, lw=1, label=name)
    ax.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", title=f"path: {scenario}")
    ax.legend(fontsize=8)
    save(fig, "path3d")
    return paths


def plot_pareto(path: str | Path, tracking: Mapping[str, Mapping[str, Any]]) -> Path | None:
    """Write :func:`pareto_png` to ``path``; returns it, or None when there is nothing to draw."""
    png = pareto_png(tracking)
    return None if png is None else files.write_atomic(path, png)


def pareto_png(tracking: Mapping[str, Mapping[str, Any]]) -> bytes | None:
    """RMSE ratio against tension-variation ratio of every policy, with 95 % intervals.

    The PNG is returned, not written, so that it can join the set of files that change
    together (:func:`cable_env.bench.files.write_together`).

    Args:
        tracking: ``{policy: {"rmse_ratio_gmean", "rmse_ratio_ci95", "tv_ratio_gmean",
            "tv_ratio_ci95", "privileged"}}``; policies without ratios are left out.

    Returns:
        The PNG, or None when no policy has ratios (nothing to draw).
    """
    points = {p: v for p, v in tracking.items() if v.get("rmse_ratio_gmean") is not None}
    if not points:
        return None
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 5.5), layout="constrained")
    ax = fig.add_subplot()
    for name, v in points.items():
        x, y = v["tv_ratio_gmean"], v["rmse_ratio_gmean"]
        xerr = [[x - v["tv_ratio_ci95"][0]], [v["tv_ratio_ci95"][1] - x]]
        yerr = [[y - v["rmse_ratio_ci95"][0]], [v["rmse_ratio_ci95"][1] - y]]
        privileged = bool(v.get("privileged"))
        ax.errorbar(
            x,
            y,
            xerr=xerr,
            yerr=yerr,
            fmt="D" if privileged else "o",
            mfc="none" if privileged else None,
            capsize=3,
            lw=1,
        )
        ax.annotate(
            f"{name}{' †' if privileged else ''}",
            (x, y),
            textcoords="offset points",
            xytext=(5, 4),
            fontsize=8,
        )
    ax.axhline(1.0, color="0.6", lw=0.8, ls="--")
    ax.axvline(1.0, color="0.6", lw=0.8, ls="--")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set(
        xlabel="tension-variation ratio to msmc (geometric mean)",
        ylabel="RMSE ratio to msmc (geometric mean)",
        title="tracking track: accuracy against chattering (lower left is better; † privileged)",
    )
    ax.grid(True, which="both", lw=0.3)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    return buffer.getvalue()


def fragility_png(
    ladders: Mapping[str, Mapping[str, Any]],
    policies: Mapping[str, Mapping[str, Any]],
) -> bytes | None:
    """Fragility curves: per ladder, RMSE (log axis) and failure rate against the level.

    The PNG is returned, not written, so that it joins the set of files that change
    together (:func:`cable_env.bench.files.write_together`).

    Args:
        ladders: ``{ladder: {"field", "levels", "feasibility_limit"}}`` (``leaderboard.json``).
        policies: ``{policy: {"privileged", "ladders": {ladder: {"rmse_m",
            "failure_rate", "tolerance"}}}}``, the stress track of each policy.

    Returns:
        The PNG, or None without ladders.
    """
    if not ladders:
        return None
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    n = len(ladders)
    fig = Figure(figsize=(3.6 * n, 6.2), layout="constrained")
    axes = fig.subplots(2, n, sharex="col", squeeze=False)
    styles = ["-", "--", "-.", ":"]
    for col, (name, lad) in enumerate(ladders.items()):
        top, bottom = axes[0, col], axes[1, col]
        levels = lad["levels"]
        for i, (policy, entry) in enumerate(policies.items()):
            curve = entry["ladders"].get(name)
            if curve is None:
                continue
            style = dict(ls=styles[(i // 10) % len(styles)], lw=1.2, marker=".", ms=4)
            label = f"{policy}{' †' if entry.get('privileged') else ''}"
            top.plot(levels, [1000 * r for r in curve["rmse_m"]], label=label, **style)
            bottom.plot(levels, curve["failure_rate"], **style)
        top.axhline(1000 * RMSE_LIMIT_M, color="0.5", lw=0.8, ls=":")
        limit = lad.get("feasibility_limit")
        for ax in (top, bottom):
            if limit is not None:
                ax.axvline(limit, color="k", lw=1.0, ls="--")
            ax.grid(True, which="both", lw=0.3)
        top.set_yscale("log")
        top.set_title(f"{name}\n(feasible up to {'none' if limit is None else f'{limit:g}'})",
                      fontsize=9)  # fmt: skip
        top.set_ylabel("RMSE [mm]" if col == 0 else "")
        bottom.set_ylabel("failure rate" if col == 0 else "")
        bottom.set_ylim(-0.05, 1.05)
        bottom.set_xlabel(lad["field"], fontsize=8)
    axes[0, 0].legend(fontsize=6, ncol=2, loc="upper left")
    fig.suptitle(
        "stress ladders: fragility curves (dashed: the audit's feasibility limit; dotted: "
        "the 1 cm tolerance)",
        fontsize=10,
    )
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    return buffer.getvalue()
