"""A scenario's identity hash: the physics decides it, names and descriptions do not."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import pytest

import cable_env
from cable_env.identity import canonical_form, is_current_hash, scenario_hash
from cable_env.scenarios import get_scenario, load_scenario
from cable_env.sim.wind import Gust

BUILTIN = Path(cable_env.__file__).resolve().parent / "scenario_files"


def test_a_builtin_and_a_copy_of_its_file_elsewhere_with_another_description_hash_alike(
    tmp_path,
):
    builtin = get_scenario("crosswind")
    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
        shutil.copy(BUILTIN / "crosswind.toml", tmp_path / folder / "crosswind.toml")
    text = (tmp_path / "b" / "crosswind.toml").read_text(encoding="utf-8")
    assert "description" in text
    edited = "\n".join(
        'description = "another text"' if line.startswith("description") else line
        for line in text.splitlines()
    )
    (tmp_path / "b" / "crosswind.toml").write_text(edited + "\n", encoding="utf-8")
    a = load_scenario(tmp_path / "a" / "crosswind.toml")
    b = load_scenario(tmp_path / "b" / "crosswind.toml")
    assert a.source != builtin.source != b.source
    assert b.description == "another text" != builtin.description
    assert scenario_hash(a) == scenario_hash(b) == scenario_hash(builtin)


def test_name_split_and_description_are_not_physics_but_every_physical_field_is():
    base = get_scenario("paper")
    same = dataclasses.replace(base, name="renamed", split="train", description="x")
    assert scenario_hash(same) == scenario_hash(base)
    changed = [
        dataclasses.replace(base, duration=base.duration + 1.0),
        dataclasses.replace(base, initial_offset=(0.0, 0.0, 0.01)),
        dataclasses.replace(base, plant=dataclasses.replace(base.plant, mass=5.5)),
        dataclasses.replace(base, nominal=dataclasses.replace(base.nominal, mass=5.5)),
        dataclasses.replace(base, sensor=dataclasses.replace(base.sensor, position_std=1e-3)),
        dataclasses.replace(
            base,
            wind=dataclasses.replace(
                base.wind, gusts=(Gust(start=2.0, period=1.0, amplitude=3.0),)
            ),
        ),
        dataclasses.replace(base, wind=dataclasses.replace(base.wind, base=base.wind.base + 1e-9)),
    ]
    hashes = {scenario_hash(s) for s in changed} | {scenario_hash(base)}
    assert len(hashes) == len(changed) + 1


def test_the_hash_is_versioned_and_an_old_style_hash_is_told_apart():
    h = scenario_hash(get_scenario("paper"))
    assert is_current_hash(h)
    assert h.startswith("v2-") and len(h) == 19
    assert not is_current_hash("f5c5a1b2c3d4e5f6")  # the 16-digit hashes of earlier files
    assert not is_current_hash(None)
    assert '"identity_version":2' in canonical_form(get_scenario("paper"))


def test_an_unused_optional_component_is_left_out_so_a_new_one_keeps_old_hashes():
    # paper has gusts, a ramp and the random term, but no turbulence and no extreme gust.
    paper = get_scenario("paper")
    assert paper.wind.eog is None and paper.wind.turbulence is None
    form = canonical_form(paper)
    assert '"eog"' not in form and '"turbulence"' not in form
    assert '"ramp"' in form and '"gusts"' in form
    calm = get_scenario("calm")
    assert calm.wind.gusts == () and '"gusts"' not in canonical_form(calm)


def test_generators_hash_by_their_ranges():
    gen = get_scenario("random-gusts")
    assert scenario_hash(dataclasses.replace(gen, description="other")) == scenario_hash(gen)
    assert scenario_hash(dataclasses.replace(gen, max_gusts=2)) != scenario_hash(gen)


def test_what_cannot_be_serialised_is_refused():
    @dataclasses.dataclass
    class Odd:
        value: object

    with pytest.raises(TypeError, match="cannot serialise"):
        canonical_form(Odd(object()))
