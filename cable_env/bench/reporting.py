"""Tables, result files and the leaderboard of the evaluator (figures: :mod:`.figures`).

The leaderboard is one document (:func:`leaderboard_doc`, the ``leaderboard.json``
layout of ``docs/design.md`` §9) and its Markdown, CSV and HTML views
(:mod:`cable_env.bench.webpage`) are rendered from it alone, so the files cannot disagree.

Files are written through :mod:`cable_env.bench.files` (a temporary file in the target's
folder, then a rename; through symlinks, devices in place, the usual mode), so an
interrupted run leaves the previous results intact and never a truncated file, and the
leaderboard's files change together.
"""

from __future__ import annotations

import csv
import io
import json
import platform
import re
from collections.abc import Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

from cable_env.bench import files, metrics, scoring, stress
from cable_env.bench.figures import fragility_png, pareto_png, plot_pareto, plot_scenario
from cable_env.bench.provenance import git_sha
from cable_env.bench.records import PolicyResult
from cable_env.bench.webpage import leaderboard_page

__all__ = [
    "escape_markdown",
    "format_ladders",
    "format_table",
    "leaderboard_doc",
    "plot_pareto",
    "plot_scenario",
    "results_from_leaderboard",
    "run_meta",
    "track_table",
    "write_atomic",
    "write_leaderboard",
    "write_leaderboard_views",
]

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


def shown(report: str) -> list[metrics.Metric]:
    """The metrics of :data:`cable_env.bench.metrics.METRICS` that ``report`` shows."""
    return [m for m in metrics.METRICS.values() if m.shows_in(report)]


def format_table(result: PolicyResult) -> str:
    """Plain-text table of one policy's result: a row per scenario and the overall row."""
    columns = shown("console")
    headers = ["scenario", "track", *[m.header() for m in columns]]
    rows = []
    for part in result.scenarios:
        cells = [_cell(part.summary[m.key], m.scale) for m in columns]
        rows.append([part.name, part.track or "-", *cells])
    rows.append(["overall", "", *[_cell(result.overall[m.key], m.scale) for m in columns]])
    return _aligned(headers, rows)


def format_ladders(result: PolicyResult) -> str:
    """Plain-text summary of one policy's ladders: per ladder its feasibility limit and
    the policy's tolerance, then RMSE and failure rate per level."""
    doc = result.to_json()
    lines = []
    for name, lad in doc["ladders"].items():
        limit, tol = lad["feasibility_limit"], lad["tolerance"]
        n = len(lad["levels"])
        shown_tol = "none" if tol is None else f"{tol:g} ({lad['tolerance_index'] + 1} of {n})"
        lines.append(
            f"ladder {name} ({lad['field']}): feasibility limit "
            f"{'none' if limit is None else format(limit, 'g')}, tolerance {shown_tol}"
        )
        lines.append(
            "  " + "  ".join(
                f"{lv:g}: {1000 * r:.1f} mm{f' ({f:.0%} fail)' if f > 0 else ''}"
                for lv, r, f in zip(lad["levels"], lad["rmse_m"], lad["failure_rate"], strict=True)
            )
        )  # fmt: skip
    return "\n".join(lines)


# ------------------------------------------------------------------ leaderboard
# Markdown syntax a name could carry: each is printed escaped (CommonMark lets any ASCII
# punctuation be escaped by a backslash; GFM tables split cells at an unescaped "|").
_MARKDOWN_SPECIAL = re.compile(r"([\\`*_{}\[\]<>()#+!|~&$@])")
_CONTROL_OR_SPACE = re.compile(r"[\s\x00-\x1f\x7f]+")


def escape_markdown(text: object) -> str:
    """``text`` as literal Markdown on one line: whitespace and control characters become
    one space, Markdown, HTML and table syntax is backslash-escaped."""
    line = _CONTROL_OR_SPACE.sub(" ", str(text)).strip()
    return _MARKDOWN_SPECIAL.sub(r"\\\1", line)


def leaderboard_doc(
    results: Mapping[str, PolicyResult], meta: Mapping[str, Any], seed: int = 0
) -> dict[str, Any]:
    """The leaderboard's data (the ``leaderboard.json`` layout of ``docs/design.md`` §9).

    Args:
        results: ``{policy: result}``, all on the same scenarios and seeds.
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
    scenarios = first.describe()

    def layout(res: PolicyResult) -> dict[str, tuple[Any, list[int]]]:
        return {s.name: (s.track, list(s.seeds)) for s in res.scenarios}

    for policy, res in results.items():
        if layout(res) != layout(first):
            raise ValueError(
                f"policy {policy!r} was scored on other scenarios, tracks or seeds "
                f"than {first_name!r}"
            )
    privileged = {p: r.privileged for p, r in results.items()}
    tracks = scoring.track_scores(
        {p: r.per_seed() for p, r in results.items()},
        {s.name: s.track for s in first.scenarios},
        privileged,
        seed=seed,
        seeds={p: {s.name: list(s.seeds) for s in r.scenarios} for p, r in results.items()},
        ladders=first.ladders,
    )
    for policy, res in results.items():
        if res.ladders != first.ladders:
            raise ValueError(
                f"policy {policy!r} was scored on other ladders than {first_name!r} "
                f"({[x.name for x in res.ladders]} against {[x.name for x in first.ladders]})"
            )
    ladders = {}
    for lad in first.ladders:
        limit, index = stress.feasibility(lad, scenarios)
        ladders[lad.name] = {
            **lad.to_json(),
            "feasibility_limit": limit,
            "feasibility_index": index,
        }
    policies = {}
    for p, res in results.items():
        policies[p] = {
            "privileged": res.privileged,
            "provenance": res.provenance,
            "tracks": tracks[p],
            "per_scenario": res.per_scenario(),
            "per_seed": res.per_seed(),
            "overall": res.overall,
            "episodes": res.episodes,
        }
    ranking = {t: _ordered(policies, t) for t in scoring.TRACK_NAMES}
    doc_meta = {
        **dict(meta),
        "reference": scoring.REFERENCE,
        "baseline": scoring.BASELINE,
        "bootstrap": {"resamples": scoring.RESAMPLES, "level": scoring.LEVEL, "seed": seed},
    }
    return {
        "meta": doc_meta,
        "scenarios": scenarios,
        "ladders": ladders,
        "policies": policies,
        "ranking": ranking,
    }


def results_from_leaderboard(doc: Mapping[str, Any]) -> dict[str, PolicyResult]:
    """The per-policy results a ``leaderboard.json`` was made from (to extend or merge it)."""
    ladders = doc.get("ladders") or {}
    return {
        p: PolicyResult.from_json(
            {**entry, "policy": p, "scenarios": doc["scenarios"], "ladders": ladders}
        )
        for p, entry in doc["policies"].items()
    }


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
    if ci is None:  # a headline without an interval (the stress track's)
        return _num(x, fmt, scale)
    return f"{_num(x, fmt, scale)} ({_num(ci[0], fmt, scale)}–{_num(ci[1], fmt, scale)})"


def _intro(doc: Mapping[str, Any]) -> str:
    meta, scenarios, policies = doc["meta"], doc["scenarios"], doc["policies"]
    seeds = " ".join(str(s) for s in meta["seeds"])
    counts = ", ".join(
        f"{sum(e['track'] == t for e in scenarios.values())} {t}" for t in scoring.TRACK_NAMES
    )
    episodes = next(iter(policies.values()))["episodes"]
    return (
        f"{len(scenarios)} scenarios ({counts}), seeds {seeds}, {episodes} episodes per "
        f"policy, {escape_markdown(meta.get('preset', 'tuned'))} gains; "
        f"git {escape_markdown(str(meta['git_sha'])[:10])}. "
        "Tracks are assigned by the audit of each scenario (below), never by hand; "
        "intervals are 95 % stratified bootstrap intervals (seeds resampled within each "
        "scenario). Ranks: by the first column; values equal to three significant digits "
        "are ordered by the second column, and policies equal in both share a rank.\n"
    )


def _track_section(doc: Mapping[str, Any], track: scoring.Track) -> str:
    names = [s for s, e in doc["scenarios"].items() if e["track"] == track.name]
    out = f"\n## {track.title}\n\n"
    if not names:
        return out + "No scenario of this run is in this track.\n"
    out += f"Scenarios: {', '.join(map(escape_markdown, names))}.\n\n"
    out += track_table(doc, track.name)
    return out + (f"\n{track.note}\n" if track.note else "")


def track_table(doc: Mapping[str, Any], track_name: str) -> str:
    """The Markdown ranking table of one track of a leaderboard document: rank, policy
    (``†`` if privileged) and each headline with its interval, in rank order."""
    track = next((t for t in scoring.TRACKS if t.name == track_name), None)
    if track is None:
        raise ValueError(f"no track {track_name!r}; the tracks: {', '.join(scoring.TRACK_NAMES)}")
    heads = [track.header(h) for h in track.headlines]
    out = "| rank | policy | " + " | ".join(heads) + " |\n"
    out += "|---:|---|" + "---:|" * len(heads) + "\n"
    for p in doc["ranking"][track.name]:
        entry = doc["policies"][p]["tracks"][track.name]
        cells = [_with_ci(entry[h.key], entry[h.ci_key], h.fmt, h.scale) for h in track.headlines]
        rank = "—" if entry["rank"] is None else str(entry["rank"])
        marker = " †" if doc["policies"][p]["privileged"] else ""
        out += f"| {rank} | {escape_markdown(p)}{marker} | " + " | ".join(cells) + " |\n"
    return out


def _audit_section(doc: Mapping[str, Any]) -> str:
    out = "\n## Audit: the reference's capacity margin (no controller involved)\n\n"
    out += "| scenario | track | min margin [N] | infeasible fraction |\n"
    out += "|---|---|---:|---:|\n"
    for name, e in doc["scenarios"].items():
        a = e["audit"]
        out += (
            f"| {escape_markdown(name)} | {e['track']} | {a['min_margin_n']:.1f} "
            f"| {a['infeasible_fraction']:.3f} |\n"
        )
    return out


def ladder_section(doc: Mapping[str, Any], level: int = 2) -> str:
    """Per ladder: its feasibility limit, then each policy's tolerance and RMSE per level
    (Markdown; ``level`` is the heading level of the section, its ladders one below)."""
    ladders = doc.get("ladders") or {}
    if not ladders:
        return ""
    order = doc["ranking"]["stress"]
    out = (
        f"\n{'#' * level} Stress ladders: RMSE [mm] per level (mean over seeds; "
        "✗: some episode failed)\n"
    )
    for name, lad in ladders.items():
        limit = lad["feasibility_limit"]
        tols = [doc["policies"][p]["tracks"]["stress"]["ladders"][name]["tolerance_index"]
                for p in order if not doc["policies"][p]["privileged"]]  # fmt: skip
        shown = sorted({-1 if t is None else t for t in tols}) or [-1]
        levels = lad["levels"]
        span = ", ".join("none" if t < 0 else f"{levels[t]:g}" for t in (shown[0], shown[-1]))
        bound = f"tolerances (not privileged) from {span.replace(', ', ' to ')}"
        limit_index = lad["feasibility_index"]
        best = shown[-1]
        if limit_index is not None and best >= 0 and limit_index < len(levels) - 1:
            past = best - limit_index
            where = (
                "at the feasibility limit"
                if past == 0
                else f"{abs(past)} level{'s' * (abs(past) > 1)} "
                f"{'past' if past > 0 else 'short of'} the feasibility limit"
            )
            sharing = sum(t == best for t in tols)
            bound += f"; the best ({sharing} of {len(tols)}) {where}"
        out += (
            f"\n{'#' * (level + 1)} {escape_markdown(name)}: `{lad['field']}` from "
            f"{levels[0]:g} to {levels[-1]:g}\n\n"
            f"Feasibility limit (audit): {'none' if limit is None else format(limit, 'g')}; "
            f"{bound}.\n\n"
        )
        out += "| policy | tolerance | " + " | ".join(f"{v:g}" for v in lad["levels"]) + " |\n"
        out += "|---|---:|" + "---:|" * len(lad["levels"]) + "\n"
        for p in order:
            entry = doc["policies"][p]["tracks"]["stress"]["ladders"][name]
            tol = "none" if entry["tolerance"] is None else f"{entry['tolerance']:g}"
            cells = [
                f"{1000 * r:.1f}{' ✗' if f > 0 else ''}"
                for r, f in zip(entry["rmse_m"], entry["failure_rate"], strict=True)
            ]
            marker = " †" if doc["policies"][p]["privileged"] else ""
            out += f"| {escape_markdown(p)}{marker} | {tol} | " + " | ".join(cells) + " |\n"
    return out


def _metric_section(doc: Mapping[str, Any], metric: metrics.Metric) -> str:
    order = doc["ranking"][scoring.TRACK_NAMES[0]]
    out = f"\n## {metric.header(long=True)} per scenario (mean over seeds)\n\n"
    out += "| scenario | track | " + " | ".join(map(escape_markdown, order)) + " |\n"
    out += "|---|---|" + "---:|" * len(order) + "\n"
    for name, e in doc["scenarios"].items():
        if e["track"] == "stress":  # the ladder levels: in their own section
            continue
        cells = " | ".join(
            format(metric.scale * doc["policies"][p]["per_scenario"][name][metric.key]["mean"],
                   metric.fmt)
            for p in order
        )  # fmt: skip
        out += f"| {escape_markdown(name)} | {e['track']} | {cells} |\n"
    return out


def _markdown(doc: Mapping[str, Any]) -> str:
    out = [_intro(doc), *(_track_section(doc, t) for t in scoring.TRACKS)]
    if any(p["privileged"] for p in doc["policies"].values()):
        out.append(
            "\n† privileged: reads the true wind force (or the true plant), an upper bound "
            "rather than a controller.\n"
        )
    out.append(ladder_section(doc))
    out.append(_audit_section(doc))
    out += [_metric_section(doc, m) for m in shown("markdown")]
    return "".join(out)


def csv_fields(doc: Mapping[str, Any]) -> list[str]:
    """Columns of ``leaderboard.csv``: per track its rank, headlines and their intervals,
    then each CSV metric's mean per scenario."""
    fields = ["policy", "privileged"]
    for track in scoring.TRACKS:
        fields.append(f"{track.name}.rank")
        for h in track.headlines:
            key = f"{track.name}.{h.key}"
            fields += [key, f"{key}.lo", f"{key}.hi"]
    for m in shown("csv"):
        fields += [f"{m.key}[{s}]" for s in doc["scenarios"]]
    return fields


def _csv(doc: Mapping[str, Any]) -> str:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(csv_fields(doc))

    def value(x: Any) -> str:
        return "" if x is None else repr(float(x))

    for p in doc["ranking"][scoring.TRACK_NAMES[0]]:
        entry = doc["policies"][p]
        row = [p, str(entry["privileged"]).lower()]
        for track in scoring.TRACKS:
            t = entry["tracks"].get(track.name) or dict.fromkeys(["rank"])
            row.append("" if t["rank"] is None else str(t["rank"]))
            for h in track.headlines:
                ci = t.get(h.ci_key) or (None, None)
                row += [value(t.get(h.key)), value(ci[0]), value(ci[1])]
        for m in shown("csv"):
            row += [value(entry["per_scenario"][s][m.key]["mean"]) for s in doc["scenarios"]]
        writer.writerow(row)
    return out.getvalue()


def write_leaderboard(
    out_dir: str | Path,
    results: Mapping[str, PolicyResult],
    meta: Mapping[str, Any],
    *,
    doc: Mapping[str, Any] | None = None,
) -> list[Path]:
    """Write leaderboard.md, .csv, .json, index.html, pareto.png and fragility.png (with
    ladders) into ``out_dir``.

    The four text files are views of one :func:`leaderboard_doc` (``doc``, if already
    made from ``results`` and ``meta``); they and the figures are replaced together.
    Returns the paths.
    """
    doc = leaderboard_doc(results, meta) if doc is None else doc
    return write_leaderboard_views(out_dir, doc)


def write_leaderboard_views(out_dir: str | Path, doc: Mapping[str, Any]) -> list[Path]:
    """The files of :func:`write_leaderboard` from its document alone (no episode is run).

    ``python scripts/render_leaderboard.py`` rewrites a leaderboard folder's views from its
    ``leaderboard.json`` this way; the JSON is written back unchanged.
    """
    out_dir = Path(out_dir)
    pareto = pareto_png(
        {
            p: {**e["tracks"]["tracking"], "privileged": e["privileged"]}
            for p, e in doc["policies"].items()
        }
    )
    fragility = fragility_png(
        doc.get("ladders") or {},
        {
            p: {"ladders": {}, **e["tracks"].get("stress", {}), "privileged": e["privileged"]}
            for p, e in doc["policies"].items()
        },
    )
    pngs = {"pareto.png": pareto, "fragility.png": fragility}
    figures = {name: png for name, png in pngs.items() if png is not None}
    texts: dict[Path, str | bytes] = {
        out_dir / "leaderboard.md": _markdown(doc),
        out_dir / "leaderboard.csv": _csv(doc),
        out_dir / "leaderboard.json": json.dumps(doc, indent=2) + "\n",
        out_dir / "index.html": leaderboard_page(doc, figures),
    }
    texts.update({out_dir / name: png for name, png in figures.items()})
    # The views of one result and its figures change together: a Ctrl-C cannot split
    # them, and a failed write (a full disk) leaves every one of them as it was.
    files.write_together(texts)
    return list(texts)
