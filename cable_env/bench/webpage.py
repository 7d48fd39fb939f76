"""The leaderboard as one self-contained HTML page, ``leaderboard/index.html`` (§13).

:func:`leaderboard_page` renders the document that ``leaderboard.json`` holds (the
layout of ``docs/design.md`` §9) and nothing else, so the page, the Markdown and the CSV
cannot disagree; :func:`cable_env.bench.reporting.write_leaderboard` writes it together
with them. The page needs no network: its styles and script are inline, the figures are
``data:`` URIs, and its Content-Security-Policy allows nothing else. Every table sorts by
any column on a click on its header (numbers numerically, from the ``data-value`` of the
cell; missing values last). Policy and scenario names come from users' files, so every
string is escaped.

Sections: one per track of :data:`cable_env.bench.scoring.TRACKS` that has scenarios; a
track found in the document but not declared there (``stress``) as a generic table of
its numbers; one per ladder of ``doc["ladders"]``; the audit; one per metric of the
Markdown view (:mod:`cable_env.bench.metrics`); provenance.
"""

from __future__ import annotations

import base64
import html
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from cable_env.bench import metrics, scoring

__all__ = ["leaderboard_page"]

MISSING = "—"
PRIVILEGED_MARK = "†"

_CSS = """
body{font:15px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0;
color:#1d2330;background:#fafbfc}
header,main,footer{max-width:1200px;margin:0 auto;padding:0 1.2rem}
header{padding-top:1.2rem}
h1{font-size:1.6rem;margin:.4rem 0}
h2{font-size:1.25rem;margin:2rem 0 .4rem;border-bottom:1px solid #d8dde6;padding-bottom:.2rem}
h3{font-size:1.05rem;margin:1.2rem 0 .3rem}
nav a{margin-right:.9rem}
a{color:#1f5fbf}
code{font-family:ui-monospace,SFMono-Regular,Menlo,monospace;font-size:.9em;
background:#eef1f5;padding:0 .2em;border-radius:3px}
.scroll{overflow-x:auto;margin:.4rem 0 1rem}
table{border-collapse:collapse;background:#fff;font-variant-numeric:tabular-nums}
th,td{border:1px solid #d8dde6;padding:.25rem .55rem;white-space:nowrap}
td.num{text-align:right}
thead th{background:#e9edf3;cursor:pointer;user-select:none;position:sticky;top:0}
thead th:hover{background:#dbe2ec}
thead th[aria-sort=ascending]::after{content:" \\25B2";font-size:.75em}
thead th[aria-sort=descending]::after{content:" \\25BC";font-size:.75em}
tbody tr:nth-child(even){background:#f5f7fa}
tr.privileged td:first-child+td{font-style:italic}
figure{margin:1rem 0}
figure img{max-width:100%;height:auto;border:1px solid #d8dde6;background:#fff}
.note{color:#4a5263;max-width:60rem}
footer{color:#5b6475;font-size:.85rem;padding-bottom:2rem}
"""

# Sorting: a click (or Enter/Space) on a header sorts the body rows by that column;
# a second click reverses. Numbers compare by data-value, text by locale; a cell without
# a value sorts last in both directions, ties keep their original order.
_SCRIPT = """
(function () {
  "use strict";
  function key(cell) {
    if (!cell || cell.dataset.missing === "1") return null;
    if (cell.dataset.value !== undefined) return Number(cell.dataset.value);
    return cell.textContent.trim();
  }
  function compare(a, b) {
    if (a === null || b === null) return 0;
    if (typeof a === "number" && typeof b === "number") return a - b;
    if (typeof a === "number") return -1;
    if (typeof b === "number") return 1;
    return a.localeCompare(b, undefined, {numeric: true});
  }
  function sortBy(table, column, th) {
    var dir = th.getAttribute("aria-sort") === "ascending" ? "descending" : "ascending";
    var sign = dir === "ascending" ? 1 : -1;
    Array.prototype.forEach.call(th.parentNode.cells, function (h) {
      h.removeAttribute("aria-sort");
    });
    th.setAttribute("aria-sort", dir);
    var body = table.tBodies[0];
    var rows = Array.prototype.slice.call(body.rows);
    rows.sort(function (r, s) {
      var a = key(r.cells[column]), b = key(s.cells[column]);
      if (a === null && b !== null) return 1;
      if (b === null && a !== null) return -1;
      return sign * compare(a, b) || Number(r.dataset.order) - Number(s.dataset.order);
    });
    rows.forEach(function (r) { body.appendChild(r); });
  }
  Array.prototype.forEach.call(document.querySelectorAll("table.sortable"), function (t) {
    Array.prototype.forEach.call(t.tHead.rows[0].cells, function (th, i) {
      th.tabIndex = 0;
      th.title = "sort by this column";
      th.addEventListener("click", function () { sortBy(t, i, th); });
      th.addEventListener("keydown", function (e) {
        if (e.key === "Enter" || e.key === " ") { e.preventDefault(); sortBy(t, i, th); }
      });
    });
  });
})();
"""

# Nothing from outside the page: inline styles and script, data: images only.
_CSP = (
    "default-src 'none'; img-src data:; style-src 'unsafe-inline'; "
    "script-src 'unsafe-inline'; base-uri 'none'; form-action 'none'"
)


def _e(text: Any) -> str:
    """``text`` escaped for HTML text and attribute values."""
    return html.escape(str(text), quote=True)


def _prose(text: str) -> str:
    """A Markdown-ish note (``code`` spans only) as escaped HTML."""
    return re.sub(r"`([^`]*)`", r"<code>\1</code>", _e(text))


def _finite(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


class _Cell:
    """One table cell: its shown text and, for a number, the value it sorts by."""

    def __init__(self, text: Any, value: float | None = None, missing: bool = False) -> None:
        self.text, self.value, self.missing = str(text), value, missing

    def html(self) -> str:
        if self.missing:
            return f'<td class="num" data-missing="1">{_e(self.text)}</td>'
        if self.value is None:
            return f"<td>{_e(self.text)}</td>"
        return f'<td class="num" data-value="{self.value!r}">{_e(self.text)}</td>'


def _number(x: Any, fmt: str, scale: float = 1.0, ci: Sequence[Any] | None = None) -> _Cell:
    """A number as ``fmt`` of ``scale · x`` (with its interval), sorted by ``scale · x``."""
    if not _finite(x):
        return _Cell(MISSING if x is None else x, missing=True)
    text = format(scale * x, fmt)
    if ci is not None and len(ci) == 2 and all(_finite(c) for c in ci):
        text += f" ({format(scale * ci[0], fmt)}–{format(scale * ci[1], fmt)})"
    return _Cell(text, float(scale * x))


def _table(headers: Sequence[str], rows: Iterable[tuple[str, Sequence[_Cell]]], label: str) -> str:
    """A sortable table; each row is ``(policy or scenario name, cells)``."""
    head = "".join(f'<th scope="col">{_e(h)}</th>' for h in headers)
    body = []
    for order, (name, cells) in enumerate(rows):
        body.append(
            f'<tr data-order="{order}" data-name="{_e(name)}">'
            + "".join(c.html() for c in cells)
            + "</tr>"
        )
    return (
        f'<div class="scroll"><table class="sortable" data-table="{_e(label)}">'
        f"<thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table></div>"
    )


def _policy_cell(doc: Mapping[str, Any], policy: str) -> _Cell:
    marked = doc["policies"][policy].get("privileged")
    return _Cell(f"{policy} {PRIVILEGED_MARK}" if marked else policy)


def _rank_cell(rank: Any) -> _Cell:
    if isinstance(rank, int) and not isinstance(rank, bool):
        return _Cell(str(rank), float(rank))
    return _Cell(MISSING, missing=True)


def _figure(figures: Mapping[str, bytes], name: str, caption: str) -> str:
    data = base64.b64encode(figures[name]).decode("ascii")
    return (
        f'<figure><img src="data:image/png;base64,{data}" alt="{_e(caption)}">'
        f"<figcaption>{_e(caption)}</figcaption></figure>"
    )


def _ordered(doc: Mapping[str, Any], track: str) -> list[str]:
    """Policies in the document's ranking of ``track`` (then any it does not list)."""
    ranked = list(doc.get("ranking", {}).get(track, []))
    return ranked + [p for p in doc["policies"] if p not in ranked]


def _track_section(doc: Mapping[str, Any], track: scoring.Track, figures: Mapping) -> str:
    names = [s for s, e in doc["scenarios"].items() if e.get("track") == track.name]
    out = f'<section id="{_e(track.name)}"><h2>{_e(track.title)}</h2>'
    out += f"<p>Scenarios: {_e(', '.join(names))}.</p>"
    headers = ["rank", "policy", *[track.header(h) for h in track.headlines]]
    # The stress track: each ladder's tolerance beside the headlines.
    ladders = list(doc.get("ladders") or {}) if track.name == "stress" else []
    headers += [f"tolerance: {n}" for n in ladders]
    rows = []
    for p in _ordered(doc, track.name):
        entry = doc["policies"][p]["tracks"].get(track.name, {})
        cells = [_rank_cell(entry.get("rank")), _policy_cell(doc, p)]
        cells += [
            _number(entry.get(h.key), h.fmt, h.scale, entry.get(h.ci_key)) for h in track.headlines
        ]
        held = entry.get("ladders") or {}
        cells += [_number((held.get(n) or {}).get("tolerance"), "g") for n in ladders]
        rows.append((p, cells))
    out += _table(headers, rows, track.name)
    if track.note:
        out += f'<p class="note">{_prose(track.note)}</p>'
    if track.name == "tracking" and "pareto.png" in figures:
        out += _figure(figures, "pareto.png", "RMSE ratio against tension-variation ratio")
    if track.name == "stress" and "fragility.png" in figures:
        out += _figure(figures, "fragility.png", "fragility curves per ladder")
    return out + "</section>"


def _extra_tracks(doc: Mapping[str, Any]) -> list[str]:
    """Tracks in the document that :data:`scoring.TRACKS` does not declare (``stress``)."""
    seen: dict[str, None] = {}
    for entry in doc["policies"].values():
        for name in entry.get("tracks", {}):
            if name not in scoring.TRACK_NAMES:
                seen[name] = None
    return list(seen)


def _generic_track_section(doc: Mapping[str, Any], track: str) -> str:
    """A track's numbers as they are: every scalar of its entries, per-ladder tolerances."""
    entries = {p: doc["policies"][p]["tracks"].get(track) or {} for p in _ordered(doc, track)}
    keys = list(
        dict.fromkeys(
            k
            for e in entries.values()
            for k, v in e.items()
            if k != "rank" and (_finite(v) or v is None)
        )
    )
    ladders = list(dict.fromkeys(n for e in entries.values() for n in (e.get("ladders") or {})))
    headers = ["rank", "policy", *keys, *[f"tolerance: {n}" for n in ladders]]
    rows = []
    for p, e in entries.items():
        cells = [_rank_cell(e.get("rank")), _policy_cell(doc, p)]
        cells += [_number(e.get(k), ".3g", ci=e.get(f"{k}_ci95")) for k in keys]
        held = e.get("ladders") or {}
        cells += [_number((held.get(n) or {}).get("tolerance"), ".3g") for n in ladders]
        rows.append((p, cells))
    title = f"{track.capitalize()} track"
    return (
        f'<section id="{_e(track)}"><h2>{_e(title)}</h2>'
        + _table(headers, rows, track)
        + "</section>"
    )


def _ladder_section(doc: Mapping[str, Any], name: str, ladder: Mapping[str, Any]) -> str:
    """One ladder: its field and limit, then RMSE and failure rate per level and policy."""
    levels = list(ladder.get("levels") or [])
    limit = ladder.get("feasibility_limit")
    out = f'<section id="ladder-{_e(name)}"><h3>Ladder {_e(name)}</h3>'
    out += (
        f"<p>Field <code>{_e(ladder.get('field', '?'))}</code>, levels "
        f"{_e(', '.join(format(v, 'g') if _finite(v) else str(v) for v in levels))}; "
        f"feasibility limit (audit): {_e(MISSING if limit is None else limit)}.</p>"
    )
    rmse = metrics.METRICS["rmse_m"]
    for key, what, fmt, scale in (
        ("rmse_m", f"RMSE [{rmse.shown_unit}]", ".1f", rmse.scale),
        ("failure_rate", "failure rate", ".2f", 1.0),
    ):
        headers = ["policy", "tolerance", *[f"{what} @ {lv}" for lv in levels]]
        rows = []
        for p, entry in doc["policies"].items():
            held = ((entry.get("tracks") or {}).get("stress") or {}).get("ladders") or {}
            mine = held.get(name)
            if not mine:
                continue
            values = list(mine.get(key) or [])
            values += [None] * (len(levels) - len(values))
            cells = [_policy_cell(doc, p), _number(mine.get("tolerance"), "g")]
            cells += [_number(v, fmt, scale) for v in values[: len(levels)]]
            rows.append((p, cells))
        if rows:
            out += _table(headers, rows, f"ladder {name} {key}")
    return out + "</section>"


def _audit_section(doc: Mapping[str, Any]) -> str:
    seeds = [str(s) for s in doc["meta"].get("seeds", [])]
    headers = ["scenario", "track", "min margin [N]", "infeasible fraction"]
    headers += [f"seed {s} [N]" for s in seeds]
    rows = []
    for name, e in doc["scenarios"].items():
        audit = e.get("audit") or {}
        per_seed = audit.get("per_seed") or {}
        cells = [_Cell(name), _Cell(e.get("track", MISSING))]
        cells += [
            _number(audit.get("min_margin_n"), ".2f"),
            _number(audit.get("infeasible_fraction"), ".3f"),
        ]
        cells += [_number((per_seed.get(s) or {}).get("min_margin_n"), ".2f") for s in seeds]
        rows.append((name, cells))
    return (
        '<section id="audit"><h2>Audit: the reference\'s capacity margin (no controller '
        "involved)</h2><p>Per scenario and seed the smallest margin of the wrench a payload "
        "exactly on the reference needs, in N; negative means no bounded tensions can hold "
        "it there. The track follows from it.</p>" + _table(headers, rows, "audit") + "</section>"
    )


def _metric_section(doc: Mapping[str, Any], metric: metrics.Metric) -> str:
    scenarios = list(doc["scenarios"])
    headers = ["policy", *scenarios]
    rows = []
    for p in _ordered(doc, scoring.TRACK_NAMES[0]):
        per = doc["policies"][p].get("per_scenario") or {}
        cells = [_policy_cell(doc, p)]
        cells += [
            _number((per.get(s) or {}).get(metric.key, {}).get("mean"), metric.fmt, metric.scale)
            for s in scenarios
        ]
        rows.append((p, cells))
    return (
        f'<section id="metric-{_e(metric.key)}"><h2>{_e(metric.header(long=True))} per '
        f"scenario (mean over seeds)</h2><p>{_e(metric.description)}.</p>"
        + _table(headers, rows, metric.key)
        + "</section>"
    )


def _provenance(doc: Mapping[str, Any]) -> str:
    meta = doc["meta"]
    items = [
        ("git", meta.get("git_sha")),
        ("python", meta.get("python")),
        (
            "packages",
            ", ".join(f"{k} {v}" for k, v in (meta.get("packages") or {}).items()),
        ),
        ("seeds", " ".join(str(s) for s in meta.get("seeds", []))),
        ("preset", meta.get("preset")),
        ("wall time [s]", meta.get("wall_time_s")),
        ("reference / baseline", f"{meta.get('reference')} / {meta.get('baseline')}"),
    ]
    for merged in meta.get("merged") or []:
        items.append(
            (
                "merged",
                f"{merged.get('policy')} from {merged.get('results_file')} "
                f"(sha256 {str(merged.get('sha256'))[:12]}…, git {merged.get('git_sha')})",
            )
        )
    rows = "".join(
        f"<tr><th scope=row>{_e(k)}</th><td>{_e(MISSING if v is None else v)}</td></tr>"
        for k, v in items
    )
    return f'<section id="provenance"><h2>Provenance</h2><table>{rows}</table></section>'


def leaderboard_page(doc: Mapping[str, Any], figures: Mapping[str, bytes] | None = None) -> str:
    """The leaderboard document as one self-contained HTML page.

    Args:
        doc: the ``leaderboard.json`` document
            (:func:`cable_env.bench.reporting.leaderboard_doc`).
        figures: PNG bytes by file name; ``pareto.png`` goes in the tracking section,
            any other at the end.

    Returns:
        The page, UTF-8 text.
    """
    figures = dict(figures or {})
    scenarios, policies = doc["scenarios"], doc["policies"]
    tracks = [
        t for t in scoring.TRACKS if any(e.get("track") == t.name for e in scenarios.values())
    ]
    extra = _extra_tracks(doc)
    ladders = doc.get("ladders") or {}
    shown = [m for m in metrics.METRICS.values() if m.shows_in("markdown")]
    links = [(t.name, t.name) for t in tracks] + [(n, n) for n in extra]
    if ladders:
        links.append(("ladders", "ladders"))
    links += [("audit", "audit"), *((f"metric-{m.key}", m.label or m.key) for m in shown)]
    links.append(("provenance", "provenance"))
    meta = doc["meta"]
    counts = ", ".join(
        f"{sum(e.get('track') == t for e in scenarios.values())} {t}" for t in scoring.TRACK_NAMES
    )
    summary = (
        f"{len(policies)} policies, {len(scenarios)} scenarios ({counts}), seeds "
        f"{' '.join(str(s) for s in meta.get('seeds', []))}, {meta.get('preset', 'tuned')} "
        f"gains; git {str(meta.get('git_sha', 'unknown'))[:10]}. Tracks are assigned by the "
        "audit, never by hand; intervals are 95 % stratified bootstrap intervals. "
        f"{PRIVILEGED_MARK} privileged: reads the true wind or plant (an upper bound). "
        "Click a column header to sort by it."
    )
    body = [_track_section(doc, t, figures) for t in tracks]
    body += [_generic_track_section(doc, t) for t in extra]
    if ladders:
        body.append('<section id="ladders"><h2>Ladders</h2>')
        body += [_ladder_section(doc, n, lad) for n, lad in ladders.items()]
        body.append("</section>")
    body.append(_audit_section(doc))
    body += [_metric_section(doc, m) for m in shown]
    placed = {f for t, f in (("tracking", "pareto.png"), ("stress", "fragility.png"))
              if any(x.name == t for x in tracks)}  # fmt: skip
    rest = [n for n in figures if n not in placed]
    if rest:
        body.append('<section id="figures"><h2>Figures</h2>')
        body += [_figure(figures, n, n) for n in rest]
        body.append("</section>")
    body.append(_provenance(doc))
    nav = " ".join(f'<a href="#{_e(a)}">{_e(t)}</a>' for a, t in links)
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en"><head><meta charset="utf-8">'
        f'<meta http-equiv="Content-Security-Policy" content="{_CSP}">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        "<title>cable-wind-bench leaderboard</title>"
        f"<style>{_CSS}</style></head><body>"
        "<header><h1>cable-wind-bench leaderboard</h1>"
        f"<p>{_e(summary)}</p><nav>{nav}</nav></header>"
        f"<main>{''.join(body)}</main>"
        "<footer>Written by <code>evaluate.py --leaderboard</code> together with "
        "leaderboard.md, .csv and .json, from the same data.</footer>"
        f"<script>{_SCRIPT}</script></body></html>\n"
    )
