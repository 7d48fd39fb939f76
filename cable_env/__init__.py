"""Four-cable suspended robot in wind: physics, wind field, scenarios and Gymnasium envs.

``import cable_env`` registers ``CableRobot-v0`` and ``CableRobotResidual-v0`` (MSMC
inside, the action a force residual: :mod:`agents.residual_env`), each a single env with
a native ``vector_entry_point``::

    import gymnasium as gym
    import cable_env

    env = gym.make("CableRobot-v0", scenario="paper")
    envs = gym.make_vec("CableRobot-v0", num_envs=64, vectorization_mode="vector_entry_point")
"""

from gymnasium.envs.registration import register, registry

from cable_env.ladders import Ladder, get_ladder, ladder_names, load_ladder
from cable_env.scenarios import (
    DEFAULT_SCENARIO,
    RandomGustScenarios,
    Scenario,
    ScenarioError,
    get_scenario,
    load_scenario,
    register_scenario,
    resolve_scenario,
    scenario_names,
)
from cable_env.sim.allocation import Allocation, distribute_tensions, static_tensions
from cable_env.sim.params import PlantParams, SensorParams
from cable_env.sim.trajectories import TRAJECTORIES, make_trajectory
from cable_env.sim.wind import WindSpec
from cable_env.task.observation import decode_observation
from cable_env.task.reward import TaskParams

__version__ = "0.1.0"

ENV_ID = "CableRobot-v0"
RESIDUAL_ENV_ID = "CableRobotResidual-v0"

if ENV_ID not in registry:
    # No max_episode_steps: every scenario has its own duration and the env truncates itself.
    register(
        id=ENV_ID,
        entry_point="cable_env.env:CableRobotEnv",
        vector_entry_point="cable_env.vector_env:CableRobotVectorEnv",
    )
if RESIDUAL_ENV_ID not in registry:
    # MSMC inside, the action is a force residual. The classes live in agents/ (they need
    # the baselines); the string entry points keep ``import cable_env`` from loading them.
    register(
        id=RESIDUAL_ENV_ID,
        entry_point="agents.residual_env:CableRobotResidualEnv",
        vector_entry_point="agents.residual_env:CableRobotResidualVectorEnv",
    )

__all__ = [
    "DEFAULT_SCENARIO",
    "ENV_ID",
    "RESIDUAL_ENV_ID",
    "TRAJECTORIES",
    "Allocation",
    "Ladder",
    "PlantParams",
    "RandomGustScenarios",
    "Scenario",
    "ScenarioError",
    "SensorParams",
    "TaskParams",
    "WindSpec",
    "decode_observation",
    "distribute_tensions",
    "get_ladder",
    "get_scenario",
    "ladder_names",
    "load_ladder",
    "load_scenario",
    "make_trajectory",
    "register_scenario",
    "resolve_scenario",
    "scenario_names",
    "static_tensions",
]
