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
