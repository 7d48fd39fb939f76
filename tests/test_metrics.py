"""Each metric against values computed by hand on synthetic signals."""

from __future__ import annotations

import numpy as np
import pytest

from cable_env.bench.metrics import METRICS, EpisodeTrace, aggregate, episode_metrics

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
        infeasible=np.zeros(K, dtype=bool),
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
    infeasible = np.zeros(K, dtype=bool)
    infeasible[: K // 4] = True
    m = episode_metrics(
        trace(
            tensions_cmd=cmd,
            tensions=applied,
            length_rates=rates,
            infeasible=infeasible,
            failed=True,
        )
    )
    assert m["saturation_fraction"] == pytest.approx((K + K / 2) / (4 * K))
    assert m["infeasible_fraction"] == pytest.approx(0.25)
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
            infeasible=np.zeros(n, dtype=bool),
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
