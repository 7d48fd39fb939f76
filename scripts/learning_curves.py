"""Learning curves of the shipped agents: validation RMSE and TV ratios to msmc by step.

python scripts/learning_curves.py --run residual=runs/ppo --run ppo=runs/scratch_ppo \
    --run sac=runs/scratch_sac [--csv docs/learning_curves.csv] [--out docs/learning_curves.png]
python scripts/learning_curves.py          # redraw the figure from the committed CSV

Each ``--run LABEL=DIR`` reads the validations ``train.py`` logged into the run's
TensorBoard files (``eval/train_seeds_rmse_ratio`` and ``eval/train_seeds_tv_ratio``:
geometric means over the validation episodes, held-out train seeds, of the ratios to
msmc) and the step ``best.json`` selected; the CSV is rewritten from the runs given
(run folders are not committed, the CSV is; the rows of labels not given are kept). Without
``--run`` the figure is drawn from the CSV alone. The agents from scratch (labels
``ppo``, ``sac``, ``td3``) and the residuals are drawn in separate rows of panels.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FIELDS = ("label", "step", "rmse_ratio", "tv_ratio", "selected")
TAGS = {"rmse_ratio": "eval/train_seeds_rmse_ratio", "tv_ratio": "eval/train_seeds_tv_ratio"}


def read_run(label: str, folder: Path) -> list[dict[str, object]]:
    """One row per validation of the run in ``folder``, the selected one flagged."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    series: dict[str, dict[int, float]] = {key: {} for key in TAGS}
    files = sorted((folder / "tb").rglob("events.out.tfevents.*"))
    if not files:
        raise SystemExit(f"error: {folder}: no TensorBoard logs under {folder / 'tb'}")
    for path in files:  # a resumed run logs into a second folder: later steps win
        events = EventAccumulator(str(path), size_guidance={"scalars": 0})
        events.Reload()
        for key, tag in TAGS.items():
            if tag in events.Tags()["scalars"]:
                series[key].update({e.step: e.value for e in events.Scalars(tag)})
    best = json.loads((folder / "best.json").read_text("utf-8")).get("step")
    steps = sorted(set(series["rmse_ratio"]) & set(series["tv_ratio"]))
    # The callback logs a validation at the next vector step after it was run: the step
    # best.json records is the one the log is nearest to.
    chosen = min(steps, key=lambda s: abs(s - best)) if steps and best is not None else None
    return [
        {
            "label": label,
            "step": step,
            "rmse_ratio": series["rmse_ratio"][step],
            "tv_ratio": series["tv_ratio"][step],
            "selected": int(step == chosen),
        }
        for step in steps
    ]


def write_csv(rows: list[dict[str, object]], path: Path) -> None:
    from cable_env.bench.reporting import write_atomic

    text = io.StringIO()
    writer = csv.DictWriter(text, FIELDS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_atomic(path, text.getvalue())


def group(label: str) -> str:
    """Which panel a run's curve goes in: the agents from scratch are named by their
    algorithm, the residuals by anything else."""
    from agents.kinds import ALGORITHMS

    return "from scratch" if label in ALGORITHMS else "residual"


def plot(rows: list[dict[str, str]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    from cable_env.bench.files import save_via

    labels = list(dict.fromkeys(r["label"] for r in rows))
    groups = [g for g in ("from scratch", "residual") if any(group(x) == g for x in labels)]
    fig = Figure(figsize=(9, 3.4 * len(groups)), layout="constrained")
    grid = fig.subplots(len(groups), 2, squeeze=False)
    for i, label in enumerate(labels):
        axes = grid[groups.index(group(label))]
        mine = [r for r in rows if r["label"] == label]
        steps = [int(r["step"]) / 1e6 for r in mine]
        for ax, key in zip(axes, ("rmse_ratio", "tv_ratio"), strict=True):
            ax.plot(steps, [float(r[key]) for r in mine], "o-", ms=3, color=f"C{i}", label=label)
            for r in mine:
                if r["selected"] == "1":
                    ax.plot([int(r["step"]) / 1e6], [float(r[key])], "*", ms=12, color=f"C{i}")
    for axes, name in zip(grid, groups, strict=True):
        for ax, what in zip(axes, ("RMSE ratio", "tension-variation ratio"), strict=True):
            ax.axhline(1.0, color="k", lw=0.8, ls="--")
            ax.set(xlabel="training steps [M]", ylabel=f"validation {what} to msmc", yscale="log")
            ax.set_title(name, fontsize=9)
            ax.grid(True, which="both", alpha=0.3)
        axes[0].legend(fontsize=8)
    fig.suptitle("validation on held-out train seeds (★ the selected model; dashed: msmc)")
    save_via(out, lambda tmp: fig.savefig(tmp, dpi=110))
    print(f"wrote {out}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", action="append", default=[], metavar="LABEL=DIR")
    p.add_argument("--csv", type=Path, default=ROOT / "docs" / "learning_curves.csv")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "learning_curves.png")
    args = p.parse_args(argv)
    if args.run:
        rows = []
        given = {spec.partition("=")[0] for spec in args.run}
        if args.csv.is_file():  # the curves of runs not given again are kept
            with open(args.csv, newline="", encoding="utf-8") as f:
                rows = [r for r in csv.DictReader(f) if r["label"] not in given]
        for spec in args.run:
            label, sep, folder = spec.partition("=")
            if not sep or not label or not folder:
                p.error(f"--run {spec!r}: expected LABEL=DIR")
            rows += read_run(label, Path(folder))
        write_csv(rows, args.csv)
        print(f"wrote {args.csv}")
    with open(args.csv, newline="", encoding="utf-8") as f:
        plot(list(csv.DictReader(f)), args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
