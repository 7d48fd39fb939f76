"""Running the project's command lines from tests: as subprocesses, or in this process."""

from __future__ import annotations

import importlib.util
import os
import stat
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EVALUATE = ROOT / "evaluate.py"
LQR_FILE = ROOT / "examples" / "lqr_controller.py"

# A user's module: the built-in msmc behind a factory, and controllers that break the
# protocol in one way each.
USER_MODULE = '''
import numpy as np
from baselines import make_policy

NOT_CALLABLE = 3.0

def make(params, dt):
    return make_policy("msmc", params=params, dt=dt)

class NoPredict:
    def __init__(self, params, dt):
        pass
    def reset(self, num_envs=None):
        pass

class _Fixed:
    privileged = False
    def __init__(self, params, dt, value, width=4):
        self.value, self.width = value, width
    def reset(self, num_envs=None):
        pass
    def predict(self, obs, deterministic=True, episode_start=None, info=None):
        return np.full((*np.shape(obs)[:-1], self.width), self.value)

def wrong_shape(params, dt):
    return _Fixed(params, dt, 0.0, width=3)

def nan_action(params, dt):
    return _Fixed(params, dt, float("nan"))

def raises(params, dt):
    raise RuntimeError("gains not set")

class SB3Style(_Fixed):
    """Returns SB3's (action, state) pair."""
    def __init__(self, params, dt):
        super().__init__(params, dt, 0.5)
    def predict(self, obs, deterministic=True, episode_start=None, info=None):
        return super().predict(obs), None

class Recorder:
    """Remembers what the evaluator handed it."""
    privileged = False
    seen = []
    def __init__(self, params, dt, **kwargs):
        self.kwargs = kwargs
        self.name = "recorder"
    def reset(self, num_envs=None):
        pass
    def predict(self, obs, deterministic=True, episode_start=None, info=None):
        type(self).seen.append((self.kwargs, info))
        return np.zeros((len(obs), 4))

class PrivilegedRecorder(Recorder):
    privileged = True
    seen = []

class NameRaises(_Fixed):
    def __init__(self, params, dt):
        super().__init__(params, dt, 0.0)
    @property
    def name(self):
        raise RuntimeError("no name today")

class PrepareRaises(_Fixed):
    privileged = True
    def __init__(self, params, dt, true_params):
        super().__init__(params, dt, 0.0)
    def prepare(self, scenario, seeds, plants=None):
        raise KeyError("wind preview")

class _RaisesAt(_Fixed):
    """Predicts 0 until its ``at``-th call, then raises what ``fail`` makes."""
    at = 1
    def __init__(self, params, dt):
        super().__init__(params, dt, 0.0)
        self.calls = 0
    def predict(self, obs, deterministic=True, episode_start=None, info=None):
        self.calls += 1
        if self.calls >= self.at:
            self.fail()
        return super().predict(obs)

class GroupRaises(_RaisesAt):
    def fail(self):
        raise BaseExceptionGroup("several", [GeneratorExit(), ValueError("bad gain")])

class GeneratorExitRaises(_RaisesAt):
    def fail(self):
        raise GeneratorExit

class MemoryErrorRaises(_RaisesAt):
    def fail(self):
        raise MemoryError

class ExitsAt50(_RaisesAt):
    at = 50
    def __init__(self, params, dt):
        super().__init__(params, dt)
        self.inner = make_policy("msmc", params=params, dt=dt)  # alive until step 50
    def reset(self, num_envs=None):
        self.inner.reset(num_envs)
    def predict(self, obs, deterministic=True, episode_start=None, info=None):
        super().predict(obs)
        return self.inner.predict(obs, episode_start=episode_start)
    def fail(self):
        import sys
        sys.exit(0)

def none_actions(params, dt):
    return _Fixed(params, dt, None)

def complex_actions(params, dt):
    return _Fixed(params, dt, 0.5 + 1j)

def huge_actions(params, dt):
    return _Fixed(params, dt, 1e300)

def calls_the_registry(params, dt):
    return make_policy("no-such-policy", params=params, dt=dt)
'''


def run(script: Path, *args: str, cwd: Path, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(script), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def one_error_line(res: subprocess.CompletedProcess) -> str:
    assert res.returncode == 2, res.stdout + res.stderr
    assert "Traceback" not in res.stderr
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("error: ")
    return lines[0]


def load_example():
    spec = importlib.util.spec_from_file_location("lqr_controller_example", LQR_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def evaluate_in_process(capsys, *argv: str) -> tuple[int, str, str]:
    """``evaluate.py`` in this process (no interpreter start): status, stdout, stderr."""
    spec = importlib.util.spec_from_file_location("evaluate_cli", EVALUATE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    capsys.readouterr()
    status = module.main(list(argv))
    out = capsys.readouterr()
    return status, out.out, out.err


def file_mode(path: Path) -> int:
    """The permission bits of ``path`` (through symlinks)."""
    return stat.S_IMODE(os.stat(path).st_mode)
