"""Classical controllers for the cable robot as deterministic batched policies.

    from baselines import make_policy
    policy = make_policy("msmc", env)          # env in tension mode
    action = policy.predict(obs, deterministic=True)

Policies: ``msmc`` (the paper's method), ``msmc-nodob``, ``smc`` (paper eq. 18),
``smc-dob``, ``pd``, ``pid``, ``ctc`` and the privileged ``oracle``.
"""

from pathlib import Path

from cable_env.sim import kernel_cache

# The MPC's compiled kernels (mpc, riccati, condensing, estimator) call the physics'
# allocation and each other across files: their on-disk cache is keyed to this folder
# and the physics, so an edit to any of them recompiles instead of loading stale code.
kernel_cache.register(Path(__file__).resolve().parent)

from baselines.controllers import CTC, MSMC, PD, PID, SMC  # noqa: E402
from baselines.observer import DisturbanceObserver  # noqa: E402
from baselines.policy import ForceController, Policy  # noqa: E402
from baselines.registry import POLICIES, PRESETS, make_policy, policy_names, tuned_gains  # noqa: E402

__all__ = [
    "CTC",
    "MSMC",
    "PD",
    "PID",
    "POLICIES",
    "PRESETS",
    "SMC",
    "DisturbanceObserver",
    "ForceController",
    "Policy",
    "make_policy",
    "policy_names",
    "tuned_gains",
]
