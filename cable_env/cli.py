"""Kept importable: this module lives in :mod:`cable_env.bench.cli`.

``import cable_env.cli`` returns that very module object, so its names, private ones
included, and any monkeypatching act on one module.
"""

import sys

from cable_env.bench import cli as _module

sys.modules[__name__] = _module
