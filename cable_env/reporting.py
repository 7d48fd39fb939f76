"""Kept importable: this module lives in :mod:`cable_env.bench.reporting`.

``import cable_env.reporting`` returns that very module object, so its names, private ones
included, and any monkeypatching act on one module.
"""

import sys

from cable_env.bench import reporting as _module

sys.modules[__name__] = _module
