"""Tables, result files, the leaderboard and figures of the evaluator.

Files are written atomically (a temporary file in the same folder, then a rename), so
an interrupted run leaves the previous results intact and never a truncated file.
"""

from __future__ import annotations

import csv
import io
import json
import os
import platform
import subprocess
import tempfile
from collections.abc import Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from cable_env.bench.metrics import METRICS

__all__ = [
    "format_table",
    "leaderboard_rows",
    "run_meta",
    "write_atomic",
    "write_leaderboard",
]

# Columns of the stdout table and the leaderboard: metric, header, scale.
TABLE_COLUMNS = (
    ("rmse_m", "RMSE [mm]", 1000.0),
    ("max_error_m", "max err [mm]", 1000.0),
    ("vel_rmse_m_s", "vel RMSE [mm/s]", 1000.0),
    ("tension_tv_n_per_s", "TV [N/s]", 1.0),
    ("tension_hf_fraction", "HF >5 Hz", 1.0),
    ("infeasible_fraction", "infeasible", 1.0),
    ("failure_rate", "failures", 1.0),
)
PACKAGES = ("numpy", "scipy", "numba", "gymnasium", "stable-baselines3", "torch", "matplotlib")


def write_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def git_sha() -> str:
    try:
        res = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).resolve().parent,
            check=True,
            timeout=10,
        )
        return res.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def run_meta(seeds: Sequence[int], scenario_hashes: Mapping[str, str]) -> dict[str, Any]:
    """Provenance of a result: code version, package versions, seeds, scenario digests."""
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return {
        "git_sha": git_sha(),
        "python": platform.python_version(),
        "packages": versions,
        "seeds": [int(s) for s in seeds],
        "scenario_hashes": dict(scenario_hashes),
    }


def _cell(stats: Mapping[str, Any], scale: float) -> str:
    mean = stats["mean"] * scale
    if scale == 1.0 and abs(mean) < 10:
        return f"{mean:.3f}"
    return f"{mean:.1f}"


def format_table(result: Mapping[str, Any]) -> str:
    """Plain-text table of one policy's result: a row per scenario and the overall row."""
    headers = ["scenario", *[h for _, h, _ in TABLE_COLUMNS]]
    rows = []
    for name, entry in result["scenarios"].items():
        rows.append([name, *[_cell(entry["metrics"][m], s) for m, _, s in TABLE_COLUMNS]])
    rows.append(["overall", *[_cell(result["overall"][m], s) for m, _, s in TABLE_COLUMNS]])
    widths = [max(len(str(r[i])) for r in [headers, *rows]) for i in range(len(headers))]
    lines = [
        "  ".join(
            h.ljust(w) if i == 0 else h.rjust(w)
            for i, (h, w) in enumerate(zip(headers, widths, strict=True))
        )
    ]
    lines.append("  ".join("-" * w for w in widths))
    for r in rows:
        lines.append(
            "  ".join(
                c.ljust(w) if i == 0 else c.rjust(w)
                for i, (c, w) in enumerate(zip(r, widths, strict=True))
            )
        )
    return "\n".join(lines)


def leaderboard_rows(results: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row per policy, ranked by mean RMSE over all episodes (ties: lower TV first)."""
    rows = []
    for policy, res in results.items():
        overall = res["overall"]
        row = {"policy": policy, "privileged": bool(res.get("privileged", False))}
        for m in METRICS:
            row[m] = overall[m]["mean"]
        row["rmse_ci95"] = overall["rmse_m"]["ci95"]
        row["per_scenario_rmse_m"] = {
            s: e["metrics"]["rmse_m"]["mean"] for s, e in res["scenarios"].items()
        }
        row["per_scenario_tv_n_per_s"] = {
            s: e["metrics"]["tension_tv_n_per_s"]["mean"] for s, e in res["scenarios"].items()
        }
        rows.append(row)
    rows.sort(key=lambda r: (r["rmse_m"], r["tension_tv_n_per_s"]))
    for rank, row in enumerate(rows, start=1):
        row["rank"] = rank
    return rows


def _markdown(rows: list[dict[str, Any]], meta: Mapping[str, Any], episodes: int) -> str:
    out = io.StringIO()
    seeds = " ".join(str(s) for s in meta["seeds"])
    names = ", ".join(meta.get("scenarios", []))
    out.write(
        f"Scenarios: {names}. Seeds {seeds}, {episodes} episodes per policy, "
        f"{meta.get('preset', 'tuned')} gains; git {meta['git_sha'][:10]}.\n\n"
    )
    out.write(
        "| rank | policy | RMSE [mm] (95 % CI) | max err [mm] | TV [N/s] | HF >5 Hz "
        "| infeasible | failures | energy [kJ] |\n"
    )
    out.write("|---:|---|---:|---:|---:|---:|---:|---:|---:|\n")
    for r in rows:
        lo, hi = r["rmse_ci95"]
        out.write(
            f"| {r['rank']} | {r['policy']}{' †' if r['privileged'] else ''} "
            f"| {1000 * r['rmse_m']:.1f} ({1000 * lo:.1f}–"
            f"{1000 * hi:.1f}) | {1000 * r['max_error_m']:.0f} | {r['tension_tv_n_per_s']:.0f} "
            f"| {r['tension_hf_fraction']:.3f} | {r['infeasible_fraction']:.3f} "
            f"| {r['failure_rate']:.2f} | {r['cable_energy_j'] / 1000:.2f} |\n"
        )
    if any(r["privileged"] for r in rows):
        out.write(
            "\n† privileged: reads the true wind force, an upper bound rather than a controller.\n"
        )
    for title, key, scale, digits in (
        ("RMSE [mm]", "per_scenario_rmse_m", 1000.0, 1),
        ("Tension total variation [N/s]", "per_scenario_tv_n_per_s", 1.0, 0),
    ):
        out.write(f"\n{title} per scenario:\n\n")
        out.write("| scenario | " + " | ".join(r["policy"] for r in rows) + " |\n")
        out.write("|---|" + "---:|" * len(rows) + "\n")
        for s in rows[0][key] if rows else []:
            cells = " | ".join(f"{scale * r[key][s]:.{digits}f}" for r in rows)
            out.write(f"| {s} | {cells} |\n")
    return out.getvalue()


def _csv(rows: list[dict[str, Any]]) -> str:
    out = io.StringIO()
    scenarios = list(rows[0]["per_scenario_rmse_m"]) if rows else []
    fields = ["rank", "policy", *METRICS, *[f"rmse_m[{s}]" for s in scenarios]]
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(fields)
    for r in rows:
        writer.writerow(
            [
                r["rank"],
                r["policy"],
                *[repr(float(r[m])) for m in METRICS],
                *[repr(float(r["per_scenario_rmse_m"][s])) for s in scenarios],
            ]
        )
    return out.getvalue()


def write_leaderboard(
    out_dir: str | Path, results: Mapping[str, Mapping[str, Any]], meta: Mapping[str, Any]
) -> list[Path]:
    """Write leaderboard.md, .csv and .json into ``out_dir``; returns the paths."""
    out_dir = Path(out_dir)
    rows = leaderboard_rows(results)
    episodes = next(iter(results.values()))["episodes"] if results else 0
    doc = {"meta": dict(meta), "ranking": rows, "results": results}
    paths = [out_dir / "leaderboard.md", out_dir / "leaderboard.csv", out_dir / "leaderboard.json"]
    texts = [_markdown(rows, meta, episodes), _csv(rows), json.dumps(doc, indent=2) + "\n"]
    for path, text in zip(paths, texts, strict=True):
        write_atomic(path, text)
    return paths


# ------------------------------------------------------------------------- figures
def plot_scenario(out_dir: str | Path, scenario: str, records: Mapping[str, Any]) -> list[Path]:
    """The paper-style figures of one scenario from recorded runs of several policies.

    ``records`` maps a policy name to the ``Rollout.record`` of its first seed (arrays of
    shape (steps, N, ...), robot 0 is drawn). Writes wind, position and velocity tracking
    per axis (desired vs each policy), tensions and the 3-D path.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []

    def save(fig: Figure, stem: str) -> None:
        path = out_dir / f"{stem}_{scenario}.png"
        fd, tmp = tempfile.mkstemp(dir=out_dir, prefix=f".{path.name}.", suffix=".png")
        os.close(fd)
        try:
            fig.savefig(tmp, dpi=110)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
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
