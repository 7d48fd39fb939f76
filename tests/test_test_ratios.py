"""scripts/test_ratios.py: a model's test ratios to msmc are the leaderboard's own."""

from __future__ import annotations

import copy
import importlib.util
import json

import numpy as np
from clitools import ROOT

spec = importlib.util.spec_from_file_location("test_ratios", ROOT / "scripts" / "test_ratios.py")
test_ratios = importlib.util.module_from_spec(spec)
spec.loader.exec_module(test_ratios)

BOARD = json.loads((ROOT / "leaderboard" / "leaderboard.json").read_text("utf-8"))


def test_the_ratios_of_every_row_are_its_leaderboard_gmeans():
    for name, row in BOARD["policies"].items():
        if row.get("privileged"):
            continue
        tracking = row["tracks"]["tracking"]
        if any(row["per_seed"][s]["failure_rate"] != [0] * 5 for s in tracking["scenarios"]):
            continue  # a failed episode is scored at a fixed RMSE there, not its own
        rmse, tv = test_ratios.ratios(BOARD, row["per_seed"])
        assert np.isclose(rmse, tracking["rmse_ratio_gmean"], rtol=1e-9), name
        assert np.isclose(tv, tracking["tv_ratio_gmean"], rtol=1e-9), name


def test_twice_msmcs_error_everywhere_is_a_ratio_of_two():
    per_seed = copy.deepcopy(BOARD["policies"]["msmc"]["per_seed"])
    for values in per_seed.values():
        values["rmse_m"] = [2 * x for x in values["rmse_m"]]
    assert np.allclose(test_ratios.ratios(BOARD, per_seed), (2.0, 1.0))
