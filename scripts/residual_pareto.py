"""The Pareto view of the residual variants tried: test RMSE ratio against TV ratio to msmc.

python scripts/residual_pareto.py [docs/residual_variants.csv] [docs/residual_pareto.png]

The CSV holds, per variant, the ratios measured with the shared evaluator (tracking track
of the test split, geometric means over (scenario, seed): ``scripts/test_ratios.py``);
the choice among variants was made on the validation columns (train split) alone. A
variant's ``base`` column is the law its residual corrects (``msmc`` when empty). Drawn:
``msmc`` and ``mpc`` themselves, the target box of the residual on msmc (RMSE ratio ≤
0.70 at TV ratio ≤ 1.05), and the front of everything tried on msmc (the variants no
other one beats on both ratios).
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TARGET = (0.70, 1.05)  # RMSE ratio, TV ratio: docs/design.md §11
LIMITS = (1.05, 1.2)  # the chart's; variants beyond are listed in a corner


def front(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The points no other point is at least as good as on both ratios and better on one."""
    return sorted(
        p for p in points
        if not any(q != p and q[0] <= p[0] and q[1] <= p[1] for q in points)
    )  # fmt: skip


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
        rows = [r for r in csv.DictReader(f) if r["test_rmse_ratio"]]
    board = json.loads((ROOT / "leaderboard" / "leaderboard.json").read_text("utf-8"))
    mpc = board["policies"]["mpc"]["tracks"]["tracking"]
    fig = Figure(figsize=(7.5, 5), layout="constrained")
    ax = fig.add_subplot()
    ax.add_patch(Rectangle((0.0, 0.0), *TARGET, alpha=0.12, color="g", label="target (on msmc)"))
    ax.plot([1.0], [1.0], "ks", label="msmc")
    ax.plot([mpc["rmse_ratio_gmean"]], [mpc["tv_ratio_gmean"]], "kD", label="mpc")
    points, off = [], []
    for r in rows:
        x, y = float(r["test_rmse_ratio"]), float(r["test_tv_ratio"])
        if r.get("base", "msmc") in ("", "msmc"):
            points.append((x, y))
        if x > LIMITS[0] or y > LIMITS[1]:
            off.append(f"{r['variant']}: {x:.2f} / {y:.2f}")
            continue
        on_mpc = r.get("base") == "mpc"
        shipped = r["variant"].startswith("final") or r["variant"].startswith("mpc seed")
        marker = ("s" if on_mpc else "o") if shipped else "^"
        ax.plot([x], [y], marker, color="C2" if on_mpc else ("C0" if shipped else "C1"), ms=5)
        ax.annotate(r["variant"], (x, y), fontsize=6, xytext=(3, 2), textcoords="offset points")
    edge = front(points)
    if off:
        ax.text(0.98, 0.02, "off the chart (RMSE / TV):\n" + "\n".join(off), fontsize=6,
                ha="right", va="bottom", transform=ax.transAxes)  # fmt: skip
    ax.plot(*zip(*edge, strict=True), "k:", lw=0.8, label="front of the variants on msmc")
    ax.set(
        xlabel="RMSE ratio to msmc (test, tracking track)",
        ylabel="tension-variation ratio to msmc",
        title="residual variants (blue: shipped seeds on msmc, green: on mpc, orange: tried)",
        xlim=(0.35, LIMITS[0]),
        ylim=(0.95, LIMITS[1]),
    )
    ax.title.set_fontsize(9)
    ax.legend(fontsize=7, loc="upper right")
    save_via(out, lambda tmp: fig.savefig(tmp, dpi=110))
    print(f"wrote {out}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
