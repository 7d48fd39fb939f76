"""The figure scripts of the learning agents: the Pareto front and the learning curves."""

from __future__ import annotations

import csv
import importlib.util

from clitools import ROOT


def _script(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_front_is_the_variants_no_other_beats_on_both_ratios():
    front = _script("residual_pareto").front
    points = [(1.0, 1.0), (0.5, 2.0), (0.6, 2.5), (2.0, 0.5), (1.0, 1.2)]
    assert front(points) == [(0.5, 2.0), (1.0, 1.0), (2.0, 0.5)]


def test_learning_curves_keep_the_runs_not_given_again(tmp_path, monkeypatch):
    curves = _script("learning_curves")
    table = tmp_path / "curves.csv"
    keys = ("label", "step", "rmse_ratio", "tv_ratio", "selected")
    old = [
        dict(zip(keys, ("ppo", "500000", "20.0", "2.0", "1"), strict=True)),
        dict(zip(keys, ("residual", "1", "9.0", "9.0", "0"), strict=True)),
    ]
    curves.write_csv(old, table)
    new = [{"label": "residual", "step": 250000, "rmse_ratio": 0.8, "tv_ratio": 1.0, "selected": 1}]
    monkeypatch.setattr(curves, "read_run", lambda label, folder: new)
    out = tmp_path / "curves.png"
    assert curves.main(["--run", "residual=somewhere", "--csv", str(table), "--out", str(out)]) == 0
    with open(table, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert [(r["label"], r["step"]) for r in rows] == [("ppo", "500000"), ("residual", "250000")]
    assert out.stat().st_size > 10_000
    assert curves.group("ppo") == "from scratch" and curves.group("residual-mpc") == "residual"
