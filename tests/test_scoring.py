"""The aggregates against hand-computed answers, and the stratified bootstrap's strata."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from cable_env.bench import scoring
from cable_env.bench.metrics import METRICS
from cable_env.bench.scoring import (
    gmean,
    iqm,
    leave_one_out,
    mean_of_means,
    normalised_scores,
    probability_of_improvement,
    rank,
    stratified_bootstrap,
    track_scores,
)

SEEDS = 5


def per_seed_of(rmse: dict[str, dict[str, list[float]]], tv: float = 10.0) -> dict:
    """``{policy: {scenario: {metric: values}}}`` with the RMSEs given, other metrics fixed."""
    out = {}
    for policy, scenarios in rmse.items():
        out[policy] = {}
        for s, values in scenarios.items():
            n = len(values)
            out[policy][s] = {
                "rmse_m": list(values),
                "tension_tv_n_per_s": [tv] * n,
                "settling_time_s": [1.0] * n,
                "rmse_after_reach_m": [0.01] * n,
                "failure_rate": [0.0] * n,
                "max_error_m": [0.1] * n,
                "time_beyond_10cm_s": [0.0] * n,
                "recovery_time_s": [0.0] * n,
            }
    return out


def test_every_ratio_one_half_gives_gmean_one_half_and_a_degenerate_interval():
    rng = np.random.default_rng(3)
    # Seeds differ, but within a factor 2: half of msmc's RMSE on a seed beats every
    # msmc episode of that scenario.
    msmc = {s: list(rng.uniform(0.02, 0.039, SEEDS) * f) for s, f in (("a", 1), ("b", 3), ("c", 9))}
    half = {s: [v / 2 for v in vals] for s, vals in msmc.items()}
    per_seed = per_seed_of({"msmc": msmc, "better": half, "smc": msmc})
    res = track_scores(per_seed, dict.fromkeys(msmc, "tracking"), {})["better"]["tracking"]
    assert res["rmse_ratio_gmean"] == pytest.approx(0.5, rel=1e-12)
    assert res["rmse_ratio_ci95"] == pytest.approx([0.5, 0.5], rel=1e-12)
    assert res["tv_ratio_gmean"] == pytest.approx(1.0)
    assert res["prob_improvement"] == 1.0  # beats msmc on every pair of episodes
    assert res["score_iqm"] is None  # no privileged policy: no scale for the score


def test_geometric_mean_and_iqm_by_hand():
    assert gmean([np.array([2.0, 8.0]), np.array([0.5, 2.0])]) == pytest.approx(
        (2 * 8 * 0.5 * 2) ** 0.25
    )
    # 1..8: the middle half is 3, 4, 5, 6.
    assert iqm([np.arange(1.0, 5.0), np.arange(5.0, 9.0)]) == pytest.approx(4.5)
    # 12 values: trim 3 each side, the mean of the middle six.
    x = np.array([100.0, -50.0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 1000.0])
    assert iqm([x]) == pytest.approx(np.mean([3, 4, 5, 6, 7, 8]))
    assert mean_of_means([np.array([1.0, 3.0]), np.array([10.0])]) == pytest.approx(6.0)


def test_probability_of_improvement_by_hand():
    # Scenario 1: X = (2, 1) against Y = (2, 3): pairs 2~2 tie, 2<3, 1<2, 1<3 → 3.5 / 4.
    # Scenario 2: X always worse → 0. Mean over scenarios.
    s1 = np.column_stack([[2.0, 1.0], [2.0, 3.0]])
    s2 = np.column_stack([[5.0, 6.0], [1.0, 2.0]])
    assert probability_of_improvement([s1]) == pytest.approx(0.875)
    assert probability_of_improvement([s1, s2]) == pytest.approx(0.4375)
    same = np.column_stack([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]])
    assert probability_of_improvement([same]) == pytest.approx(0.5)


def test_normalised_score_is_0_at_smc_100_at_the_best_privileged():
    smc, best = np.array([10.0, 4.0, 3.0]), np.array([2.0, 2.0, 3.0])
    scores = normalised_scores(np.array([6.0, 2.0, 1.0]), smc, best)
    assert scores[:2] == pytest.approx([50.0, 100.0])
    assert np.isnan(scores[2])  # the privileged policy is no better than smc: no scale


def test_score_iqm_and_ranking_on_a_small_board():
    msmc = {"a": [4.0] * 4, "b": [4.0] * 4}
    per_seed = per_seed_of(
        {
            "msmc": msmc,
            "smc": {"a": [10.0] * 4, "b": [10.0] * 4},
            "oracle": {"a": [2.0] * 4, "b": [2.0] * 4},
            "pd": {"a": [6.0] * 4, "b": [8.0] * 4},
        }
    )
    res = track_scores(per_seed, {"a": "tracking", "b": "tracking"}, {"oracle": True})
    # pd: scores 50 on a and 25 on b, four seeds each: the IQM keeps two of each.
    assert res["pd"]["tracking"]["score_iqm"] == pytest.approx(37.5)
    assert res["oracle"]["tracking"]["score_iqm"] == pytest.approx(100.0)
    assert res["smc"]["tracking"]["score_iqm"] == pytest.approx(0.0)
    assert res["msmc"]["tracking"]["score_iqm"] == pytest.approx(75.0)
    assert res["pd"]["tracking"]["rmse_ratio_gmean"] == pytest.approx(np.sqrt(1.5 * 2.0))
    ranks = {p: res[p]["tracking"]["rank"] for p in res}
    assert ranks == {"oracle": 1, "msmc": 2, "pd": 3, "smc": 4}
    assert res["pd"]["tracking"]["scenarios"] == ["a", "b"]
    # No scenario in a track: its headlines are None and nobody is ranked there.
    assert res["pd"]["survival"]["failure_rate"] is None
    assert res["pd"]["survival"]["rank"] is None


def test_rank_ties_go_to_the_secondary_then_share_a_rank():
    ranks = rank(
        {
            "a": (0.5, 2.0),
            "b": (0.50001, 1.0),  # equal to 3 digits: the lower secondary wins
            "c": (0.5, 2.0),  # equal in both to a: the same rank
            "d": (0.4, 9.0),
            "e": (None, None),  # no headline: unranked
        }
    )
    assert ranks == {"d": 1, "b": 2, "a": 3, "c": 3, "e": None}


def test_reaching_and_survival_are_means_of_per_scenario_means():
    per_seed = per_seed_of({"msmc": {"r1": [0.1] * 2, "r2": [0.1] * 4, "s": [0.1] * 3}})
    per_seed["msmc"]["r1"]["settling_time_s"] = [1.0, 3.0]  # mean 2
    per_seed["msmc"]["r2"]["settling_time_s"] = [10.0] * 4  # mean 10
    per_seed["msmc"]["s"]["failure_rate"] = [1.0, 0.0, 0.0]
    tracks = {"r1": "reaching", "r2": "reaching", "s": "survival"}
    res = track_scores(per_seed, tracks, {})["msmc"]
    assert res["reaching"]["reach_time_s"] == pytest.approx(6.0)  # not the pooled 7.33
    assert res["survival"]["failure_rate"] == pytest.approx(1 / 3)
    assert res["tracking"]["rmse_ratio_gmean"] is None


def test_the_bootstrap_never_mixes_scenarios():
    seen = []

    def statistic(strata):
        seen.append([(np.shape(s)[-1], set(np.ravel(s))) for s in strata])
        return mean_of_means(strata)

    strata = [np.full(4, 1.0), np.full(2, 100.0), np.array([5.0, 7.0, 9.0])]
    point, (lo, hi) = stratified_bootstrap(statistic, strata, resamples=300)
    for resample in seen:
        assert resample[0][0] == 4 and resample[0][1] == {1.0}
        assert resample[1][0] == 2 and resample[1][1] == {100.0}
        assert resample[2][0] == 3 and resample[2][1] <= {5.0, 7.0, 9.0}
    # Only the third scenario varies: the interval is its spread over three scenarios.
    assert point == pytest.approx((1 + 100 + 7) / 3)
    assert (1 + 100 + 5) / 3 <= lo < point < hi <= (1 + 100 + 9) / 3


def test_the_bootstrap_keeps_the_columns_of_a_row_together():
    # Rows are (X, Y) pairs of one seed; resampling rows never pairs X of one seed with
    # Y of another, so X − Y stays 1 in every resample.
    x = np.arange(6.0)
    pairs = np.column_stack([x + 1.0, x])
    point, ci = stratified_bootstrap(
        lambda s: np.mean(s[0][..., 0] - s[0][..., 1], axis=-1), [pairs]
    )
    assert point == 1.0 and ci == pytest.approx([1.0, 1.0])


def test_the_bootstrap_is_seeded_and_matches_scipy_on_one_stratum():
    x = np.random.default_rng(0).lognormal(size=40)
    a = stratified_bootstrap(mean_of_means, [x], resamples=4000, seed=1)
    b = stratified_bootstrap(mean_of_means, [x], resamples=4000, seed=1)
    assert a == b
    ref = stats.bootstrap(
        (x,), np.mean, n_resamples=4000, method="percentile", random_state=7
    ).confidence_interval
    width = ref.high - ref.low
    assert a[1][0] == pytest.approx(ref.low, abs=0.1 * width)
    assert a[1][1] == pytest.approx(ref.high, abs=0.1 * width)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.lists(st.floats(0.01, 100.0), min_size=1, max_size=6), min_size=1, max_size=5))
def test_interval_contains_the_point_and_lies_within_the_data(groups):
    strata = [np.array(g) for g in groups]
    point, (lo, hi) = stratified_bootstrap(gmean, strata, resamples=200)
    values = np.concatenate(strata)
    assert values.min() * (1 - 1e-9) <= lo <= point <= hi <= values.max() * (1 + 1e-9)


def test_leave_one_out_by_hand():
    change = leave_one_out({"a": np.array([2.0]), "b": np.array([2.0]), "c": np.array([0.5])})
    everything = (2 * 2 * 0.5) ** (1 / 3)
    assert change["c"] == pytest.approx(2.0 / everything - 1.0)
    assert change["a"] == pytest.approx(1.0 / everything - 1.0)
    assert leave_one_out({"only": np.array([3.0])}) == {"only": 0.0}


def test_bad_inputs_are_named():
    per_seed = per_seed_of({"msmc": {"a": [1.0, 2.0]}, "pd": {"a": [1.0]}})
    with pytest.raises(ValueError, match="same seeds"):
        track_scores(per_seed, {"a": "tracking"}, {})
    with pytest.raises(ValueError, match="unknown track 'hover'"):
        track_scores(per_seed_of({"msmc": {"a": [1.0]}}), {"a": "hover"}, {})
    with pytest.raises(ValueError, match="no results on scenario 'b'"):
        track_scores(per_seed_of({"msmc": {"a": [1.0]}}), {"a": "tracking", "b": "tracking"}, {})


def test_the_audit_assigns_the_declared_tracks():
    from cable_env.bench.audit import SeedAudit, assign_track

    def seed(margin: float) -> SeedAudit:
        return SeedAudit(0, margin, float(margin < 0), np.array([margin, 1.0]))

    assigned = [
        assign_track([seed(1.0)], 0.0),
        assign_track([seed(1.0)], 0.5),
        assign_track([seed(-1.0)], 0.0),
    ]
    # The audit assigns every track but the ladders' (stress: a level's, whatever its
    # margin; tests/test_ladders.py).
    assert sorted(assigned) == sorted(set(scoring.TRACK_NAMES) - {"stress"})
    assert {t.name for t in scoring.TRACKS} == {*assigned, "stress"}


def test_a_headline_named_after_a_metric_is_the_mean_of_its_scenario_means():
    # Two survival scenarios; the headline of each metric-backed column is the mean over
    # scenarios of that metric's mean over seeds, whatever the column's JSON name.
    values = {"a": [1.0, 3.0], "b": [10.0, 20.0]}
    per_seed = {
        "msmc": {
            s: {k: [float(i + 1) * v for v in vals] for i, k in enumerate(METRICS)}
            for s, vals in values.items()
        }
    }
    res = track_scores(per_seed, {"a": "survival", "b": "survival"}, {})["msmc"]["survival"]
    survival = next(t for t in scoring.TRACKS if t.name == "survival")
    for h in survival.headlines:
        factor = list(METRICS).index(h.metric) + 1
        assert res[h.key] == pytest.approx(factor * (2.0 + 15.0) / 2)
        assert res[h.ci_key][0] <= res[h.key] <= res[h.ci_key][1]
    # the survival track's max excursion is the per-episode max error, renamed
    excursion = next(h for h in survival.headlines if h.key == "max_excursion_m")
    assert excursion.metric == "max_error_m" and excursion.scale == METRICS["max_error_m"].scale


def test_a_span_below_the_floor_is_dropped_and_counted():
    # seed 0: span 10 − 2 = 8 (80 % of smc); seed 1: span 10 − 9.9 = 0.1 (1 % < 5 %),
    # where pd's 9.0 would score 1000 without the floor.
    per_seed = per_seed_of(
        {
            "smc": {"a": [10.0, 10.0]},
            "oracle": {"a": [2.0, 9.9]},
            "pd": {"a": [6.0, 9.0]},
        }
    )
    res = track_scores(per_seed, {"a": "tracking"}, {"oracle": True})["pd"]["tracking"]
    assert res["score_iqm"] == pytest.approx(50.0)
    assert (res["score_pairs_used"], res["score_pairs_dropped"]) == (1, 1)
    # at exactly the floor the pair is kept: span 0.5 = 5 % of 10
    kept = normalised_scores(np.array([9.75]), np.array([10.0]), np.array([9.5]))
    assert kept == pytest.approx([50.0])
    assert np.isnan(normalised_scores(np.array([9.9]), np.array([10.0]), np.array([9.6]))[0])
    assert scoring.MIN_SCORE_SPAN == 0.05


def test_the_seed_lists_must_agree_not_only_their_number():
    per_seed = per_seed_of({"msmc": {"a": [1.0, 2.0]}, "pd": {"a": [1.0, 2.0]}})
    seeds = {"msmc": {"a": [0, 1]}, "pd": {"a": [0, 2]}}
    with pytest.raises(ValueError, match=r"scenario 'a': policy 'pd' was scored on seeds \[0, 2\]"):
        track_scores(per_seed, {"a": "tracking"}, {}, seeds=seeds)
    same = {"msmc": {"a": [0, 1]}, "pd": {"a": [0, 1]}}
    assert track_scores(per_seed, {"a": "tracking"}, {}, seeds=same)["pd"]["tracking"]["rank"]


def test_rank_reads_the_headline_not_the_secondary():
    # a secondary key alone (headline None) is not ranked; a missing secondary is last
    ranks = rank({"a": (None, 1.0), "b": (2.0, None), "c": (2.0, 5.0), "d": (1.0, 1.0)})
    assert ranks == {"d": 1, "c": 2, "b": 3, "a": None}


def test_leave_one_out_of_two_scenarios_leaves_the_other():
    change = leave_one_out({"a": np.array([4.0]), "b": np.array([1.0])})
    # everything: gmean(4, 1) = 2; without a: 1, without b: 4
    assert change == pytest.approx({"a": 1.0 / 2.0 - 1.0, "b": 4.0 / 2.0 - 1.0})


def test_leave_one_out_from_a_leaderboard_takes_ratios_to_msmc():
    def entry(a, b):
        return {"per_seed": {"a": {"rmse_m": a}, "b": {"rmse_m": b}, "c": {"rmse_m": [9.0]}}}

    doc = {
        "scenarios": {
            "a": {"track": "tracking"},
            "b": {"track": "tracking"},
            "c": {"track": "survival"},
        },
        "policies": {"msmc": entry([2.0], [4.0]), "pd": entry([8.0], [4.0])},
    }
    out = scoring.leave_one_out_from_leaderboard(doc)
    # pd's ratios: a 4, b 1 (c is not tracking); gmean 2
    assert out["pd"] == pytest.approx({"a": -0.5, "b": 1.0})
    assert out["msmc"] == pytest.approx({"a": 0.0, "b": 0.0})
    del doc["policies"]["msmc"]
    with pytest.raises(ValueError, match="no 'msmc'"):
        scoring.leave_one_out_from_leaderboard(doc)


def test_the_dropped_pairs_are_counted_not_the_kept_ones():
    # three seeds, one span below the floor (seed 2: 10 − 9.9)
    per_seed = per_seed_of(
        {"smc": {"a": [10.0] * 3}, "oracle": {"a": [2.0, 4.0, 9.9]}, "pd": {"a": [6.0] * 3}}
    )
    res = track_scores(per_seed, {"a": "tracking"}, {"oracle": True})["pd"]["tracking"]
    assert (res["score_pairs_used"], res["score_pairs_dropped"]) == (2, 1)


def test_an_empty_scenario_cannot_be_bootstrapped():
    with pytest.raises(ValueError, match="non-empty"):
        stratified_bootstrap(gmean, [np.ones(3), np.ones(0)])
    with pytest.raises(ValueError, match="non-empty"):
        stratified_bootstrap(gmean, [])


def test_the_interval_is_the_central_95_percent_of_the_resamples():
    # a statistic whose resampled values are known: 0, 1, …, R − 1 in some order
    def statistic(strata):
        first = np.asarray(strata[0])
        if first.ndim == 1:
            return 500.0
        return np.random.default_rng(1).permutation(len(first)).astype(float)

    point, (lo, hi) = stratified_bootstrap(statistic, [np.ones(4)], resamples=1001)
    assert point == 500.0
    assert (lo, hi) == pytest.approx((0.025 * 1000, 0.975 * 1000))


def test_scores_are_fractions_and_a_zero_baseline_has_no_scale():
    assert normalised_scores(np.array([7.0]), np.array([10.0]), np.array([2.0])) == (
        pytest.approx([37.5])
    )
    # a baseline that is already perfect leaves nothing to normalise by
    assert np.isnan(normalised_scores(np.array([1.0]), np.array([0.0]), np.array([0.0]))[0])


def test_rank_ties_need_three_equal_digits():
    # 0.512 and 0.514 differ in the third significant digit: no tie, the lower wins
    assert rank({"a": (0.512, 9.0), "b": (0.514, 1.0)}) == {"a": 1, "b": 2}
    assert rank({"a": (0.5121, 9.0), "b": (0.5124, 1.0)}) == {"b": 1, "a": 2}


def test_leave_one_out_reads_tracks_from_a_json_file(tmp_path):
    import json

    entry = {"per_seed": {"a": {"rmse_m": [2.0]}, "b": {"rmse_m": [4.0]}}}
    doc = {
        "scenarios": {"a": {"track": "tracking"}, "b": {"track": "tracking"}},
        "policies": {
            "msmc": entry,
            "pd": {"per_seed": {"a": {"rmse_m": [8.0]}, "b": {"rmse_m": [4.0]}}},
        },
    }
    path = tmp_path / "leaderboard.json"
    path.write_text(json.dumps(doc))
    out = scoring.leave_one_out_from_leaderboard(json.loads(path.read_text()))
    assert out["pd"] == pytest.approx({"a": -0.5, "b": 1.0})


def test_aggregates_of_resamples_are_one_value_per_resample():
    # the layout the bootstrap hands a statistic: every scenario (R, n_s)
    rng = np.random.default_rng(3)
    a, b = rng.lognormal(size=(7, 4)), rng.lognormal(size=(7, 3))
    rows = [np.concatenate([a[r], b[r]]) for r in range(7)]
    np.testing.assert_allclose(gmean([a, b]), [stats.gmean(x) for x in rows], rtol=1e-12)
    np.testing.assert_allclose(iqm([a, b]), [stats.trim_mean(x, 0.25) for x in rows], rtol=1e-12)
    np.testing.assert_allclose(
        mean_of_means([a, b]), [(a[r].mean() + b[r].mean()) / 2 for r in range(7)], rtol=1e-12
    )
    assert np.shape(gmean([a[0], b[0]])) == () and gmean([a[0], b[0]]) == pytest.approx(
        stats.gmean(rows[0])
    )


def test_tv_ratios_are_ratios_and_the_default_bootstrap_seed_is_zero():
    per_seed = per_seed_of({"msmc": {"a": [1.0, 2.0]}})
    per_seed["pd"] = per_seed_of({"pd": {"a": [1.0, 2.0]}}, tv=15.0)["pd"]
    res = track_scores(per_seed, {"a": "tracking"}, {})["pd"]["tracking"]
    assert res["tv_ratio_gmean"] == pytest.approx(1.5)
    x = [np.random.default_rng(0).lognormal(size=9)]
    assert stratified_bootstrap(gmean, x) == stratified_bootstrap(gmean, x, seed=0)
    assert stratified_bootstrap(gmean, x) != stratified_bootstrap(gmean, x, seed=1)


def test_seed_mismatch_is_found_in_either_order_and_the_first_unknown_track_named():
    per_seed = per_seed_of({"msmc": {"a": [1.0, 2.0]}, "pd": {"a": [1.0, 2.0]}})
    seeds = {"msmc": {"a": [0, 2]}, "pd": {"a": [0, 1]}}
    with pytest.raises(ValueError, match="was scored on seeds"):
        track_scores(per_seed, {"a": "tracking"}, {}, seeds=seeds)
    two = per_seed_of({"msmc": {"a": [1.0], "b": [1.0]}})
    with pytest.raises(ValueError, match="unknown track 'glide'"):  # the first by name
        track_scores(two, {"a": "hover", "b": "glide"}, {})


def test_tracks_read_from_json_and_the_first_missing_scenario_named():
    import json

    per_seed = per_seed_of({"msmc": {"a": [1.0], "b": [2.0]}, "pd": {"a": [2.0], "b": [2.0]}})
    tracks = json.loads(json.dumps({"a": "tracking", "b": "survival"}))
    res = track_scores(per_seed, tracks, {})
    assert res["pd"]["tracking"]["scenarios"] == ["a"]
    assert res["pd"]["survival"]["scenarios"] == ["b"]
    assert res["pd"]["tracking"]["rmse_ratio_gmean"] == pytest.approx(2.0)
    three = {"a": "tracking", "b": "tracking", "c": "tracking"}
    with pytest.raises(ValueError, match="has no results on scenario 'b'"):
        track_scores(per_seed_of({"msmc": {"a": [1.0]}}), three, {})


def test_leave_one_out_ratios_are_not_rounded():
    doc = {
        "scenarios": {"a": {"track": "tracking"}, "b": {"track": "tracking"}},
        "policies": {
            "msmc": {"per_seed": {"a": {"rmse_m": [2.0]}, "b": {"rmse_m": [4.0]}}},
            "pd": {"per_seed": {"a": {"rmse_m": [5.0]}, "b": {"rmse_m": [4.0]}}},
        },
    }
    # ratios 2.5 and 1: gmean √2.5; without a: 1, without b: 2.5
    out = scoring.leave_one_out_from_leaderboard(doc)["pd"]
    assert out == pytest.approx({"a": 1 / np.sqrt(2.5) - 1, "b": 2.5 / np.sqrt(2.5) - 1})


def test_track_scores_bootstrap_defaults_match_the_committed_leaderboard():
    import json
    from pathlib import Path

    meta = json.loads(
        (Path(__file__).resolve().parent.parent / "leaderboard" / "leaderboard.json").read_text()
    )["meta"]["bootstrap"]
    assert (meta["resamples"], meta["level"]) == (scoring.RESAMPLES, scoring.LEVEL)
    rng = np.random.default_rng(4)
    per_seed = per_seed_of(
        {"msmc": {"a": list(rng.lognormal(size=8))}, "pd": {"a": list(rng.lognormal(size=8))}}
    )
    default = track_scores(per_seed, {"a": "tracking"}, {})
    assert default == track_scores(per_seed, {"a": "tracking"}, {}, seed=meta["seed"])
    assert default != track_scores(per_seed, {"a": "tracking"}, {}, seed=meta["seed"] + 1)


def test_probability_of_improvement_of_resamples_is_one_value_per_resample():
    rng = np.random.default_rng(8)
    a, b = rng.lognormal(size=(7, 4, 2)), rng.lognormal(size=(7, 3, 2))

    def poi(pairs):  # P(X < Y) + ½ P(X = Y) over every (episode, reference episode) pair
        x, y = pairs[:, 0], pairs[:, 1]
        return np.mean([(xi < yj) + 0.5 * (xi == yj) for xi in x for yj in y])

    expected = [(poi(a[r]) + poi(b[r])) / 2 for r in range(7)]
    np.testing.assert_allclose(probability_of_improvement([a, b]), expected, rtol=1e-12)
