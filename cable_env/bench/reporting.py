"""Tables, result files and the leaderboard of the evaluator (figures: :mod:`.figures`).

The leaderboard is one document (:func:`leaderboard_doc`, the ``leaderboard.json``
layout of ``DESIGN.md`` §9) and its Markdown and CSV views are rendered from it alone,
so the three files cannot disagree.

Files are written through :mod:`cable_env.bench.files` (a temporary file in the target's
folder, then a rename; through symlinks, devices in place, the usual mode), so an
interrupted run leaves the previous results intact and never a truncated file, and the
leaderboard's three files change together.
"""

from __future__ import annotations

import csv
import io
import json
import platform
from collections.abc import Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

from cable_env.bench import files, scoring
from cable_env.bench.figures import plot_pareto, plot_scenario
from cable_env.bench.provenance import git_sha

__all__ = [
    "format_table",
    "leaderboard_doc",
    "plot_pareto",
    "plot_scenario",
    "results_from_leaderboard",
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
    ("clipped_fraction", "clipped", 1.0),
    ("failure_rate", "failures", 1.0),
)
PACKAGES = ("numpy", "scipy", "numba", "gymnasium", "stable-baselines3", "torch", "matplotlib")


def write_atomic(path: str | Path, text: str | bytes) -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`cable_env.bench.files.write_atomic`)."""
    return files.write_atomic(path, text)


def run_meta(seeds: Sequence[int], scenario_hashes: Mapping[str, str]) -> dict[str, Any]:
    """Provenance of a result: code version, package versions, seeds, scenario digests."""
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return {
        "git_sha": git_sha() or "unknown",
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


def _aligned(headers: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(str(r[i])) for r in [headers, *rows]) for i in range(len(headers))]

    def line(cells: list[str]) -> str:
        return "  ".join(
            c.ljust(w) if i < 2 else c.rjust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        )

    return "\n".join([line(headers), "  ".join("-" * w for w in widths), *map(line, rows)])


def format_table(result: Mapping[str, Any]) -> str:
    """Plain-text table of one policy's result: a row per scenario and the overall row."""
    headers = ["scenario", "track", *[h for _, h, _ in TABLE_COLUMNS]]
    rows = []
    for name, stats in result["per_scenario"].items():
        track = result["scenarios"][name].get("track") or "-"
        rows.append([name, track, *[_cell(stats[m], s) for m, _, s in TABLE_COLUMNS]])
    rows.append(["overall", "", *[_cell(result["overall"][m], s) for m, _, s in TABLE_COLUMNS]])
    return _aligned(headers, rows)


# ------------------------------------------------------------------ leaderboard
def leaderboard_doc(
    results: Mapping[str, Mapping[str, Any]], meta: Mapping[str, Any], seed: int = 0
) -> dict[str, Any]:
    """The leaderboard's data (the ``leaderboard.json`` layout of ``DESIGN.md`` §9).

    Args:
        results: ``{policy: result}``, each result in the layout of
            :func:`cable_env.bench.evaluation.evaluate` plus ``privileged`` (and
            ``provenance`` for a user's policy), all on the same scenarios and seeds.
        meta: provenance (:func:`run_meta` plus wall time and the like).
        seed: of the bootstrap intervals.

    Returns:
        ``{"meta", "scenarios": {name: {track, audit, scenario_hash, episodes, seeds}},
        "policies": {name: {privileged, provenance, tracks, per_scenario, per_seed,
        overall, episodes}}, "ranking": {track: [policy, ...]}}``; ``tracks`` come from
        :func:`cable_env.bench.scoring.track_scores`.

    Raises:
        ValueError: no results, or results on different scenarios, tracks or seeds.
    """
    if not results:
        raise ValueError("the leaderboard needs at least one policy")
    first_name, first = next(iter(results.items()))
    scenarios = {name: dict(entry) for name, entry in first["scenarios"].items()}
    for policy, res in results.items():
        same = {n: (e["track"], e["seeds"]) for n, e in res["scenarios"].items()}
        if same != {n: (e["track"], e["seeds"]) for n, e in scenarios.items()}:
            raise ValueError(
                f"policy {policy!r} was scored on other scenarios, tracks or seeds "
                f"than {first_name!r}"
            )
    privileged = {p: bool(r.get("privileged", False)) for p, r in results.items()}
    tracks = scoring.track_scores(
        {p: r["per_seed"] for p, r in results.items()},
        {n: e["track"] for n, e in scenarios.items()},
        privileged,
        seed=seed,
        seeds={p: {n: e["seeds"] for n, e in r["scenarios"].items()} for p, r in results.items()},
    )
    policies = {}
    for p, res in results.items():
        policies[p] = {
            "privileged": privileged[p],
            "provenance": res.get("provenance"),
            "tracks": tracks[p],
            "per_scenario": res["per_scenario"],
            "per_seed": res["per_seed"],
            "overall": res["overall"],
            "episodes": res["episodes"],
        }
    ranking = {t: _ordered(policies, t) for t in scoring.TRACKS}
    doc_meta = {
        **dict(meta),
        "reference": scoring.REFERENCE,
        "baseline": scoring.BASELINE,
        "bootstrap": {"resamples": scoring.RESAMPLES, "level": scoring.LEVEL, "seed": seed},
    }
    return {"meta": doc_meta, "scenarios": scenarios, "policies": policies, "ranking": ranking}


def results_from_leaderboard(doc: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """The per-policy results a ``leaderboard.json`` was made from (to extend or merge it)."""
    out = {}
    for p, entry in doc["policies"].items():
        out[p] = {
            "policy": p,
            "privileged": entry["privileged"],
            "scenarios": {n: dict(e) for n, e in doc["scenarios"].items()},
            "per_scenario": entry["per_scenario"],
            "per_seed": entry["per_seed"],
            "overall": entry["overall"],
            "episodes": entry["episodes"],
        }
        if entry.get("provenance") is not None:
            out[p]["provenance"] = entry["provenance"]
    return out


def _ordered(policies: Mapping[str, Mapping[str, Any]], track: str) -> list[str]:
    """Policies by their rank in ``track`` (unranked last), ties by name."""

    def key(p: str) -> tuple[float, str]:
        rank = policies[p]["tracks"][track]["rank"]
        return (float("inf") if rank is None else rank, p)

    return sorted(policies, key=key)


def _num(x: float | None, fmt: str, scale: float = 1.0) -> str:
    return "—" if x is None else format(scale * x, fmt)


def _with_ci(x: float | None, ci: Sequence[float] | None, fmt: str, scale: float = 1.0) -> str:
    if x is None:
        return "—"
    return f"{_num(x, fmt, scale)} ({_num(ci[0], fmt, scale)}–{_num(ci[1], fmt, scale)})"


# Markdown and CSV columns per track: header, key, key of its 95 % interval, format, scale.
MD_COLUMNS = {
    "tracking": (
        ("RMSE ratio to msmc (95 % CI)", "rmse_ratio_gmean", "rmse_ratio_ci95", "#.3g", 1.0),
        ("TV ratio to msmc (95 % CI)", "tv_ratio_gmean", "tv_ratio_ci95", "#.3g", 1.0),
        ("score IQM (95 % CI)", "score_iqm", "score_iqm_ci95", ".1f", 1.0),
        (
            "P(better than msmc) (95 % CI)",
            "prob_improvement",
            "prob_improvement_ci95",
            ".2f",
            1.0,
        ),
    ),
    "reaching": (
        ("reach time [s] (95 % CI)", "reach_time_s", "reach_time_s_ci95", "#.3g", 1.0),
        (
            "RMSE after reach [mm] (95 % CI)",
            "rmse_after_reach_m",
            "rmse_after_reach_m_ci95",
            "#.3g",
            1000.0,
        ),
    ),
    "survival": (
        ("failure rate (95 % CI)", "failure_rate", "failure_rate_ci95", ".2f", 1.0),
        ("max excursion [mm] (95 % CI)", "max_excursion_m", "max_excursion_m_ci95", ".0f", 1000.0),
        (
            "time beyond 10 cm [s] (95 % CI)",
            "time_beyond_10cm_s",
            "time_beyond_10cm_s_ci95",
            ".2f",
            1.0,
        ),
        ("recovery time [s] (95 % CI)", "recovery_time_s", "recovery_time_s_ci95", ".2f", 1.0),
    ),
}
TRACK_TITLES = {
    "tracking": "Tracking track: feasible references, starting on them. Headline: the "
    "geometric mean over (scenario, seed) of the RMSE ratio to msmc on the same seed",
    "reaching": "Reaching track: feasible references, starting off them. Headline: the "
    "reach time (into 5 cm for good), then the RMSE after it",
    "survival": "Survival track: some seed's reference needs more than the cables can give. "
    "Headline: the failure rate, then the max excursion",
}


def _markdown(doc: Mapping[str, Any]) -> str:
    meta, scenarios, policies = doc["meta"], doc["scenarios"], doc["policies"]
    out = io.StringIO()
    seeds = " ".join(str(s) for s in meta["seeds"])
    counts = ", ".join(
        f"{sum(e['track'] == t for e in scenarios.values())} {t}" for t in scoring.TRACKS
    )
    episodes = next(iter(policies.values()))["episodes"]
    out.write(
        f"{len(scenarios)} scenarios ({counts}), seeds {seeds}, {episodes} episodes per "
        f"policy, {meta.get('preset', 'tuned')} gains; git {str(meta['git_sha'])[:10]}. "
        "Tracks are assigned by the audit of each scenario (below), never by hand; "
        "intervals are 95 % stratified bootstrap intervals (seeds resampled within each "
        "scenario). Ranks: by the first column; values equal to three significant digits "
        "are ordered by the second column, and policies equal in both share a rank.\n"
    )
    privileged_any = any(p["privileged"] for p in policies.values())
    for track in scoring.TRACKS:
        names = [s for s, e in scenarios.items() if e["track"] == track]
        out.write(f"\n## {TRACK_TITLES[track]}\n\n")
        if not names:
            out.write("No scenario of this run is in this track.\n")
            continue
        out.write(f"Scenarios: {', '.join(names)}.\n\n")
        columns = MD_COLUMNS[track]
        out.write("| rank | policy | " + " | ".join(c[0] for c in columns) + " |\n")
        out.write("|---:|---|" + "---:|" * len(columns) + "\n")
        for p in doc["ranking"][track]:
            entry = policies[p]["tracks"][track]
            cells = [_with_ci(entry[k], entry[c], f, s) for _, k, c, f, s in columns]
            rank = "—" if entry["rank"] is None else str(entry["rank"])
            marker = " †" if policies[p]["privileged"] else ""
            out.write(f"| {rank} | {p}{marker} | " + " | ".join(cells) + " |\n")
        if track == "tracking":
            out.write(
                "\nscore: 100 (RMSE_smc − RMSE) / (RMSE_smc − RMSE of the best privileged "
                "policy), per (scenario, seed), interquartile mean. P(better than msmc): per "
                "scenario the chance that a random episode beats a random msmc episode on "
                "RMSE (ties ½), averaged over scenarios. Figure: `pareto.png`.\n"
            )
    if privileged_any:
        out.write(
            "\n† privileged: reads the true wind force (or the true plant), an upper bound "
            "rather than a controller.\n"
        )
    out.write("\n## Audit: the reference's capacity margin (no controller involved)\n\n")
    out.write("| scenario | track | min margin [N] | infeasible fraction |\n")
    out.write("|---|---|---:|---:|\n")
    for name, e in scenarios.items():
        a = e["audit"]
        out.write(
            f"| {name} | {e['track']} | {a['min_margin_n']:.1f} "
            f"| {a['infeasible_fraction']:.3f} |\n"
        )
    order = doc["ranking"]["tracking"]
    for title, metric, scale, digits in (
        ("RMSE [mm]", "rmse_m", 1000.0, 1),
        ("Tension total variation [N/s]", "tension_tv_n_per_s", 1.0, 0),
        ("Max error [mm]", "max_error_m", 1000.0, 0),
        ("Failure rate", "failure_rate", 1.0, 2),
    ):
        out.write(f"\n## {title} per scenario (mean over seeds)\n\n")
        out.write("| scenario | track | " + " | ".join(order) + " |\n")
        out.write("|---|---|" + "---:|" * len(order) + "\n")
        for name, e in scenarios.items():
            cells = " | ".join(
                f"{scale * policies[p]['per_scenario'][name][metric]['mean']:.{digits}f}"
                for p in order
            )
            out.write(f"| {name} | {e['track']} | {cells} |\n")
    return out.getvalue()


def csv_fields(doc: Mapping[str, Any]) -> list[str]:
    """Columns of ``leaderboard.csv``: per track its rank, headlines and their intervals."""
    fields = ["policy", "privileged"]
    for track, columns in MD_COLUMNS.items():
        fields.append(f"{track}.rank")
        for _, key, _, _, _ in columns:
            fields += [f"{track}.{key}", f"{track}.{key}.lo", f"{track}.{key}.hi"]
    fields += [f"rmse_m[{s}]" for s in doc["scenarios"]]
    fields += [f"tension_tv_n_per_s[{s}]" for s in doc["scenarios"]]
    return fields


def _csv(doc: Mapping[str, Any]) -> str:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(csv_fields(doc))

    def value(x: Any) -> str:
        return "" if x is None else repr(float(x))

    for p in doc["ranking"]["tracking"]:
        entry = doc["policies"][p]
        row = [p, str(entry["privileged"]).lower()]
        for track, columns in MD_COLUMNS.items():
            t = entry["tracks"][track]
            row.append("" if t["rank"] is None else str(t["rank"]))
            for _, key, ci_key, _, _ in columns:
                ci = t[ci_key] or (None, None)
                row += [value(t[key]), value(ci[0]), value(ci[1])]
        row += [value(entry["per_scenario"][s]["rmse_m"]["mean"]) for s in doc["scenarios"]]
        row += [
            value(entry["per_scenario"][s]["tension_tv_n_per_s"]["mean"]) for s in doc["scenarios"]
        ]
        writer.writerow(row)
    return out.getvalue()


def write_leaderboard(
    out_dir: str | Path,
    results: Mapping[str, Mapping[str, Any]],
    meta: Mapping[str, Any],
    *,
    doc: Mapping[str, Any] | None = None,
) -> list[Path]:
    """Write leaderboard.md, .csv, .json and pareto.png into ``out_dir``; returns the paths.

    The three text files are views of one :func:`leaderboard_doc` (``doc``, if already
    made from ``results`` and ``meta``) and are replaced together; the figure is
    written just before them.
    """
    out_dir = Path(out_dir)
    doc = leaderboard_doc(results, meta) if doc is None else doc
    pareto = plot_pareto(
        out_dir / "pareto.png",
        {
            p: {**e["tracks"]["tracking"], "privileged": e["privileged"]}
            for p, e in doc["policies"].items()
        },
    )
    texts = {
        out_dir / "leaderboard.md": _markdown(doc),
        out_dir / "leaderboard.csv": _csv(doc),
        out_dir / "leaderboard.json": json.dumps(doc, indent=2) + "\n",
    }
    # The three views of one result change together (a Ctrl-C cannot split them).
    files.write_together(texts)
    return [*texts, *([pareto] if pareto is not None else [])]
