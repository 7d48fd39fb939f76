"""The compiled physics of the cable robot, and nothing else.

Parameter rows (:mod:`~cable_env.sim.layout`, :mod:`~cable_env.sim.params`), the plant's
dynamics, the wind and turbulence samples, the reference trajectories, tension
allocation, the wrench capacity margin and the step kernel. The task (observation,
reward, termination), the scenarios and the environments sit one layer up in
:mod:`cable_env`; nothing here imports them.

Importing this package first keys numba's on-disk cache to a digest of this folder
(:mod:`~cable_env.sim.kernel_cache`), before any compiled module loads.
"""

from cable_env.sim import kernel_cache

kernel_cache.install()
