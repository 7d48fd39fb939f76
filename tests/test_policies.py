"""The policy registry: entry points of the ``cable_env.policies`` group, built-ins and
a package from outside the tree, and the checks of ``make_policy``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from cable_env.bench import policies
from cable_env.bench.policies import GROUP, make_policy

ROOT = Path(__file__).resolve().parent.parent
EVALUATE = ROOT / "evaluate.py"

# A user's package: a controller class of the policy protocol (the built-in msmc inside,
# so its scores are known) and the provider its entry point names.
EXTERNAL_MODULE = '''
from baselines import make_policy


class WrappedMSMC:
    """msmc behind a user's class."""

    def __init__(self, params, dt):
        self.inner = make_policy("msmc", params=params, dt=dt)

    def reset(self, num_envs=None):
        self.inner.reset(num_envs)

    def predict(self, obs, deterministic=True, episode_start=None, info=None):
        return self.inner.predict(obs, deterministic, episode_start, info)


def registered_policies():
    return {"wrapped-msmc": WrappedMSMC}
'''
SHORT = 'name = "short"\nduration = 1.0\n[wind]\nbase = 3.0\n'


@pytest.fixture
def fresh_registry():
    """The registry read again from the entry points now on the path, and after the test."""
    policies.registered.cache_clear()
    yield policies.registered
    policies.registered.cache_clear()


def test_the_builtins_are_registered_in_their_order_with_their_flags():
    from baselines.registry import PAPER_GAINS, POLICIES
    from cable_env.sim.params import PlantParams

    learned = ["residual", "residual-mpc", "ppo", "sac", "td3"]  # residuals, then from scratch
    assert policies.policy_names() == [*POLICIES, *learned]
    assert policies.learned_names() == learned
    assert policies.preset_names("paper") == list(PAPER_GAINS)
    plant = PlantParams()
    for name, (law, disturbance, _) in POLICIES.items():
        policy = make_policy(name, plant, plant.dt, true_params=plant)
        assert type(policy) is law and policy.name == name
        assert policy.privileged is (disturbance == "true")


def test_make_policy_refuses_what_does_not_go_together():
    from cable_env.sim.params import PlantParams

    plant = PlantParams()
    with pytest.raises(ValueError, match=r"unknown policy 'nosuch'; available: msmc, "):
        make_policy("nosuch", plant, plant.dt)
    learned = r"\(residual, residual-mpc, ppo, sac, td3\)"
    with pytest.raises(ValueError, match=rf"--model is for learned policies {learned}, not 'pid'"):
        make_policy("pid", plant, plant.dt, model="m.zip")
    with pytest.raises(ValueError, match="policy 'residual' needs --model PATH"):
        make_policy("residual", plant, plant.dt)
    with pytest.raises(ValueError, match=r"model file not found: absent\.zip"):
        make_policy("residual", plant, plant.dt, model="absent.zip")


def _install(tmp_path, monkeypatch, dist_info, name: str, module: str, entries: dict) -> None:
    (tmp_path / f"{module}.py").write_text(EXTERNAL_MODULE, encoding="utf-8")
    monkeypatch.delitem(sys.modules, module, raising=False)
    dist_info(tmp_path, name, {GROUP: entries})
    monkeypatch.syspath_prepend(str(tmp_path))


def test_a_package_s_entry_point_adds_its_policies(
    tmp_path, monkeypatch, dist_info, fresh_registry
):
    _install(tmp_path, monkeypatch, dist_info, "my-ctl", "my_ctl",
             {"mine": "my_ctl:registered_policies"})  # fmt: skip
    names = policies.policy_names()
    assert "wrapped-msmc" in names and "msmc" in names
    spec = fresh_registry()["wrapped-msmc"]
    assert spec.description == "msmc behind a user's class."
    assert not spec.needs_model and spec.presets == ("tuned",)
    from cable_env.sim.params import PlantParams

    plant = PlantParams()
    policy = make_policy("wrapped-msmc", plant, plant.dt)
    assert isinstance(policy, policies.UserPolicy)  # checked like a --policy module:attr
    assert policy.name == "wrapped-msmc" and policy.privileged is False
    assert policy.provenance["spec"] == "my_ctl:WrappedMSMC"
    assert Path(policy.provenance["file"]) == (tmp_path / "my_ctl.py").resolve()


def test_one_name_from_two_providers_is_refused(tmp_path, monkeypatch, dist_info, fresh_registry):
    provider = "my_ctl:registered_policies"
    _install(
        tmp_path, monkeypatch, dist_info, "my-ctl", "my_ctl", {"one": provider, "two": provider}
    )
    with pytest.raises(
        ValueError, match="policy 'wrapped-msmc' is registered by entry point 'one'"
    ):
        fresh_registry()


@pytest.mark.parametrize(
    ("provider", "needle"),
    [
        ("lambda: [1, 2]", "returned a list, not a mapping of policy names"),
        ("lambda: {'a:b': object}", "'a:b' is not a policy name"),
        ("lambda: {'three': 3.0}", "policy 'three' is a float, not a PolicySpec"),
        ("None", "loading it raised TypeError"),
    ],
)
def test_a_bad_provider_is_one_message_naming_its_entry_point(
    tmp_path, monkeypatch, dist_info, fresh_registry, provider, needle
):
    (tmp_path / "bad_ctl.py").write_text(f"provider = {provider}\n", encoding="utf-8")
    dist_info(tmp_path, "bad-ctl", {GROUP: {"bad": "bad_ctl:provider"}})
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "bad_ctl", raising=False)  # the previous case's
    with pytest.raises(ValueError, match="entry point 'bad' \\(bad_ctl:provider\\)") as exc:
        fresh_registry()
    assert needle in str(exc.value)


def test_no_entry_point_at_all_says_to_install_the_project(monkeypatch, fresh_registry):
    monkeypatch.setattr(policies.metadata, "entry_points", lambda group: [])
    with pytest.raises(ValueError, match=r"group 'cable_env.policies' is empty.*pip install -e"):
        fresh_registry()


@pytest.mark.slow
def test_an_installed_package_is_on_the_leaderboard_scored_like_msmc(tmp_path, dist_info):
    """A package outside the tree, known only by its entry point, in a fresh process."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "outside_ctl.py").write_text(EXTERNAL_MODULE, encoding="utf-8")
    dist_info(site, "outside-ctl", {GROUP: {"outside": "outside_ctl:registered_policies"}})
    (tmp_path / "short.toml").write_text(SHORT, encoding="utf-8")
    path = [str(site), *filter(None, [os.environ.get("PYTHONPATH")])]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(path)}
    code = "from cable_env.bench import policies; print(policies.policy_names())"
    listed = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert listed.returncode == 0, listed.stderr
    assert "'wrapped-msmc'" in listed.stdout and "'msmc'" in listed.stdout
    res = subprocess.run(
        [sys.executable, str(EVALUATE), "--leaderboard", "--policies", "wrapped-msmc",
         "--scenario-file", "short.toml", "--seeds", "0", "--out", "lb"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    doc = json.loads((tmp_path / "lb" / "leaderboard.json").read_text())
    assert list(doc["policies"]) == ["wrapped-msmc", "msmc", "smc"]  # references added
    mine, msmc = doc["policies"]["wrapped-msmc"], doc["policies"]["msmc"]
    assert mine["privileged"] is False
    assert mine["provenance"]["spec"] == "outside_ctl:WrappedMSMC"
    assert mine["per_scenario"] == msmc["per_scenario"]  # the same law, the same numbers
    assert "wrapped-msmc" in (tmp_path / "lb" / "leaderboard.md").read_text()
