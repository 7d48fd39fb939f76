"""``[sensor] delay_steps``: the measurements reach the controller k control steps late."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import cable_env
from cable_env import decode_observation, static_tensions
from cable_env.env import CableRobotEnv
from cable_env.identity import canonical_form, scenario_hash
from cable_env.scenarios import ScenarioError, get_scenario, scenario_from_dict
from cable_env.sim.params import SensorParams
from cable_env.vector_env import CableRobotVectorEnv

# The whole observation: the measurements and the reference of their step.
DELAYED = ("error", "error_rate", "position", "velocity", "ref_velocity", "ref_acceleration",
           "tensions")  # fmt: skip
HOVER = {  # the payload held still (open loop) while the circle's reference moves on
    "name": "circle-noisy",
    "duration": 1.0,
    "trajectory": "circle",
    "wind": {"base": 4.0, "gust": [{"start": 0.2, "period": 0.5, "amplitude": 3.0}]},
    "sensor": {"position_std": 0.001, "velocity_std": 0.01, "tension_std": 0.3},
}


def _scenario(k: int):
    return scenario_from_dict({**HOVER, "sensor": {**HOVER["sensor"], "delay_steps": k}})


def _open_loop_run(k: int, steps: int = 60):
    """Observations and true positions under one fixed action sequence (the same plant
    path whatever the delay: the actions do not depend on what is observed)."""
    env = CableRobotEnv(scenario=_scenario(k))
    obs, _ = env.reset(seed=3)
    scenario = env.scenario
    q0 = scenario.initial_state()[0]
    p = scenario.plant
    hold = static_tensions(q0, p).tensions[0]
    base = 2 * (hold - p.tension_min) / (p.tension_max - p.tension_min) - 1
    rng = np.random.default_rng(0)
    observed, true = [decode_observation(obs)], []
    for _ in range(steps):
        action = base + 0.02 * rng.standard_normal(4)
        obs, _, terminated, truncated, info = env.step(action.astype(np.float32))
        assert not (terminated or truncated)
        observed.append(decode_observation(obs))
        true.append(np.concatenate([info["q"], info["q_ref"], [info["error_m"]]]))
    return observed, np.array(true)


@pytest.mark.parametrize("k", [1, 3, 8])
def test_a_delayed_observation_is_the_undelayed_one_k_steps_earlier(k):
    now, true_now = _open_loop_run(0)
    late, true_late = _open_loop_run(k)
    # The plant, its reference and the true error (info) are the same, and current.
    np.testing.assert_array_equal(true_late, true_now)
    for t in range(len(now)):
        for name in DELAYED:
            np.testing.assert_allclose(
                late[t][name], now[max(t - k, 0)][name], rtol=0, atol=1e-6,
                err_msg=f"{name} at step {t} with delay {k}",
            )  # fmt: skip
    # Not trivially equal: the measurement moves from step to step.
    assert np.abs(now[10]["position"] - now[10 - k]["position"]).max() > 1e-4
    assert np.abs(now[10]["tensions"] - now[10 - k]["tensions"]).max() > 1e-2
    assert np.abs(now[10]["ref_velocity"] - now[10 - k]["ref_velocity"]).max() > 1e-4


def test_the_vector_env_delays_each_robot_alike():
    envs = CableRobotVectorEnv(3, scenario=_scenario(2))
    obs, _ = envs.reset(seed=[3, 3, 3])
    first = decode_observation(obs)["position"]
    seen = [first]
    for _ in range(4):
        obs, *_ = envs.step(np.zeros((3, 4), dtype=np.float32))
        seen.append(decode_observation(obs)["position"])
    # Steps 1 and 2 still show the reset's measurement; step 3 shows step 1's.
    np.testing.assert_array_equal(seen[1], first)
    np.testing.assert_array_equal(seen[2], first)
    assert not np.array_equal(seen[3], first)


def test_delay_is_validated_and_enters_the_hash_only_when_set():
    with pytest.raises(ValueError, match=r"SensorParams.delay_steps: must be an integer number"):
        SensorParams(delay_steps=16)
    with pytest.raises(ValueError, match=r"SensorParams.delay_steps"):
        SensorParams(delay_steps=1.5)
    with pytest.raises(ScenarioError, match=r"field 'sensor.delay_steps': expected an integer"):
        scenario_from_dict({**HOVER, "sensor": {"delay_steps": 2.0}})
    paper = get_scenario("paper")
    assert "delay_steps" not in canonical_form(paper)
    late = dataclasses.replace(paper, sensor=SensorParams(delay_steps=2))
    assert '"delay_steps":2' in canonical_form(late)
    assert scenario_hash(late) != scenario_hash(paper)
    assert cable_env.get_scenario("delay@0").sensor.delay_steps == 0
    assert scenario_hash(get_scenario("delay@0")) == scenario_hash(paper)
