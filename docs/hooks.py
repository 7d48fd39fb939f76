"""MkDocs hooks: the pages' generated parts, filled from the code and the leaderboard.

A page asks for a generated block with an HTML comment on a line of its own, and for a
single number with a fill:

- ``<!-- generated: scenario-catalogue -->``: every registered scenario
  (:func:`cable_env.scenario_names`, :func:`cable_env.get_scenario`), and
  ``scenario-hashes`` their identities;
- ``<!-- generated: track-table TRACK -->``: a track's ranking table of
  ``leaderboard/leaderboard.json`` (:func:`cable_env.bench.reporting.track_table`, the
  table of ``leaderboard.md`` and of the README);
- ``<!-- generated: metric-table METRIC TRACK -->``: a metric's mean per scenario of the
  track (rows) and policy (columns, in the tracking ranking);
- ``<!-- generated: audit-table -->``: the committed leaderboard's audit per seed;
- ``<!-- generated: metric-list -->``: every per-episode metric, its unit and meaning;
- ``<!-- generated: leave-one-out -->``: the largest change of a policy's RMSE ratio
  when one tracking scenario is left out;
- ``{{ board: policies.mpc.tracks.tracking.rmse_ratio_gmean | .2f }}``: one value of
  the leaderboard document by its dotted path, formatted (Python's format spec);
  ``mm.1f`` multiplies by 1000, ``pct.0f`` by 100, ``len`` counts, ``seeds`` writes a
  list of seeds (``0–4`` when consecutive). ``\\{{`` is a literal ``{{``.

An unknown block, a path the document does not hold, or a format that does not apply
stops the build with the page and the reason, so a page cannot quote a number the
leaderboard no longer has. The committed ``leaderboard/index.html`` and ``pareto.png``
are added to the site under ``leaderboard/``.
"""

from __future__ import annotations

import json
import re
from functools import cache
from pathlib import Path
from typing import Any

from mkdocs.exceptions import PluginError
from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parent.parent
BOARD = ROOT / "leaderboard"
_BLOCK = re.compile(r"^<!-- generated: ([\w-]+)((?: [\w.@-]+)*) -->$", re.MULTILINE)
_FILL = re.compile(r"(?<!\\)\{\{\s*board:\s*([^|}]+?)\s*(?:\|\s*([^}]+?)\s*)?\}\}")
_SCALES = {"mm": 1000.0, "pct": 100.0}


@cache
def board() -> dict[str, Any]:
    """The committed leaderboard document."""
    with open(BOARD / "leaderboard.json", encoding="utf-8") as f:
        return json.load(f)


def _lookup(path: str) -> Any:
    value: Any = board()
    for part in path.split("."):
        if isinstance(value, dict) and part in value:
            value = value[part]
        elif isinstance(value, list) and part.isdigit() and int(part) < len(value):
            value = value[int(part)]
        else:
            raise KeyError(f"leaderboard.json has no {path!r} (stops at {part!r})")
    return value


def _seeds(seeds: list[int]) -> str:
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"{seeds[0]}–{seeds[-1]}"
    return " ".join(str(s) for s in seeds)


def _fill(match: re.Match[str]) -> str:
    path, spec = match.group(1), match.group(2) or ""
    value = _lookup(path)
    if spec == "len":
        return str(len(value))
    if spec == "seeds":
        return _seeds(list(value))
    scale = 1.0
    for prefix, factor in _SCALES.items():
        if spec.startswith(prefix):
            scale, spec = factor, spec[len(prefix) :]
    if scale != 1.0:
        value = scale * value
    return format(value, spec)


def _md_table(headers: list[str], rows: list[list[str]], numeric_from: int) -> str:
    align = ["---" if i < numeric_from else "---:" for i in range(len(headers))]
    lines = [headers, align, *rows]
    return "\n".join("| " + " | ".join(line) + " |" for line in lines) + "\n"


def _registered() -> list[tuple[str, Any]]:
    """Every registered scenario, the test split first, then train, each by name."""
    import cable_env

    return [
        (name, cable_env.get_scenario(name))
        for split in ("test", "train")
        for name in cable_env.scenario_names(split)
    ]


def scenario_catalogue() -> str:
    """Every registered scenario: split, trajectory, duration, track, description."""
    from cable_env.sim.trajectories import TRAJECTORIES

    trajectory_names = {cls: name for name, cls in TRAJECTORIES.items()}
    scored = board()["scenarios"]
    rows = []
    for name, spec in _registered():
        trajectory = type(spec.trajectory)
        rows.append(
            [
                f"`{name}`",
                spec.split,
                trajectory_names.get(trajectory, trajectory.__name__),
                f"{spec.duration:g}",
                scored.get(name, {}).get("track", "—"),
                " ".join(spec.description.split()),
            ]
        )
    headers = ["name", "split", "trajectory", "duration [s]", "track", "what it tests"]
    return _md_table(headers, rows, numeric_from=99)


def ladder_catalogue(split: str = "test") -> str:
    """Every built-in ladder of ``split``: base, field, levels and, when the committed
    leaderboard ran it, the audit's feasibility limit."""
    import cable_env

    held = board().get("ladders") or {}
    rows = []
    for name in cable_env.ladder_names(split):
        lad = cable_env.get_ladder(name)
        follow = ", ".join(f"`{k}` = {v:g} × level" for k, v in lad.follow.items())
        limit = held.get(name, {}).get("feasibility_limit", "—") if name in held else "—"
        rows.append(
            [
                f"`{name}`",
                f"`{lad.source.rpartition('/')[2]}`",
                f"`{lad.field}`" + (f" ({follow})" if follow else ""),
                ", ".join(lad.labels),
                "none" if limit is None else str(limit if limit == "—" else f"{limit:g}"),
                " ".join((lad.description or lad.base.get("description", "")).split()),
            ]
        )
    headers = ["ladder", "file", "field", "levels", "feasibility limit", "what it sweeps"]
    return _md_table(headers, rows, numeric_from=99)


def scenario_hashes() -> str:
    """Each registered scenario's identity and where it is defined; whether the
    committed leaderboard scored this definition."""
    from cable_env.identity import scenario_hash

    scored = board()["scenarios"]
    rows = []
    for name, spec in _registered():
        digest = scenario_hash(spec)
        source = getattr(spec, "source", "<python>")
        where = f"`{Path(source).name}`" if source.endswith(".toml") else "generator"
        held = scored.get(name, {}).get("scenario_hash")
        on_board = "—" if held is None else ("yes" if held == digest else "another version")
        rows.append([f"`{name}`", where, f"`{digest}`", on_board])
    return _md_table(["name", "defined in", "hash", "on the leaderboard"], rows, 99)


def track_table(track: str) -> str:
    from cable_env.bench.reporting import track_table

    return track_table(board(), track)


def ladder_tables() -> str:
    """Per ladder of the committed leaderboard: its limit and each policy's RMSE per level."""
    from cable_env.bench.reporting import ladder_section

    return ladder_section(board(), level=3)


def metric_table(metric_key: str, track: str) -> str:
    """``metric_key``'s mean per scenario of ``track`` and policy, display units."""
    from cable_env.bench.metrics import METRICS

    metric = METRICS[metric_key]
    doc = board()
    order = doc["ranking"]["tracking"]
    names = [s for s, e in doc["scenarios"].items() if e["track"] == track]
    heads = [p + (" †" if doc["policies"][p]["privileged"] else "") for p in order]
    rows = [
        [f"`{s}`"]
        + [
            format(metric.scale * doc["policies"][p]["per_scenario"][s][metric.key]["mean"],
                   metric.fmt)
            for p in order
        ]
        for s in names
    ]  # fmt: skip
    return _md_table(["scenario", *heads], rows, numeric_from=1)


def audit_table() -> str:
    """The leaderboard's audit: per scenario its track, minimum margin and each seed's."""
    import cable_env

    doc = board()
    seeds = [str(s) for s in doc["meta"]["seeds"]]
    rows = []
    for name, e in doc["scenarios"].items():
        audit = e["audit"]
        try:
            offset = sum(v * v for v in cable_env.get_scenario(name).initial_offset) ** 0.5
            offset_cell = f"{offset:.2f}"
        except ValueError:  # a scenario of the board the registry no longer has
            offset_cell = "—"
        cells = [f"`{name}`", e["track"], f"{audit['min_margin_n']:.2f}",
                 f"{audit['infeasible_fraction']:.3f}", offset_cell]  # fmt: skip
        for s in seeds:
            seed = audit["per_seed"][s]
            cell = f"{seed['min_margin_n']:.2f}"
            if seed["infeasible_fraction"] > 0:
                cell += f" ({100 * seed['infeasible_fraction']:.1f} %)"
            cells.append(cell)
        rows.append(cells)
    headers = ["scenario", "track", "min margin [N]", "infeasible", "start offset [m]"]
    return _md_table(headers + [f"seed {s}" for s in seeds], rows, numeric_from=2)


def metric_list() -> str:
    """Every metric of :data:`cable_env.bench.metrics.METRICS`, as declared."""
    from cable_env.bench.metrics import METRICS

    rows = [[f"`{m.key}`", m.unit, m.description, m.better or "—"] for m in METRICS.values()]
    return _md_table(["key", "unit (SI)", "what", "better"], rows, numeric_from=99)


def leave_one_out() -> str:
    """The largest leave-one-scenario-out change of an RMSE ratio, as a sentence."""
    from cable_env.bench.scoring import leave_one_out_from_leaderboard

    change = leave_one_out_from_leaderboard(board())
    size, policy, scenario = max(
        (abs(v), p, s) for p, per in change.items() for s, v in per.items()
    )
    return (
        f"leaving out any one tracking scenario changes no policy's RMSE ratio by more "
        f"than {100 * size:.0f} % (the largest: `{policy}` without `{scenario}`).\n"
    )


GENERATORS = {
    "scenario-catalogue": scenario_catalogue,
    "scenario-hashes": scenario_hashes,
    "track-table": track_table,
    "metric-table": metric_table,
    "audit-table": audit_table,
    "ladder-catalogue": ladder_catalogue,
    "ladder-tables": ladder_tables,
    "metric-list": metric_list,
    "leave-one-out": leave_one_out,
}


def _block(match: re.Match[str]) -> str:
    name, args = match.group(1), match.group(2).split()
    if name not in GENERATORS:
        raise KeyError(f"no generated block {name!r}; known: {', '.join(GENERATORS)}")
    return GENERATORS[name](*args)


def on_page_markdown(markdown: str, page: Any, **_: Any) -> str:
    """Fill the page's generated blocks and numbers."""
    try:
        markdown = _BLOCK.sub(_block, markdown)
        return _FILL.sub(_fill, markdown).replace("\\{{", "{{")
    except (KeyError, TypeError, ValueError) as exc:
        raise PluginError(f"{page.file.src_uri}: {exc}") from exc


# Sphinx roles in docstrings (``:class:`~a.b.C` ``) are not Markdown; mkdocstrings shows
# them as text before a code span. The role goes, and ``~`` keeps the last name only.
_ROLE = re.compile(r":(?:mod|class|func|meth|data|attr|exc|obj):<code>(~?)([\w.]+)</code>")


def _unrole(match: re.Match[str]) -> str:
    name = match.group(2).rpartition(".")[2] if match.group(1) else match.group(2)
    return f"<code>{name}</code>"


def on_page_content(html: str, **_: Any) -> str:
    """Docstrings' Sphinx roles as plain code spans."""
    return _ROLE.sub(_unrole, html)


def on_files(files: Files, config: Any) -> Files:
    """The committed leaderboard page and figure, served beside the docs."""
    for name in ("index.html", "pareto.png", "fragility.png"):
        if (BOARD / name).is_file():
            path = str(BOARD / name)
            files.append(File.generated(config, f"leaderboard/{name}", abs_src_path=path))
    return files
