"""Each metric against values computed by hand on synthetic signals."""

from __future__ import annotations

import numpy as np
import pytest

from cable_env.bench.metrics import (
    METRICS,
    EpisodeTrace,
    aggregate,
    check_finite,
    episode_metrics,
    finite_trace,
)

DT = 0.01
K = 1000


def trace(**overrides) -> EpisodeTrace:
    base = dict(
        dt=DT,
        error=np.tile([0.03, 0.04, 0.0], (K, 1)),
        velocity_error=np.tile([0.0, 0.3, 0.4], (K, 1)),
        tensions=np.full((K, 4), 30.0),
        tensions_cmd=np.full((K, 4), 30.0),
        previous_cmd=np.full(4, 30.0),
        length_rates=np.zeros((K, 4)),
        reference_margin=np.full(K, 40.0),
        saturated=np.zeros(K, dtype=bool),
        rewards=np.full(K, -0.5),
        failed=False,
        tension_min=5.0,
        tension_max=250.0,
    )
    base.update(overrides)
    return EpisodeTrace(**base)


def test_error_metrics_of_a_constant_error():
    m = episode_metrics(trace())
    assert m["rmse_m"] == pytest.approx(0.05)
    assert (m["rmse_x_m"], m["rmse_y_m"], m["rmse_z_m"]) == pytest.approx((0.03, 0.04, 0.0))
    assert m["max_error_m"] == pytest.approx(0.05)
    assert m["iae_m_s"] == pytest.approx(0.05 * K * DT)
    assert m["itae_m_s2"] == pytest.approx(0.05 * DT * DT * K * (K + 1) / 2)
    assert m["vel_rmse_m_s"] == pytest.approx(0.5)
    assert m["return"] == pytest.approx(-0.5 * K)
    assert m["failure_rate"] == 0.0
    assert m["settling_time_s"] == 0.0  # always inside the 5 cm band


def test_settling_time_is_the_last_exit_from_the_band():
    err = np.zeros((K, 3))
    err[:10, 0] = 0.2
    err[500, 1] = 0.06  # one late excursion
    assert episode_metrics(trace(error=err))["settling_time_s"] == pytest.approx(501 * DT)
    err[-1, 2] = 0.1  # never settles: the whole episode
    assert episode_metrics(trace(error=err))["settling_time_s"] == pytest.approx(K * DT)


def test_total_variation_counts_every_change_of_the_command():
    cmd = np.full((K, 4), 30.0)
    cmd[::2, 0] = 40.0  # cable 1 flips by 10 N every step, from 30 before the first
    m = episode_metrics(trace(tensions_cmd=cmd))
    assert m["tension_tv_n_per_s"] == pytest.approx(10.0 * K / (K * DT))


def test_high_frequency_fraction_of_two_tones():
    t = DT * np.arange(1, K + 1)
    signal = 30 + np.sin(2 * np.pi * 1.0 * t) + 0.5 * np.sin(2 * np.pi * 20.0 * t)
    cmd = np.repeat(signal[:, None], 4, axis=1)
    m = episode_metrics(trace(tensions_cmd=cmd))
    assert m["tension_hf_fraction"] == pytest.approx(0.25 / 1.25, rel=1e-9)


def test_bounds_saturation_feasibility_and_energy():
    cmd = np.full((K, 4), 30.0)
    cmd[:, 0] = 250.0
    cmd[: K // 2, 1] = 5.0
    applied = np.full((K, 4), 30.0)
    applied[3, 2] = 4.0 + 1.0
    applied[7, 3] = 249.0
    rates = np.tile([0.1, -0.1, 0.2, 0.0], (K, 1))
    margin = np.full(K, 12.0)
    margin[: K // 4] = -3.0  # the reference itself is beyond the cables: physics
    saturated = np.zeros(K, dtype=bool)
    saturated[K // 2 : K // 2 + K // 10] = True  # the controller's own demand clipped
    m = episode_metrics(
        trace(
            tensions_cmd=cmd,
            tensions=applied,
            length_rates=rates,
            reference_margin=margin,
            saturated=saturated,
            failed=True,
        )
    )
    assert m["saturation_fraction"] == pytest.approx((K + K / 2) / (4 * K))
    assert m["infeasible_fraction"] == pytest.approx(0.25)
    assert m["clipped_fraction"] == pytest.approx(0.1)
    assert (m["tension_min_n"], m["tension_max_n"]) == (5.0, 249.0)
    # Σ |T L̇| dt: 30 N × (0.1 + 0.1 + 0.2) m/s over K dt, adjusted for the two odd samples.
    expected = (30 * 0.4 * K - 30 * 0.2 + 5.0 * 0.2) * DT
    assert m["cable_energy_j"] == pytest.approx(expected)
    assert m["failure_rate"] == 1.0


def failed_after(err: np.ndarray) -> dict[str, float]:
    """Metrics of an episode that failed after len(err) steps of a K-step scenario."""
    n = len(err)
    return episode_metrics(
        trace(
            error=err,
            velocity_error=np.zeros((n, 3)),
            tensions=np.full((n, 4), 30.0),
            tensions_cmd=np.full((n, 4), 30.0),
            length_rates=np.zeros((n, 4)),
            reference_margin=np.full(n, 40.0),
            saturated=np.zeros(n, dtype=bool),
            rewards=np.zeros(n),
            failed=True,
            total_steps=K,
        )
    )


def test_a_failed_episode_is_scored_over_the_whole_scenario():
    lived = 100
    err = np.tile([0.0, 0.0, 0.01], (lived, 1))
    err[-1] = [0.0, 0.0, 2.0]  # blown away: the last error is held for the rest
    m = failed_after(err)
    held = K - lived + 1
    assert m["rmse_m"] == pytest.approx(np.sqrt(((lived - 1) * 0.01**2 + held * 4.0) / K))
    assert m["iae_m_s"] == pytest.approx(((lived - 1) * 0.01 + held * 2.0) * DT)
    assert m["settling_time_s"] == pytest.approx(K * DT)
    assert m["tension_tv_n_per_s"] == 0.0 and m["failure_rate"] == 1.0
    # Failing later, at the same error, costs less.
    err_late = np.vstack([np.tile([0.0, 0.0, 0.01], (4 * lived, 1)), [[0.0, 0.0, 2.0]]])
    assert failed_after(err_late)["rmse_m"] < m["rmse_m"]


def test_aggregate_gives_mean_std_and_a_deterministic_bootstrap_interval():
    episodes = [dict.fromkeys(METRICS, v) for v in (1.0, 2.0, 3.0, 4.0)]
    a = aggregate(episodes)
    b = aggregate(episodes)
    assert a == b
    assert a["rmse_m"]["mean"] == pytest.approx(2.5)
    assert a["rmse_m"]["std"] == pytest.approx(np.std([1, 2, 3, 4], ddof=1))
    lo, hi = a["rmse_m"]["ci95"]
    assert 1.0 <= lo < 2.5 < hi <= 4.0
    single = aggregate(episodes[:1])
    assert single["rmse_m"] == {"mean": 1.0, "std": 0.0, "ci95": [1.0, 1.0]}


def test_the_physics_share_covers_the_steps_lived_of_a_whole_scenario_margin():
    # The audit's margin spans the scenario (K steps); a failure after K/2 steps is
    # judged on its own steps only, where half of them are infeasible.
    margin = np.full(K, 10.0)
    margin[K // 4 : K // 2] = -1.0
    n = K // 2
    m = episode_metrics(
        trace(
            error=np.zeros((n, 3)),
            velocity_error=np.zeros((n, 3)),
            tensions=np.full((n, 4), 30.0),
            tensions_cmd=np.full((n, 4), 30.0),
            length_rates=np.zeros((n, 4)),
            reference_margin=margin,
            saturated=np.zeros(n, dtype=bool),
            rewards=np.zeros(n),
            failed=True,
            total_steps=K,
        )
    )
    assert m["infeasible_fraction"] == pytest.approx(0.5)


def test_reach_time_and_rmse_after_reach():
    err = np.zeros((K, 3))
    err[:300, 0] = 0.5  # off the reference until step 300 (t = 3 s)
    err[300:, 1] = 0.02
    m = episode_metrics(trace(error=err))
    assert m["settling_time_s"] == pytest.approx(300 * DT)
    assert m["rmse_after_reach_m"] == pytest.approx(0.02)
    # Never reached (outside the band at the last step): the whole episode's RMSE.
    err[-1, 0] = 0.3
    m = episode_metrics(trace(error=err))
    assert m["settling_time_s"] == pytest.approx(K * DT)
    assert m["rmse_after_reach_m"] == pytest.approx(m["rmse_m"])
    # ... but never below the 5 cm band, the worst a reaching episode can score: 1 cm
    # throughout and 6 cm at the last step is worse than reaching late at 4.9 cm.
    never = np.tile([0.01, 0.0, 0.0], (K, 1))
    never[-1, 0] = 0.06
    late = np.tile([0.049, 0.0, 0.0], (K, 1))
    late[:900, 0] = 0.3
    m_never = episode_metrics(trace(error=never))["rmse_after_reach_m"]
    assert m_never == pytest.approx(0.05)
    assert m_never > episode_metrics(trace(error=late))["rmse_after_reach_m"]


def test_time_beyond_10cm_and_recovery_after_the_margin_turns_positive():
    err = np.zeros((K, 3))
    err[200:450, 2] = 0.4  # blown off during and after the infeasible stretch
    err[600, 2] = 0.11  # one late excursion: recovered for good only after it
    margin = np.full(K, 5.0)
    margin[100:300] = -2.0  # steps 101..300 infeasible: the wind is holdable from t = 3 s
    m = episode_metrics(trace(error=err, reference_margin=margin))
    assert m["time_beyond_10cm_s"] == pytest.approx(251 * DT)
    assert m["recovery_time_s"] == pytest.approx((601 - 300) * DT)
    # Back within 10 cm before the margin turns positive: nothing to recover.
    err[250:, 2] = 0.0
    assert episode_metrics(trace(error=err, reference_margin=margin))["recovery_time_s"] == 0.0
    # Never back: censored at the end of the episode.
    err[-1, 2] = 1.0
    m = episode_metrics(trace(error=err, reference_margin=margin))
    assert m["recovery_time_s"] == pytest.approx((K - 300) * DT)
    # No infeasible step: the time until the error stays within 10 cm.
    m = episode_metrics(trace(error=err, reference_margin=np.full(K, 5.0)))
    assert m["recovery_time_s"] == pytest.approx(K * DT)


def test_a_blown_up_episode_is_scored_as_a_failure_holding_its_last_finite_error():
    lived = 400
    err = np.tile([0.0, 0.02, 0.0], (K, 1))
    err[lived - 1] = [0.0, 0.0, 0.7]  # the last finite error before the blow-up
    err[lived:] = np.nan
    vel = np.zeros((K, 3))
    vel[lived:] = np.inf
    cmd = np.full((K, 4), 30.0)
    cmd[lived + 3 :] = np.nan
    m = episode_metrics(trace(error=err, velocity_error=vel, tensions_cmd=cmd, tensions=cmd.copy()))
    assert all(np.isfinite(v) for v in m.values())
    assert m["failure_rate"] == 1.0
    # The same as an episode that failed after `lived` steps with that error: the rest
    # held, scored over the whole scenario.
    reference = failed_after(err[:lived])
    for name in ("rmse_m", "max_error_m", "iae_m_s", "itae_m_s2", "settling_time_s"):
        assert m[name] == pytest.approx(reference[name]), name
    assert m["max_error_m"] == pytest.approx(0.7)


def test_a_blow_up_at_the_first_step_holds_the_failure_bound_never_0():
    err = np.full((K, 3), np.nan)
    # Along the error at reset, lengthened to the failure bound (2 m).
    tr = trace(error=err, initial_error=np.array([0.0, 0.3, 0.4]))
    m = episode_metrics(tr)
    assert m["rmse_m"] == pytest.approx(2.0) and m["failure_rate"] == 1.0
    assert m["rmse_y_m"] == pytest.approx(2.0 * 0.6) and m["rmse_z_m"] == pytest.approx(1.6)
    # A start on the reference (error 0 at reset): still the bound, never perfect tracking.
    m = episode_metrics(trace(error=err, initial_error=np.zeros(3)))
    assert m["rmse_m"] == pytest.approx(2.0) and m["max_error_m"] == pytest.approx(2.0)
    assert m["rmse_x_m"] == pytest.approx(2.0 / np.sqrt(3.0))
    # A start beyond the bound keeps its own error; another env bound is followed.
    m = episode_metrics(trace(error=err, initial_error=np.array([0.0, 3.0, 4.0])))
    assert m["rmse_m"] == pytest.approx(5.0)
    m = episode_metrics(trace(error=err, initial_error=np.zeros(3), error_bound=0.5))
    assert m["rmse_m"] == pytest.approx(0.5)
    finite = trace()
    assert finite_trace(finite) is finite  # nothing to replace: the same trace
    with pytest.raises(ValueError, match="initial_error"):
        episode_metrics(trace(error=err))


def test_a_non_finite_metric_names_scenario_seed_and_metric():
    with pytest.raises(ValueError, match=r"scenario 'gusty' seed 7: metric rmse_m is nan"):
        check_finite({"rmse_m": float("nan")}, "gusty", 7)
    episodes = [dict.fromkeys(METRICS, 1.0), dict.fromkeys(METRICS, 1.0)]
    episodes[1]["tension_tv_n_per_s"] = float("inf")
    with pytest.raises(ValueError, match=r"scenario 'eog' seed 4: metric tension_tv"):
        aggregate(episodes, labels=["scenario 'eog' seed 3", "scenario 'eog' seed 4"])


def test_a_failed_episode_never_recovers_without_an_audit():
    """The env margin is held past the failure; recovery is censored, never 0."""
    lived = 300
    err = np.tile([0.0, 0.0, 0.01], (lived, 1))
    err[-1] = [0.0, 0.0, 2.0]
    n = lived

    def failed(margin):
        return episode_metrics(
            trace(
                error=err, velocity_error=np.zeros((n, 3)), tensions=np.full((n, 4), 30.0),
                tensions_cmd=np.full((n, 4), 30.0), length_rates=np.zeros((n, 4)),
                reference_margin=margin, saturated=np.zeros(n, dtype=bool),
                rewards=np.zeros(n), failed=True, total_steps=K,
            )
        )["recovery_time_s"]  # fmt: skip

    # negative when it failed (held to the end): from the failing step, t = 2.99 s
    held_negative = np.full(n, 5.0)
    held_negative[200:] = -1.0
    assert failed(held_negative) == pytest.approx((K - (lived - 1)) * DT)
    # cleared at t = 1.5 s, before the failure: from t_clear
    cleared = np.full(n, 5.0)
    cleared[100:150] = -1.0
    assert failed(cleared) == pytest.approx((K - 150) * DT)
    # feasible throughout: the whole scenario (t_clear = 0)
    assert failed(np.full(n, 5.0)) == pytest.approx(K * DT)
    # small held error after a failure (a ground strike on the reference): still censored
    err[-1] = [0.0, 0.0, 0.01]
    assert failed(held_negative) == pytest.approx((K - (lived - 1)) * DT)


def test_per_axis_rmse_of_a_vertical_error():
    err = np.tile([0.0, 0.0, 0.3], (K, 1))
    err[::2, 2] = -0.1  # alternating −0.1 and 0.3: RMS √((0.01 + 0.09) / 2)
    m = episode_metrics(trace(error=err))
    assert m["rmse_z_m"] == pytest.approx(np.sqrt(0.05))
    assert (m["rmse_x_m"], m["rmse_y_m"]) == (0.0, 0.0)


def test_chattering_counts_power_above_5_hz_only():
    # docs/design.md §9: the fraction of tension-signal power above 5 Hz; a 4.5 Hz tone is below
    t = DT * np.arange(1, K + 1)
    signal = 30 + np.sin(2 * np.pi * 4.5 * t) + 0.5 * np.sin(2 * np.pi * 6.0 * t)
    cmd = np.repeat(signal[:, None], 4, axis=1)
    m = episode_metrics(trace(tensions_cmd=cmd))
    assert m["tension_hf_fraction"] == pytest.approx(0.25 / 1.25, rel=1e-9)


def test_rmse_after_reach_starts_at_the_first_step_inside_for_good():
    err = np.zeros((K, 3))
    err[:300, 0] = 0.5
    err[300:, 1] = 0.01
    err[300, 1] = 0.04  # the first step back inside the band counts
    m = episode_metrics(trace(error=err))
    expected = np.sqrt((0.04**2 + (K - 301) * 0.01**2) / (K - 300))
    assert m["rmse_after_reach_m"] == pytest.approx(expected, rel=1e-12)


def test_the_first_bad_value_is_the_one_named():
    episodes = [dict.fromkeys(METRICS, 1.0) for _ in range(3)]
    episodes[1]["rmse_m"] = float("nan")
    episodes[2]["rmse_m"] = float("inf")
    with pytest.raises(ValueError, match=r"^episode 1: metric rmse_m is nan$"):
        aggregate(episodes)


def test_a_blow_up_of_every_signal_at_the_first_step_holds_the_reset_values():
    nan = np.full((K, 4), np.nan)
    tr = trace(
        error=np.full((K, 3), np.nan),
        velocity_error=np.full((K, 3), np.nan),
        tensions=nan,
        tensions_cmd=nan.copy(),
        length_rates=nan.copy(),
        rewards=np.full(K, np.nan),
        previous_cmd=np.array([30.0, 31.0, 32.0, 33.0]),
        initial_error=np.array([0.0, 0.3, 0.4]),
    )
    held = finite_trace(tr)
    assert held.failed
    np.testing.assert_array_equal(held.tensions_cmd, np.tile([30.0, 31.0, 32.0, 33.0], (K, 1)))
    np.testing.assert_array_equal(held.length_rates, np.zeros((K, 4)))
    np.testing.assert_array_equal(held.rewards, np.zeros(K))
    np.testing.assert_array_equal(held.velocity_error, np.zeros((K, 3)))
    m = episode_metrics(tr)
    assert m["tension_tv_n_per_s"] == 0.0 and m["cable_energy_j"] == 0.0 and m["return"] == 0.0


def test_a_command_within_the_tolerance_of_a_bound_is_at_the_bound():
    from cable_env.bench.metrics import SATURATION_TOL_N

    cmd = np.full((K, 4), 30.0)
    cmd[:, 0] = 250.0 - SATURATION_TOL_N
    cmd[:, 1] = 5.0 + SATURATION_TOL_N
    cmd[:, 2] = 250.0 - 2 * SATURATION_TOL_N  # beyond the tolerance: not at the bound
    assert episode_metrics(trace(tensions_cmd=cmd))["saturation_fraction"] == 0.5


def test_bootstrap_ci_is_the_percentile_interval_of_resampled_means():
    from cable_env.bench.metrics import bootstrap_ci

    values = np.random.default_rng(9).normal(size=40)  # resampled means without ties
    idx = np.random.default_rng(5).integers(0, 40, size=(2000, 40))
    means = values[idx].mean(axis=1)
    expected = np.quantile(means, [0.025, 0.975])
    assert bootstrap_ci(values, np.random.default_rng(5)) == pytest.approx(tuple(expected))
    assert bootstrap_ci(np.array([3.0]), np.random.default_rng(5)) == (3.0, 3.0)


def test_a_zero_margin_is_feasible_and_a_nan_one_is_not():
    margin = np.full(K, 3.0)
    margin[:100] = 0.0  # on the boundary of the capacity: holdable
    margin[100:150] = -0.5
    margin[150:160] = np.nan  # a blown-up wind counts against the scenario
    m = episode_metrics(trace(reference_margin=margin))
    assert m["infeasible_fraction"] == pytest.approx(60 / K)


def test_the_chattering_share_does_not_depend_on_the_amplitude():
    t = DT * np.arange(1, K + 1)
    tones = np.sin(2 * np.pi * 1.0 * t) + 0.5 * np.sin(2 * np.pi * 20.0 * t)
    for scale in (1e-4, 1.0, 50.0):  # total power far below and above 1 N²
        cmd = np.repeat((30 + scale * tones)[:, None], 4, axis=1)
        m = episode_metrics(trace(tensions_cmd=cmd))
        assert m["tension_hf_fraction"] == pytest.approx(0.2, rel=1e-6), scale


def test_bootstrap_ci_of_two_values_spans_them():
    from cable_env.bench.metrics import bootstrap_ci

    # resampled means of (0, 1) are 0, 0.5 or 1: the 95 % interval is [0, 1]
    assert bootstrap_ci(np.array([0.0, 1.0]), np.random.default_rng(0)) == (0.0, 1.0)


def test_a_constant_command_has_no_chattering_and_the_slowest_bin_counts():
    assert episode_metrics(trace())["tension_hf_fraction"] == 0.0  # constant 30 N
    t = DT * np.arange(1, K + 1)
    # 0.1 Hz is the first bin of a 10 s record; 20 Hz is above the cut
    signal = 30 + np.sin(2 * np.pi * 0.1 * t) + 0.5 * np.sin(2 * np.pi * 20.0 * t)
    cmd = np.repeat(signal[:, None], 4, axis=1)
    assert episode_metrics(trace(tensions_cmd=cmd))["tension_hf_fraction"] == pytest.approx(0.2)


def test_labels_name_the_first_bad_episode():
    episodes = [dict.fromkeys(METRICS, 1.0) for _ in range(3)]
    episodes[0]["iae_m_s"] = float("nan")
    episodes[2]["iae_m_s"] = float("nan")
    with pytest.raises(ValueError, match=r"^seed 0: metric iae_m_s is nan$"):
        aggregate(episodes, labels=["seed 0", "seed 1", "seed 2"])


def test_a_blow_up_at_the_first_step_alone_needs_the_reset_error():
    err = np.zeros((K, 3))
    err[0] = np.nan  # only the first step
    with pytest.raises(ValueError, match="initial_error"):
        episode_metrics(trace(error=err))


def test_an_error_exactly_on_the_band_is_inside_it():
    err = np.zeros((K, 3))
    err[:300, 0] = 0.5
    err[300:, 0] = 0.05  # the 5 cm band itself
    m = episode_metrics(trace(error=err))
    assert m["settling_time_s"] == pytest.approx(300 * DT)
    assert m["rmse_after_reach_m"] == pytest.approx(0.05)
