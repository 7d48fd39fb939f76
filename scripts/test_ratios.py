"""Test-split tracking ratios to msmc of residual models, as the leaderboard scores them.

python scripts/test_ratios.py runs/ppo/best_model.zip [more models ...] [--csv out.csv]

Each model runs as ``evaluate.py --policy residual --model M`` on the tracking track's
scenarios of the committed leaderboard with its seeds, and is compared, episode by
episode, with the ``msmc`` row of ``leaderboard/leaderboard.json``: the geometric means
over (scenario, seed) of the RMSE and tension-variation ratios, the leaderboard's
``rmse_ratio_gmean`` and ``tv_ratio_gmean`` (the shipped model gives its row's values).
The JSON of each evaluation is kept beside the model (``M.test.json``) and reused.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def ratios(board: dict, per_seed: dict) -> tuple[float, float]:
    """(RMSE ratio, TV ratio) of ``per_seed`` to the board's msmc, over its tracking track."""
    ref = board["policies"]["msmc"]["per_seed"]
    logs: list[list[float]] = [[], []]
    for name in board["policies"]["msmc"]["tracks"]["tracking"]["scenarios"]:
        for i, key in enumerate(("rmse_m", "tension_tv_n_per_s")):
            mine, theirs = np.asarray(per_seed[name][key]), np.asarray(ref[name][key])
            logs[i].extend(np.log(mine / theirs))
    return float(np.exp(np.mean(logs[0]))), float(np.exp(np.mean(logs[1])))


def evaluate(model: Path, board: dict, policy: str) -> dict:
    """The evaluator's JSON of ``model`` on the board's tracking scenarios and seeds."""
    out = model.with_suffix(".test.json")
    if not out.is_file():
        names = board["policies"]["msmc"]["tracks"]["tracking"]["scenarios"]
        seeds = [str(s) for s in board["scenarios"][names[0]]["seeds"]]
        command = [sys.executable, str(ROOT / "evaluate.py"), "--policy", policy,
                   "--model", str(model), "--scenario", *names, "--seeds", *seeds,
                   "--json", str(out)]  # fmt: skip
        subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    return json.loads(out.read_text("utf-8"))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("models", nargs="+", type=Path)
    p.add_argument("--policy", default="residual", help="the policy the models are of")
    p.add_argument("--board", type=Path, default=ROOT / "leaderboard" / "leaderboard.json")
    p.add_argument("--csv", type=Path, help="also write model, rmse_ratio, tv_ratio here")
    args = p.parse_args(argv)
    board = json.loads(args.board.read_text("utf-8"))
    rows = []
    for model in args.models:
        if not model.is_file():
            p.error(f"{model}: no such model file")
        rmse, tv = ratios(board, evaluate(model, board, args.policy)["per_seed"])
        rows.append({"model": str(model), "rmse_ratio": f"{rmse:.3f}", "tv_ratio": f"{tv:.3f}"})
        print(f"{model}: RMSE ratio {rmse:.3f}, TV ratio {tv:.3f}", flush=True)
    if args.csv:
        text = io.StringIO()
        writer = csv.DictWriter(text, ["model", "rmse_ratio", "tv_ratio"], lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        args.csv.write_text(text.getvalue(), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
