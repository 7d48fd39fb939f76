"""Classical controllers for the cable robot as deterministic batched policies.

    from baselines import make_policy
    policy = make_policy("msmc", env)          # env in tension mode
    action = policy.predict(obs, deterministic=True)

Policies: ``msmc`` (the paper's method), ``msmc-nodob``, ``smc`` (paper eq. 18),
``smc-dob``, ``pd``, ``pid``, ``ctc`` and the privileged ``oracle``.
"""

from baselines.controllers import CTC, MSMC, PD, PID, SMC
from baselines.observer import DisturbanceObserver
from baselines.policy import ForceController, Policy
from baselines.registry import POLICIES, PRESETS, make_policy, policy_names, tuned_gains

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
