"""Rewrite a leaderboard folder's views from its leaderboard.json, running no episode.

python scripts/render_leaderboard.py [--out leaderboard]

Writes leaderboard.md, .csv, index.html and pareto.png from DIR/leaderboard.json (and
the JSON back unchanged), together, as ``evaluate.py --leaderboard`` does after its run:
for a change in how the views are drawn.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from cable_env.bench.commandline import OneLineParser, error_message
from cable_env.bench.reporting import write_leaderboard_views
from cable_env.inputs import read_text


def main(argv: list[str] | None = None) -> int:
    parser: argparse.ArgumentParser = OneLineParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="leaderboard", metavar="DIR", help="leaderboard folder")
    args = parser.parse_args(argv)
    path = Path(args.out) / "leaderboard.json"
    try:
        try:
            doc = json.loads(read_text(path, "the leaderboard"))
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: the leaderboard is not JSON ({exc})") from None
        if not isinstance(doc, dict) or not all(
            k in doc for k in ("meta", "scenarios", "policies", "ranking")
        ):
            raise ValueError(f"{path}: not a leaderboard.json (meta, scenarios, policies)")
        paths = write_leaderboard_views(args.out, doc)
    except (ValueError, OSError) as exc:
        print(f"error: {error_message(exc)}", file=sys.stderr)
        return 2
    print(f"wrote {', '.join(map(str, paths))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
