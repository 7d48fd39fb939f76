"""Users' own controllers (:mod:`cable_env.bench.policies`): loaded from a module or a file,
probed before the work, scored exactly like the built-ins.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from clitools import (
    EVALUATE,
    ROOT,
    USER_MODULE,
    evaluate_in_process,
    load_example,
    one_error_line,
    run,
)
from hypothesis import given, settings
from hypothesis import strategies as st


def test_importing_the_packages_imports_no_heavy_extra():
    code = (
        "import sys, cable_env, baselines, agents, agents.registry, agents.sweep;"
        "from cable_env.bench import policies; policies.registered();"
        "print(sorted(m for m in ('ray', 'optuna', 'rl_zoo3') if m in sys.modules))"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"


@settings(max_examples=30, deadline=None)
@given(
    mass=st.floats(0.5, 50.0),
    e_max=st.floats(1e-3, 1.0),
    v_max=st.floats(1e-3, 1.0),
    u_max=st.floats(0.1, 100.0),
)
def test_example_lqr_gains_match_the_double_integrator_closed_form(mass, e_max, v_max, u_max):
    # For m ë = −v and cost ∫ q1 e² + q2 ė² + r v²: K_p = √(q1/r), K_d = √(q2/r + 2 m K_p).
    kp, kd = load_example().lqr_gains(mass, e_max, v_max, u_max)
    q1, q2, r = 1 / e_max**2, 1 / v_max**2, 1 / u_max**2
    assert kp == pytest.approx(np.sqrt(q1 / r), rel=1e-6)
    assert kd == pytest.approx(np.sqrt(q2 / r + 2 * mass * np.sqrt(q1 / r)), rel=1e-6)


def test_user_policy_is_scored_exactly_like_the_builtin(tmp_path):
    (tmp_path / "mine.py").write_text(USER_MODULE)
    common = ("--scenario", "paper", "--seeds", "0", "1")
    user = run(EVALUATE, "--policy", "mine:make", *common, "--json", "u.json", cwd=tmp_path)
    assert user.returncode == 0, user.stderr
    builtin = run(EVALUATE, "--policy", "msmc", *common, "--json", "b.json", cwd=tmp_path)
    assert builtin.returncode == 0, builtin.stderr
    u = json.loads((tmp_path / "u.json").read_text())
    b = json.loads((tmp_path / "b.json").read_text())
    assert u["scenarios"] == b["scenarios"]
    assert u["overall"] == b["overall"]
    assert u["policy"] == "mine:make" and u["privileged"] is False
    prov = u["provenance"]
    assert prov["module"] == "mine" and prov["attribute"] == "make"
    assert Path(prov["file"]) == (tmp_path / "mine.py").resolve()
    assert prov["sha256"] == hashlib.sha256((tmp_path / "mine.py").read_bytes()).hexdigest()
    assert prov["git_sha"] is None  # a temp folder is no repository


@pytest.mark.parametrize(
    ("attr", "needle"),
    [
        ("absent", "has no 'absent'"),
        ("NOT_CALLABLE", "not a class or factory"),
        ("NoPredict", "no predict() method"),
        ("wrong_shape", "shape (1, 3)"),
        ("nan_action", "non-finite actions"),
        ("raises", "RuntimeError: gains not set (mine.py:"),
    ],
)
def test_a_broken_user_policy_is_one_error_line_before_the_work(tmp_path, capsys, attr, needle):
    (tmp_path / "mine.py").write_text(USER_MODULE)
    out = tmp_path / "out.json"
    status, stdout, stderr = evaluate_in_process(
        capsys, "--policy", f"{tmp_path / 'mine.py'}:{attr}", "--json", str(out)
    )
    assert status == 2
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), stderr
    assert needle in lines[0] and f"mine.py:{attr}" in lines[0]
    assert stdout == "" and not out.exists()  # nothing ran: the probe failed first


def test_an_unimportable_user_module_is_one_error_line(tmp_path):
    assert "no module named 'nosuch'" in one_error_line(
        run(EVALUATE, "--policy", "nosuch.module:make", cwd=tmp_path)
    )
    assert "no such file" in one_error_line(
        run(EVALUATE, "--policy", "absent.py:make", cwd=tmp_path)
    )


def test_only_a_privileged_user_policy_gets_the_true_plant_and_info(tmp_path):
    from cable_env.bench.evaluation import rollout
    from cable_env.bench.policies import make_policy
    from cable_env.scenarios import get_scenario

    path = tmp_path / "recorders.py"
    path.write_text(USER_MODULE)
    spec = get_scenario("mass-mismatch")  # true plant differs from the nominal one
    assert spec.plant != spec.nominal
    seen = {}
    for attr in ("Recorder", "PrivilegedRecorder"):
        policy = make_policy(f"{path}:{attr}", spec.nominal, spec.plant.dt, true_params=spec.plant)
        rollout(policy, spec, [0])
        seen[attr] = (policy.privileged, type(policy.inner).seen)
    privileged, calls = seen["PrivilegedRecorder"]
    assert privileged and calls[0][0] == {"true_params": spec.plant}
    assert all(info is not None and "wind_force" in info for _, info in calls)
    privileged, calls = seen["Recorder"]
    assert not privileged and calls[0][0] == {}
    assert all(info is None for _, info in calls)


def test_sb3_style_returns_and_checked_names(tmp_path):
    from cable_env.bench.policies import load_user_factory, make_policy, policy_names
    from cable_env.scenarios import get_scenario

    path = tmp_path / "sb3style.py"
    path.write_text(USER_MODULE)
    spec = get_scenario("paper")
    policy = make_policy(f"{path}:SB3Style", spec.nominal, spec.plant.dt)
    action = policy.predict(np.zeros((3, 22), dtype=np.float32))
    assert action.shape == (3, 4) and action.dtype == np.float32 and np.all(action == 0.5)
    single = policy.predict(np.zeros(22, dtype=np.float32))
    assert single.shape == (4,)  # one observation, one action, as for the built-ins
    assert load_user_factory(f"{path}:SB3Style").__name__ == "SB3Style"
    assert f"{path}:SB3Style" not in policy_names()  # named on the command line, not registered
    with pytest.raises(ValueError, match="has no 'Absent'"):
        load_user_factory(f"{path}:Absent")


# ------------------------------------------------- whatever a user's code does: one line
SHORT_SCENARIO = 'name = "short"\nduration = 1.0\n[wind]\nbase = 3.0\n'


@pytest.mark.parametrize(
    ("attr", "needle"),
    [
        ("NameRaises", "reading its name failed: RuntimeError: no name today (mine.py:"),
        ("PrepareRaises", "prepare() failed: KeyError: 'wind preview' (mine.py:"),
        ("GroupRaises", "predict() failed: BaseExceptionGroup of 2, first GeneratorExit"),
        ("GeneratorExitRaises", "predict() failed: GeneratorExit (mine.py:"),
        ("MemoryErrorRaises", "predict() failed: MemoryError: out of memory (mine.py:"),
        # sys.exit() at step 50 is not a clean end of the run (it used to exit 0, silently)
        ("ExitsAt50", "predict() failed: it called sys.exit(0) (mine.py:"),
        ("none_actions", "holds Python objects (NoneType)"),
        ("complex_actions", "holds complex numbers (complex128)"),
        # the user's line that called the registry, not the registry's own file
        ("calls_the_registry", "unknown policy 'no-such-policy'"),
    ],
)
def test_whatever_a_user_policy_raises_is_one_error_line(tmp_path, capsys, attr, needle):
    (tmp_path / "mine.py").write_text(USER_MODULE)
    (tmp_path / "short.toml").write_text(SHORT_SCENARIO)
    out = tmp_path / "out.json"
    status, _, stderr = evaluate_in_process(
        capsys, "--policy", f"{tmp_path / 'mine.py'}:{attr}", "--scenario-file",
        str(tmp_path / "short.toml"), "--seeds", "0", "--json", str(out),
    )  # fmt: skip
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert status == 2 and len(lines) == 1 and lines[0].startswith("error: "), stderr
    assert needle in lines[0], lines[0]
    assert "registry.py" not in lines[0] and "<frozen" not in lines[0]
    if attr == "calls_the_registry":
        assert "(mine.py:" in lines[0]
    assert not out.exists()


def test_a_syntax_error_names_the_users_file_and_line(tmp_path):
    (tmp_path / "broken.py").write_text("import numpy\n\ndef make(params, dt:\n    pass\n")
    line = one_error_line(run(EVALUATE, "--policy", "broken.py:make", cwd=tmp_path))
    assert "SyntaxError" in line and "(broken.py:3)" in line, line
    assert "<frozen" not in line and "importlib" not in line


def test_a_policy_file_imports_the_modules_beside_it(tmp_path, capsys):
    folder = tmp_path / "elsewhere"
    folder.mkdir()
    (folder / "gains_table.py").write_text("VALUE = 0.25\n")
    (folder / "pol.py").write_text(
        "import numpy as np\nfrom gains_table import VALUE\n\n"
        "class Pol:\n"
        "    def __init__(self, params, dt):\n        pass\n"
        "    def reset(self, num_envs=None):\n        pass\n"
        "    def predict(self, obs, deterministic=True, episode_start=None, info=None):\n"
        "        return np.full((*np.shape(obs)[:-1], 4), VALUE)\n"
    )
    (tmp_path / "short.toml").write_text(SHORT_SCENARIO)
    status, _, err = evaluate_in_process(
        capsys, "--policy", f"{folder / 'pol.py'}:Pol", "--scenario-file",
        str(tmp_path / "short.toml"), "--seeds", "0", "--json", str(tmp_path / "r.json"),
    )  # fmt: skip
    assert status == 0, err
    doc = json.loads((tmp_path / "r.json").read_text())
    # Its name in results holds no path: the file's name and the attribute.
    assert doc["policy"] == "pol.py:Pol"
    assert Path(doc["provenance"]["file"]) == (folder / "pol.py").resolve()


def test_huge_finite_actions_are_clipped_and_odd_ones_refused_in_one_line(tmp_path):
    from cable_env.bench.policies import make_policy
    from cable_env.scenarios import get_scenario

    path = tmp_path / "actions.py"
    path.write_text(USER_MODULE)
    spec = get_scenario("paper")
    obs = np.zeros((2, 22), dtype=np.float32)
    huge = make_policy(f"{path}:huge_actions", spec.nominal, spec.plant.dt).predict(obs)
    # 1e300 overflowed the float32 cast to inf and was refused as non-finite; now it is
    # kept finite and beyond 1, so the env clips it (and counts it as clipped).
    assert huge.dtype == np.float32 and np.isfinite(huge).all() and (huge > 1).all()
    for attr, needle in (("none_actions", "NoneType"), ("complex_actions", "complex")):
        policy = make_policy(f"{path}:{attr}", spec.nominal, spec.plant.dt)
        with pytest.raises(ValueError, match=needle) as info:
            policy.predict(obs)
        assert "non-finite" not in str(info.value) and "\n" not in str(info.value)


def test_policy_names_hold_no_path():
    from cable_env.bench.policies import policy_name

    assert policy_name("msmc") == "msmc"
    assert policy_name("mypkg.controllers:make_controller") == "mypkg.controllers:make_controller"
    assert policy_name("some/where/mine.py:make") == "mine.py:make"
    assert policy_name("/abs/ctrl.py:Outer.inner") == "ctrl.py:Outer.inner"
    for bad in ("my file.py:make", "mine.py:ma|ke", "x:" + "a" * 200):
        with pytest.raises(ValueError, match="policy name"):
            policy_name(bad)
