"""Stress ladders: the built-in ones, ladder files and their errors, level scenarios."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import cable_env
from cable_env.bench.audit import audit_scenario
from cable_env.bench.stress import LadderInfo, feasibility
from cable_env.identity import scenario_hash
from cable_env.ladders import get_ladder, ladder_names, level_label, load_ladder
from cable_env.scenarios import ScenarioError, get_scenario
from cable_env.sim.wind import Gust

TEST_LADDERS = ["delay", "gust", "mass", "sensor-noise", "turbulence", "winch-lag"]

# A short user ladder on a 3 s hover, so that a CLI run takes seconds.
SHORT = """
name = "short"
duration = 3.0
trajectory = "hover"

[wind]
base = 3.0
[[wind.gust]]
start = 0.5
period = 1.0
amplitude = 2.0

[ladder]
name = "my-gusts"
field = "wind.gust[0].amplitude"
levels = [2.0, 6.0, 40.0]
"""


def test_the_test_ladders_are_the_design_six_with_8_to_13_levels():
    assert ladder_names("test") == TEST_LADDERS
    fields = {n: get_ladder(n).field for n in TEST_LADDERS}
    assert fields == {
        "delay": "sensor.delay_steps",
        "gust": "wind.gust[0].amplitude",
        "mass": "plant.mass",
        "sensor-noise": "sensor.position_std",
        "turbulence": "wind.base",
        "winch-lag": "plant.actuator_tau",
    }
    for name in TEST_LADDERS:
        lad = get_ladder(name)
        assert 8 <= len(lad.levels) <= 13, name
        assert all(b > a for a, b in zip(lad.levels, lad.levels[1:], strict=False)), name
        assert all(s.split == "test" and s.ladder == name for s in lad.scenarios)
    ranges = {n: (get_ladder(n).levels[0], get_ladder(n).levels[-1]) for n in TEST_LADDERS}
    assert ranges == {
        "delay": (0, 8),
        "gust": (2.0, 16.0),
        "mass": (5.0, 25.0),
        "sensor-noise": (0.0, 0.02),
        "turbulence": (3.0, 20.0),
        "winch-lag": (0.05, 0.6),
    }


def test_train_ladders_sweep_the_same_fields_on_train_scenarios():
    train = ladder_names("train")
    assert len(train) == 6
    test_fields = {get_ladder(n).field.split(".")[0] for n in TEST_LADDERS}
    for name in train:
        lad = get_ladder(name)
        assert lad.field.split(".")[0] in test_fields
        assert all(s.split == "train" for s in lad.scenarios)
        # A train ladder's levels are never a test scenario.
        test_hashes = {scenario_hash(s) for n in TEST_LADDERS for s in get_ladder(n).scenarios} | {
            scenario_hash(get_scenario(n)) for n in cable_env.scenario_names("test")
        }
        assert not {scenario_hash(s) for s in lad.scenarios} & test_hashes, name


def test_a_level_is_its_base_with_the_field_set_and_hashes_like_it():
    paper = get_scenario("paper")
    level = get_scenario("gust@10")
    assert level.name == "gust@10" and level.ladder == "gust"
    assert level.wind.gusts == (Gust(start=4.0, period=3.0, amplitude=10.0),)
    by_hand = dataclasses.replace(
        paper, wind=dataclasses.replace(paper.wind, gusts=level.wind.gusts)
    )
    assert scenario_hash(level) == scenario_hash(by_hand)
    assert scenario_hash(level) != scenario_hash(paper)
    # The mass ladder's first level is the paper's physics: the same hash.
    assert scenario_hash(get_scenario("mass@5")) == scenario_hash(paper)
    # Both spellings of a level name resolve it; a missing level is named.
    assert get_scenario("gust@10.0") is level
    with pytest.raises(ScenarioError, match=r"ladder 'gust' has no level '11'; levels: 2, 4"):
        get_scenario("gust@11")
    with pytest.raises(ScenarioError, match="unknown ladder 'nope'"):
        get_scenario("nope@1")


def test_the_sensor_noise_ladder_scales_velocity_and_tension_noise_with_position():
    s = get_scenario("sensor-noise@0.005").sensor
    assert (s.position_std, s.velocity_std, s.tension_std) == pytest.approx((0.005, 0.05, 1.25))
    assert get_scenario("delay@3").sensor.delay_steps == 3
    wind = get_scenario("turbulence@7").wind
    assert wind.base == 7.0 and wind.turbulence.intensity is None  # Dryden at W20 = V_b


def test_a_level_runs_in_the_env_by_its_name():
    env = gym.make("CableRobot-v0", scenario="winch-lag@0.3")
    obs, _ = env.reset(seed=0)
    assert env.unwrapped.scenario.name == "winch-lag@0.3"
    assert env.unwrapped.scenario.plant.actuator_tau == 0.3
    assert obs.shape == env.observation_space.shape


def test_level_labels_are_short_and_exact():
    assert [level_label(v) for v in (16.0, 0.05, 0.0075, 3, 1e-7)] == [
        "16",
        "0.05",
        "0.0075",
        "3",
        "1e-07",
    ]
    assert level_label(0.1 + 0.2) == repr(0.1 + 0.2)  # never rounded into another level


def test_feasibility_limits_agree_with_the_audit_of_every_level():
    """The gust ladder's limit is the highest level whose every seed keeps a margin ≥ 0."""
    lad = get_ladder("gust")
    seeds = [0, 1]
    audits = {s.name: audit_scenario(s, seeds) for s in lad.scenarios}
    entries = {n: {"audit": a.to_json()} for n, a in audits.items()}
    limit, index = feasibility(LadderInfo.of(lad), entries)
    feasible = [all(np.all(sa.margin_n >= 0) for sa in audits[n].per_seed) for n in lad.names]
    assert index == max(i for i, ok in enumerate(feasible) if ok)
    assert limit == lad.levels[index]
    assert feasible[0] and not feasible[-1]  # the ladder spans the limit
    assert all(a.track == "stress" for a in audits.values())


def test_a_ladder_file_loads_with_every_level_checked(write_toml):
    lad = load_ladder(write_toml(SHORT))
    assert lad.name == "my-gusts" and lad.names == ["my-gusts@2", "my-gusts@6", "my-gusts@40"]
    assert [s.wind.gusts[0].amplitude for s in lad.scenarios] == [2.0, 6.0, 40.0]
    assert all(s.duration == 3.0 and s.ladder == "my-gusts" for s in lad.scenarios)
    # Without a name the ladder takes the scenario's; a plant field needs no [plant].
    text = SHORT.replace('name = "my-gusts"\n', "").replace(
        'field = "wind.gust[0].amplitude"', 'field = "plant.mass"'
    )
    lad = load_ladder(write_toml(text.replace("[2.0, 6.0, 40.0]", "[5.0, 6.0]")))
    assert lad.name == "short" and [s.plant.mass for s in lad.scenarios] == [5.0, 6.0]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (('field = "wind.gust[0].amplitude"', 'field = "plant.bogus"'),
         "field 'ladder.field': 'plant.bogus' is not a field of the scenario"),
        (('field = "wind.gust[0].amplitude"', 'field = "wind.gust[3].amplitude"'),
         r"field 'ladder.field': 'wind.gust\[3\].amplitude' does not exist in the scenario "
         r"\(wind.gust has 1 entry\)"),
        (('field = "wind.gust[0].amplitude"', 'field = "wind..base"'),
         "field 'ladder.field': expected a dotted path"),
        (("[2.0, 6.0, 40.0]", "[2.0, 6.0, 4.0]"),
         "field 'ladder.levels': must be strictly monotone"),
        (("[2.0, 6.0, 40.0]", "[2.0, 2.0]"), "field 'ladder.levels': must be strictly monotone"),
        (("[2.0, 6.0, 40.0]", "[2.0, nan]"), r"field 'ladder.levels\[1\]': must be finite"),
        (("[2.0, 6.0, 40.0]", "[2.0, inf]"), r"field 'ladder.levels\[1\]': must be finite"),
        (("[2.0, 6.0, 40.0]", '[2.0, "6"]'), r"field 'ladder.levels\[1\]': expected a number"),
        (("[2.0, 6.0, 40.0]", "[2.0]"), "field 'ladder.levels': expected an array of at least two"),
        (("amplitude\"\nlevels = [2.0, 6.0, 40.0]", "period\"\nlevels = [1.0, -1.0]"),
         r"field 'ladder.levels\[1\]' \(wind.gust\[0\].period = -1\): field 'wind.gust\[0\]"),
        (('name = "my-gusts"', 'name = "my-gusts"\nsteps = 3'),
         "field 'ladder.steps': unknown field"),
        (('name = "my-gusts"', 'name = "a@b"'), "field 'ladder.name': 'a@b' must not hold '@'"),
        (('name = "my-gusts"', 'name = "../x"'), r"field 'ladder.name': '../x' holds '/'"),
        (('name = "my-gusts"', 'name = "gust"'), "field 'ladder.name': 'gust' is a built-in"),
        (('field = "wind.gust[0].amplitude"', 'field = "foo.bar"'),
         "field 'ladder.field': 'foo.bar' is not a field of the scenario"),
        (("levels = [2.0, 6.0, 40.0]", 'levels = [2.0, 6.0, 40.0]\nfollow = {"plant.bogus" = 1.0}'),
         "field 'ladder.follow.plant.bogus': 'plant.bogus' is not a field of the scenario"),
        (('field = "wind.gust[0].amplitude"', 'field = "plant.substeps"'),
         r"field 'ladder.levels\[0\]' \(plant.substeps = 2\): field 'plant.substeps': expected an "
         "integer"),
        (('field = "wind.gust[0].amplitude"', 'field = "name"'), "'name' is not a physical field"),
    ],
)  # fmt: skip
def test_bad_ladder_files_name_the_file_and_the_field(write_toml, change, message):
    path = write_toml(SHORT.replace(*change))
    assert SHORT.replace(*change) != SHORT
    with pytest.raises(ScenarioError, match=message) as info:
        load_ladder(path)
    assert str(info.value).startswith(str(path))
    assert "\n" not in str(info.value)


def test_a_scenario_error_in_the_base_names_its_own_field(write_toml):
    path = write_toml(SHORT.replace("duration = 3.0", "duration = -3.0"))
    with pytest.raises(ScenarioError, match=r"field 'duration': must be a positive number"):
        load_ladder(path)


def test_an_integer_field_takes_integer_levels(write_toml):
    text = SHORT.replace('field = "wind.gust[0].amplitude"', 'field = "sensor.delay_steps"')
    lad = load_ladder(write_toml(text.replace("[2.0, 6.0, 40.0]", "[0, 2, 15]")))
    assert [s.sensor.delay_steps for s in lad.scenarios] == [0, 2, 15]
    with pytest.raises(ScenarioError, match=r"delay_steps': must be an integer number of control"):
        load_ladder(write_toml(text.replace("[2.0, 6.0, 40.0]", "[0, 16]")))
    with pytest.raises(ScenarioError, match=r"delay_steps': expected an integer"):
        load_ladder(write_toml(text.replace("[2.0, 6.0, 40.0]", "[0, 1.5]")))


def test_the_committed_leaderboard_holds_the_six_ladders_with_the_audits_limits():
    """The stress section of ``leaderboard/leaderboard.json``: the six test ladders, each
    level audited as a fresh audit finds it, and the feasibility limit the highest level
    whose every seed keeps a margin ≥ 0."""
    import json

    from clitools import ROOT

    doc = json.loads((ROOT / "leaderboard" / "leaderboard.json").read_text())
    assert sorted(doc["ladders"]) == TEST_LADDERS
    seeds = doc["meta"]["seeds"]
    for name, entry in doc["ladders"].items():
        lad = get_ladder(name)
        assert entry["scenarios"] == lad.names and entry["levels"] == list(lad.levels)
        audits = [audit_scenario(s, seeds) for s in lad.scenarios]
        margins = [doc["scenarios"][n]["audit"]["min_margin_n"] for n in lad.names]
        assert margins == pytest.approx([a.min_margin_n for a in audits], rel=1e-9)
        feasible = [
            i for i, a in enumerate(audits) if all(np.all(s.margin_n >= 0) for s in a.per_seed)
        ]
        expected = lad.levels[feasible[-1]] if feasible else None
        assert entry["feasibility_limit"] == expected, name
        for policy in doc["policies"].values():
            curve = policy["tracks"]["stress"]["ladders"][name]
            assert len(curve["rmse_m"]) == len(curve["failure_rate"]) == len(lad.levels)
