"""The Pareto view of the residual variants tried: test RMSE ratio against TV ratio to msmc.

python scripts/residual_pareto.py [docs/residual_variants.csv] [docs/residual_pareto.png]

The CSV holds, per variant, the ratios measured with the shared evaluator (tracking track
of the test split, geometric means over (scenario, seed)); the choice among variants was
made on the validation columns (train split) alone. The target box of the residual task
(RMSE ratio ≤ 0.75, TV ratio ≤ 1.1) is drawn.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main(
    table: str | Path = ROOT / "docs/residual_variants.csv",
    out: str | Path = ROOT / "docs/residual_pareto.png",
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    from cable_env.bench.files import save_via

    with open(table, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    fig = Figure(figsize=(6.5, 4.5), layout="constrained")
    ax = fig.add_subplot()
    ax.add_patch(Rectangle((0.5, 0.9), 0.25, 0.2, alpha=0.15, color="g"))
    ax.plot([1.0], [1.0], "ks", label="msmc")
    for r in rows:
        final = r["variant"].startswith("final")
        x, y = float(r["test_rmse_ratio"]), float(r["test_tv_ratio"])
        ax.plot([x], [y], "o" if final else "^", color="C0" if final else "C1")
        ax.annotate(r["variant"], (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set(
        xlabel="RMSE ratio to msmc (test, tracking track)",
        ylabel="tension-variation ratio to msmc",
        title="residual PPO variants (green: the target)",
        xlim=(0.5, 1.05),
        ylim=(0.9, 1.2),
    )
    ax.legend(fontsize=8)
    save_via(out, lambda tmp: fig.savefig(tmp, dpi=110))
    print(f"wrote {out}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
