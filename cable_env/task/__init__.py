"""The task on top of the physics: what a policy observes, its reward, when episodes end.

Compiled where the step needs it (:mod:`~cable_env.task.step` composes the physics
kernel with :mod:`~cable_env.task.observation` and :mod:`~cable_env.task.reward`).
numba's cache for these modules is keyed to the physics folder and to this one
(:mod:`cable_env.sim.kernel_cache`).
"""
