"""Scenario files and objects that cannot be run are refused in one line naming the field."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st


# --------------------------------------------------------------------------- scenarios
def _scenario_error(data: dict) -> str:
    from cable_env.scenarios import ScenarioError, scenario_from_dict

    with pytest.raises(ScenarioError) as info:
        scenario_from_dict({"name": "s", "duration": 2.0, **data}, source="s.toml")
    message = str(info.value)
    assert message.startswith("s.toml: field '") and "\n" not in message
    return message


@pytest.mark.parametrize(
    ("data", "field", "problem"),
    [
        ({"duration": 1e9}, "duration", "longer than the 3600 s"),
        ({"plant": {"substeps": 100_000_000}}, "plant.substeps", "at most 1000"),
        ({"duration": 0.005}, "plant.dt", "longer than the duration"),
        ({"plant": {"dt": 1e-7}}, "plant.dt", "at most 1000000"),
        ({"name": ""}, "name", "must not be empty"),
        ({"name": "   "}, "name", "holds ' '"),
        # A name is part of the figures' file names and of every report: a safe set only.
        ({"name": "../../escaped"}, "name", "holds '/'"),
        ({"name": "sub/dir"}, "name", "holds '/'"),
        ({"name": ".hidden"}, "name", "must not start with a dot"),
        ({"name": "-x"}, "name", "must start with a letter, a digit or '_'"),
        ({"name": "@SUM"}, "name", "must start with a letter, a digit or '_'"),
        ({"name": "evil|name\nrow"}, "name", "holds '|'"),
        ({"name": "tab\tname"}, "name", "holds '\\t'"),
        ({"name": "x" * 101}, "name", "at most 100"),
        ({"initial_offset": [float("nan"), 0.0, 0.0]}, "initial_offset", "finite"),
        ({"initial_offset": [0.0, float("inf"), 0.0]}, "initial_offset", "finite"),
        # 3 km/s on a 3 m circle: ω = 1000 rad/s.
        ({"trajectory_params": {"omega": 1000.0}}, "trajectory", "at most 10 m/s"),
        # 9 m/s on a 0.2 m circle needs 405 m/s², 2 kN of pull from 1 kN of cables.
        (
            {"trajectory_params": {"radius": 0.2, "omega": 45.0}},
            "trajectory",
            "the four cables pull at most 1000 N",
        ),
        # A 10 ms move of 9 m falls between two 10 ms samples: caught as a jump.
        (
            {
                "duration": 20.0,
                "trajectory": "point_to_point",
                "trajectory_params": {"move_time": 0.01},
            },
            "trajectory",
            "at most 10 m/s",
        ),
        (
            {"trajectory": "point_to_point", "trajectory_params": {"waypoints": "abc"}},
            "trajectory_params.waypoints",
            "expected an array of [x, y, z] points",
        ),
        (
            {
                "trajectory": "point_to_point",
                "trajectory_params": {"waypoints": [[6, 4, 4], [7, "x", 4]]},
            },
            "trajectory_params.waypoints[1]",
            "expected [x, y, z], three finite numbers",
        ),
    ],
)
def test_absurd_scenarios_are_refused_naming_the_field(data, field, problem):
    message = _scenario_error(data)
    assert f"field '{field}'" in message and problem in message


def test_the_paper_reference_is_within_the_bounds():
    from cable_env.scenarios import MAX_REFERENCE_SPEED, get_scenario

    s = get_scenario("paper")
    t = np.linspace(0.0, s.duration, 2001)
    _, qd, _ = s.trajectory(t)
    # Analytic circle: speed r ω, centripetal acceleration r ω².
    r, w = s.trajectory.radius, s.trajectory.omega
    np.testing.assert_allclose(np.linalg.norm(qd[:, :2], axis=1), r * w, rtol=1e-9)
    assert r * w < MAX_REFERENCE_SPEED
    assert s.plant.mass * np.hypot(r * w * w, s.plant.gravity) < 4 * s.plant.tension_max


def test_python_built_scenario_rejects_nan_offset():
    from cable_env.scenarios import Scenario, ScenarioError

    with pytest.raises(ScenarioError, match="initial_offset"):
        Scenario(name="x", initial_offset=(float("nan"), 0.0, 0.0))


@settings(max_examples=30, deadline=None)
@given(duration=st.floats(min_value=3600.001, max_value=1e15))
def test_any_duration_beyond_an_hour_is_refused(duration):
    assert "field 'duration'" in _scenario_error({"duration": duration})


def test_invalid_utf8_and_missing_file_name_the_file(tmp_path):
    from cable_env.scenarios import ScenarioError, load_scenario

    bad = tmp_path / "latin1.toml"
    bad.write_bytes('name = "böe"\n'.encode("latin-1"))
    with pytest.raises(ScenarioError, match=r"latin1\.toml: not UTF-8 text \(byte 9 is 0xf6\)"):
        load_scenario(bad)
    with pytest.raises(ScenarioError, match=r"^scenario file not found: .*absent\.toml$"):
        load_scenario(tmp_path / "absent.toml")


def test_make_with_scenario_none_is_the_default_and_junk_is_one_line():
    import gymnasium as gym

    import cable_env  # noqa: F401  (registers the env)
    from cable_env.scenarios import ScenarioError
    from cable_env.simulation import ScenarioPool

    assert [s.name for s in ScenarioPool(None).entries] == ["paper"]
    env = gym.make("CableRobot-v0", scenario=None)
    try:
        env.reset(seed=0)
        assert env.unwrapped.scenario.name == "paper"
    finally:
        env.close()
    with pytest.raises(ScenarioError, match="got int 5"):
        ScenarioPool(5)
