"""What evaluate.py --policy and the leaderboard share: one policy on every scenario."""

from __future__ import annotations

import pytest

from cable_env.bench import running
from cable_env.scenarios import get_scenario


def test_a_failing_scenario_is_named(monkeypatch):
    def exploding(policy, specs, seeds, **kwargs):
        raise ValueError("metric rmse_m is not finite")

    monkeypatch.setattr(running, "evaluate", exploding)
    with pytest.raises(ValueError, match=r"^scenario 'eog' \(msmc\): metric rmse_m is not finite$"):
        running.evaluate_policy(
            "msmc", [get_scenario("eog")], [0], lambda *a, **k: object(), None, "tuned"
        )


def test_parts_computed_elsewhere_combine_as_the_policy_s_own_run(monkeypatch):
    import dataclasses

    from cable_env.bench.evaluation import evaluate
    from cable_env.bench.policies import make_policy

    specs = [dataclasses.replace(get_scenario(n), duration=0.5) for n in ("paper", "eog")]
    here = running.evaluate_policy("pid", specs, [0, 1], make_policy, None, "tuned")
    parts = {
        spec.name: evaluate(
            make_policy("pid", spec.nominal, spec.plant.dt), [spec], [0, 1]
        ).scenarios[0]
        for spec in specs
    }

    def no_rollout(*args, **kwargs):
        raise AssertionError("a scenario with a part must not run again")

    monkeypatch.setattr(running, "evaluate", no_rollout)
    combined = running.evaluate_policy(
        "pid", specs, [0, 1], make_policy, None, "tuned", parts=parts
    )
    assert combined == here
    assert combined.episodes == 4 and combined.privileged is False


def test_a_failed_episode_counts_as_the_failure_bound():
    from cable_env.task.reward import TaskParams

    # The objective of tuning and of training's validation charges a failure the error
    # at which the env ends the episode: 2 m by default.
    assert running.FAILED_RMSE == TaskParams().max_error == 2.0


def test_a_broken_first_action_is_refused_before_the_run():
    import numpy as np

    class ThreeCables:
        privileged = False

        def reset(self, num_envs=None):
            pass

        def predict(self, obs, deterministic=True, episode_start=None, info=None):
            return np.zeros((len(obs), 3))

    with pytest.raises(ValueError, match="first action is not 4 finite tensions"):
        running.probe_policy(lambda *a, **k: ThreeCables(), "three", get_scenario("paper"), 0)
