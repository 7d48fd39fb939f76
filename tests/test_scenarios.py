"""The scenario registry and the TOML loader's errors."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import cable_env
from cable_env.scenarios import (
    RandomGustScenarios,
    ScenarioError,
    get_scenario,
    load_scenario,
    scenario_names,
)

GOOD = """
name = "crossgust"
duration = 20.0
trajectory = "circle"
initial_offset = [0.5, 0.0, 0.0]

[wind]
heading_deg = 90.0
base = 5.0
[[wind.gust]]
start = 4.0
period = 3.0
amplitude = 8.0
[wind.ramp]
start = 10.0
peak = 13.0
hold = 3.0
amplitude = 4.0
[wind.random]
amplitude = 1.0
omega = 2.0
[wind.turbulence]
model = "dryden"
intensity = 0.2

[plant]
mass = 6.0
"""


def test_design_example_loads(write_toml):
    s = load_scenario(write_toml(GOOD))
    assert s.name == "crossgust" and s.split == "test"
    assert s.plant.mass == 6.0 and s.nominal.mass == 5.0  # a mass the controllers don't know
    assert s.wind.heading_deg == 90.0 and s.wind.gusts[0].amplitude == 8.0
    assert s.wind.turbulence.intensity == 0.2
    q0, qd0 = s.initial_state()
    np.testing.assert_allclose(q0, [13.5, 6.0, 5.0])
    np.testing.assert_allclose(qd0, [0.0, 1.5, 0.0])


def test_registry_covers_the_design_list():
    names = set(scenario_names())
    required = {
        "calm",
        "base-wind",
        "paper",
        "strong-gust",
        "repeated-gusts",
        "crosswind",
        "turning-wind",
        "dryden-light",
        "dryden-moderate",
        "dryden-severe",
        "eog",
        "mass-mismatch",
        "sensor-noise",
        "slow-winch",
        "random-gusts",
    }
    assert required <= names
    assert set(scenario_names("train")) | set(scenario_names("test")) == names
    assert not set(scenario_names("train")) & set(scenario_names("test"))
    paper = get_scenario("paper")
    assert paper.wind.base == 5.0 and paper.wind.gusts[0].amplitude == 6.0
    assert (paper.wind.ramp.start, paper.wind.ramp.peak, paper.wind.ramp.hold) == (10, 13, 3)
    assert (paper.wind.random.amplitude, paper.wind.random.omega) == (1.0, 2.0)
    assert cable_env.DEFAULT_SCENARIO == "paper"


@pytest.mark.parametrize("name", scenario_names())
def test_every_scenario_is_trackable_by_a_plain_pd_in_wrench_mode(name):
    """A PD + feedforward loop finishes each scenario, unless the wind outgrows the cables.

    A suspended robot can only push sideways as far as gravity keeps its cables taut: in
    severe turbulence the demanded force can leave the wrench-feasible set, and then a
    termination must follow infeasible allocations, never come out of the blue.
    """
    env = gym.make("CableRobot-v0", scenario=name, action_mode="wrench")
    obs, info = env.reset(seed=0)
    scenario = env.unwrapped.scenario
    m = env.unwrapped.nominal_params.mass
    infeasible = 0
    for step in range(1, scenario.steps + 1):
        o = cable_env.decode_observation(obs)
        force = m * (o["ref_acceleration"] + 40.0 * o["error"] + 12.0 * o["error_rate"])
        obs, _, terminated, truncated, info = env.step((force / 200.0).astype(np.float32))
        infeasible += not info["feasible"]
        if terminated:
            assert infeasible >= 50, (name, step, info["failure"], infeasible)
            return
        if truncated:
            break
    assert step == scenario.steps == round(scenario.duration / 0.01)
    assert info["t"] == pytest.approx(scenario.duration)
    assert info["error_m"] < 0.5


def test_generator_is_seeded_and_varied():
    gen = get_scenario("random-gusts")
    assert isinstance(gen, RandomGustScenarios) and gen.split == "train"
    a = gen.sample(np.random.default_rng(5))
    b = gen.sample(np.random.default_rng(5))
    c = gen.sample(np.random.default_rng(6))
    assert a == b and a != c
    winds = {gen.sample(np.random.default_rng(s)).wind.heading_deg for s in range(10)}
    assert len(winds) == 10


@pytest.mark.parametrize(
    ("text", "field", "problem"),
    [
        ('name = "x"\nduraton = 3.0\n', "duraton", "unknown field"),
        ('name = "x"\nduration = "long"\n', "duration", "expected a number"),
        ('name = "x"\n[wind]\nbase = 5.0\nspeed = 3\n', "wind.speed", "unknown field"),
        ('name = "x"\n[wind]\nbase = true\n', "wind.base", "expected a number"),
        (
            'name = "x"\n[[wind.gust]]\nstart = 1.0\nperiod = 2.0\n',
            "wind.gust[0].amplitude",
            "is required",
        ),
        (
            'name = "x"\n[[wind.gust]]\nstart = 1.0\nperiod = -2.0\namplitude = 3.0\n',
            "wind.gust[0].period",
            "positive",
        ),
        ('name = "x"\n[wind]\ngust = 3\n', "wind.gust", "array of tables"),
        (
            'name = "x"\n[wind.turbulence]\nmodel = "vonkarman"\n',
            "wind.turbulence.model",
            "must be one of",
        ),
        ('name = "x"\n[plant]\nmas = 6.0\n', "plant.mas", "unknown field"),
        ('name = "x"\n[plant]\nmass = -1.0\n', "plant.mass", "positive"),
        ('name = "x"\n[plant]\nsubsteps = 2.5\n', "plant.substeps", "integer"),
        ('name = "x"\ninitial_offset = [1, 2]\n', "initial_offset", "three numbers"),
        ('name = "x"\ntrajectory = "spiral"\n', "trajectory", "unknown trajectory"),
        ('name = "x"\n[trajectory_params]\nradius = 30.0\n', "trajectory", "workspace"),
        (
            'name = "x"\n[trajectory_params]\nradios = 3.0\n',
            "trajectory_params.radios",
            "unknown parameter",
        ),
        ('name = "x"\nsplit = "validation"\n', "split", "must be one of"),
        ("duration = 5.0\n", "name", "is required"),
        ('name = "x"\n[sensor]\nposition_std = -0.1\n', "sensor.position_std", "non-negative"),
        (
            'name = "x"\n[wind.ramp]\nstart = 5.0\npeak = 4.0\namplitude = 1.0\n',
            "wind.ramp.peak",
            "after start",
        ),
    ],
)
def test_bad_files_name_the_file_and_the_field(write_toml, text, field, problem):
    path = write_toml(text)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    message = str(err.value)
    assert str(path) in message
    assert f"'{field}'" in message
    assert problem in message
    assert "\n" not in message


def test_malformed_toml_names_the_file(write_toml):
    path = write_toml('name = "x"\n[wind\nbase = 5\n')
    with pytest.raises(ScenarioError, match="invalid TOML") as err:
        load_scenario(path)
    assert str(path) in str(err.value)


def test_missing_file_and_unknown_name():
    with pytest.raises(ScenarioError, match=r"^scenario file not found: /nonexistent/x\.toml$"):
        load_scenario("/nonexistent/x.toml")
    with pytest.raises(ScenarioError, match="unknown scenario 'nope'"):
        gym.make("CableRobot-v0", scenario="nope")


def test_env_accepts_a_toml_path_and_a_list(write_toml):
    path = write_toml(GOOD)
    env = gym.make("CableRobot-v0", scenario=str(path))
    env.reset(seed=0)
    assert env.unwrapped.scenario.name == "crossgust"
    assert env.unwrapped.params.mass == 6.0 and env.unwrapped.nominal_params.mass == 5.0
    env = gym.make("CableRobot-v0", scenario=["paper", "calm", "random-gusts"])
    seen = set()
    for seed in range(12):
        env.reset(seed=seed)
        seen.add(env.unwrapped.scenario.name)
    assert seen == {"paper", "calm", "random-gusts"}
    env.reset(options={"scenario": "eog"})
    assert env.unwrapped.scenario.name == "eog"
    env.reset()
    assert env.unwrapped.scenario.name == "eog"  # stays selected
