"""Tables, result files and the leaderboard of the evaluator (figures: :mod:`.figures`).

The leaderboard is one document (:func:`leaderboard_doc`, the ``leaderboard.json``
layout of ``docs/design.md`` §9) and its Markdown and CSV views are rendered from it alone,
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
import re
from collections.abc import Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

from cable_env.bench import files, metrics, scoring
from cable_env.bench.figures import pareto_png, plot_pareto, plot_scenario
from cable_env.bench.provenance import git_sha
from cable_env.bench.records import PolicyResult

__all__ = [
    "escape_markdown",
    "format_table",
    "leaderboard_doc",
    "plot_pareto",
    "plot_scenario",
    "results_from_leaderboard",
    "run_meta",
    "write_atomic",
    "write_leaderboard",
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
    )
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
    return {"meta": doc_meta, "scenarios": scenarios, "policies": policies, "ranking": ranking}


def results_from_leaderboard(doc: Mapping[str, Any]) -> dict[str, PolicyResult]:
    """The per-policy results a ``leaderboard.json`` was made from (to extend or merge it)."""
    return {
        p: PolicyResult.from_json({**entry, "policy": p, "scenarios": doc["scenarios"]})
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
    heads = [f"{h.header()} (95 % CI)" for h in track.headlines]
    out += "| rank | policy | " + " | ".join(heads) + " |\n"
    out += "|---:|---|" + "---:|" * len(heads) + "\n"
    for p in doc["ranking"][track.name]:
        entry = doc["policies"][p]["tracks"][track.name]
        cells = [_with_ci(entry[h.key], entry[h.ci_key], h.fmt, h.scale) for h in track.headlines]
        rank = "—" if entry["rank"] is None else str(entry["rank"])
        marker = " †" if doc["policies"][p]["privileged"] else ""
        out += f"| {rank} | {escape_markdown(p)}{marker} | " + " | ".join(cells) + " |\n"
    return out + (f"\n{track.note}\n" if track.note else "")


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


def _metric_section(doc: Mapping[str, Any], metric: metrics.Metric) -> str:
    order = doc["ranking"][scoring.TRACK_NAMES[0]]
    out = f"\n## {metric.header(long=True)} per scenario (mean over seeds)\n\n"
    out += "| scenario | track | " + " | ".join(map(escape_markdown, order)) + " |\n"
    out += "|---|---|" + "---:|" * len(order) + "\n"
    for name, e in doc["scenarios"].items():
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
            t = entry["tracks"][track.name]
            row.append("" if t["rank"] is None else str(t["rank"]))
            for h in track.headlines:
                ci = t[h.ci_key] or (None, None)
                row += [value(t[h.key]), value(ci[0]), value(ci[1])]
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
    """Write leaderboard.md, .csv, .json and pareto.png into ``out_dir``; returns the paths.

    The three text files are views of one :func:`leaderboard_doc` (``doc``, if already
    made from ``results`` and ``meta``); they and the figure are replaced together.
    """
    out_dir = Path(out_dir)
    doc = leaderboard_doc(results, meta) if doc is None else doc
    pareto = pareto_png(
        {
            p: {**e["tracks"]["tracking"], "privileged": e["privileged"]}
            for p, e in doc["policies"].items()
        }
    )
    texts: dict[Path, str | bytes] = {
        out_dir / "leaderboard.md": _markdown(doc),
        out_dir / "leaderboard.csv": _csv(doc),
        out_dir / "leaderboard.json": json.dumps(doc, indent=2) + "\n",
    }
    if pareto is not None:
        texts[out_dir / "pareto.png"] = pareto
    # The views of one result and its figure change together: a Ctrl-C cannot split
    # them, and a failed write (a full disk) leaves every one of them as it was.
    files.write_together(texts)
    return list(texts)
