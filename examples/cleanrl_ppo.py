"""PPO on CableRobot-v0 in the CleanRL style: one file, every detail in view.

    python examples/cleanrl_ppo.py --total-timesteps 1000000 --seed 1
    python examples/cleanrl_ppo.py --env-id cable_env:CableRobotResidual-v0

The env comes from ``gym.make("cable_env:CableRobot-v0")`` (the ``module:`` prefix
imports and so registers the benchmark) behind CleanRL's usual wrapper stack for
continuous control (flatten, episode statistics, action clipping, observation and reward
normalisation with clipping at ±10) in a ``gym.vector.SyncVectorEnv``. The vector env
resets finished robots in the same step (``AutoresetMode.SAME_STEP``), so a truncated
episode is bootstrapped from the value of its true last observation.

At the end the deterministic policy (the Gaussian's mean, with the observation
normaliser frozen) is scored by the benchmark's evaluator on ``--eval-scenario`` with
``--eval-seeds``, exactly like the built-in controllers, and the weights and normaliser
statistics are saved to ``--out``.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import itertools
import random
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.distributions.normal import Normal


@dataclass
class Args:
    """Command-line arguments; each field's docstring is its ``--help`` text."""

    env_id: str = "cable_env:CableRobot-v0"
    """Gymnasium id of the environment (the ``cable_env:`` prefix registers it)"""
    scenario: str = "paper"
    """scenario name or TOML file the training episodes are drawn from (CableRobot-v0 only)"""
    total_timesteps: int = 1_000_000
    """total environment steps over all envs"""
    seed: int = 1
    """seed of random, numpy, torch and the envs"""
    num_envs: int = 4
    """number of envs stepped together"""
    num_steps: int = 512
    """steps per env per rollout"""
    learning_rate: float = 3e-4
    """Adam learning rate (annealed linearly to zero)"""
    gamma: float = 0.99
    """discount factor"""
    gae_lambda: float = 0.95
    """lambda of generalised advantage estimation"""
    num_minibatches: int = 32
    """minibatches per update epoch"""
    update_epochs: int = 10
    """epochs over each rollout"""
    clip_coef: float = 0.2
    """PPO surrogate clipping coefficient"""
    ent_coef: float = 0.0
    """entropy bonus coefficient"""
    vf_coef: float = 0.5
    """value loss coefficient"""
    max_grad_norm: float = 0.5
    """gradient norm clip"""
    hidden: int = 64
    """width of the two hidden layers of actor and critic"""
    torch_threads: int = 1
    """torch CPU threads"""
    eval_scenario: str = "paper"
    """scenario the final policy is scored on by the benchmark's evaluator"""
    eval_seeds: tuple[int, ...] = (0, 1)
    """episode seeds of that evaluation (empty: skip it)"""
    out: Path = Path("runs/cleanrl_ppo")
    """folder for the weights and the observation statistics"""


def _field_docs(cls: type) -> dict[str, str]:
    """The docstring under each dataclass field (CleanRL's convention, read with ast)."""
    body = ast.parse(inspect.getsource(cls)).body[0].body
    docs = {}
    for node, nxt in itertools.pairwise(body):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
        ):
            docs[node.target.id] = nxt.value.value
    return docs


def parse_args(argv: list[str] | None = None) -> Args:
    docs = _field_docs(Args)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in dataclasses.fields(Args):
        flag = "--" + f.name.replace("_", "-")
        if f.name == "eval_seeds":
            parser.add_argument(
                flag, type=int, nargs="*", default=list(f.default), help=docs[f.name]
            )
        else:
            kind = Path if f.name == "out" else type(f.default)
            parser.add_argument(flag, type=kind, default=f.default, help=docs[f.name])
    ns = parser.parse_args(argv)
    args = Args(**{**vars(ns), "eval_seeds": tuple(ns.eval_seeds)})
    if args.total_timesteps <= 0 or args.num_envs <= 0 or args.num_steps <= 0:
        parser.error("--total-timesteps, --num-envs and --num-steps must be positive")
    return args


def make_env(args: Args, idx: int):
    def thunk() -> gym.Env:
        kwargs: dict[str, Any] = {}
        if args.env_id.endswith("CableRobot-v0"):
            kwargs["scenario"] = args.scenario
        env = gym.make(args.env_id, **kwargs)
        env = gym.wrappers.FlattenObservation(env)
        env = gym.wrappers.RecordEpisodeStatistics(env)
        env = gym.wrappers.ClipAction(env)
        env = gym.wrappers.NormalizeObservation(env)
        env = gym.wrappers.TransformObservation(
            env, lambda obs: np.clip(obs, -10, 10), env.observation_space
        )
        env = gym.wrappers.NormalizeReward(env, gamma=args.gamma)
        env = gym.wrappers.TransformReward(env, lambda r: float(np.clip(r, -10, 10)))
        env.action_space.seed(args.seed + idx)
        return env

    return thunk


def layer_init(layer: nn.Linear, std: float = np.sqrt(2), bias_const: float = 0.0) -> nn.Linear:
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class Agent(nn.Module):
    def __init__(self, obs_size: int, act_size: int, hidden: int) -> None:
        super().__init__()
        self.critic = nn.Sequential(
            layer_init(nn.Linear(obs_size, hidden)),
            nn.Tanh(),
            layer_init(nn.Linear(hidden, hidden)),
            nn.Tanh(),
            layer_init(nn.Linear(hidden, 1), std=1.0),
        )
        self.actor_mean = nn.Sequential(
            layer_init(nn.Linear(obs_size, hidden)),
            nn.Tanh(),
            layer_init(nn.Linear(hidden, hidden)),
            nn.Tanh(),
            layer_init(nn.Linear(hidden, act_size), std=0.01),
        )
        self.actor_logstd = nn.Parameter(torch.zeros(1, act_size))

    def get_value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(x)

    def get_action_and_value(self, x: torch.Tensor, action: torch.Tensor | None = None):
        mean = self.actor_mean(x)
        probs = Normal(mean, torch.exp(self.actor_logstd.expand_as(mean)))
        if action is None:
            action = probs.sample()
        return action, probs.log_prob(action).sum(1), probs.entropy().sum(1), self.critic(x)


class DeterministicPolicy:
    """The trained actor's mean behind the benchmark's policy protocol (tension actions)."""

    name = "cleanrl-ppo"
    privileged = False

    def __init__(self, agent: Agent, obs_rms: Any) -> None:
        self.agent, self.mean, self.var = agent, obs_rms.mean.copy(), obs_rms.var.copy()

    def reset(self, num_envs: int | None = None) -> None:
        """Stateless: nothing to clear."""

    def predict(self, obs, deterministic=True, episode_start=None, info=None) -> np.ndarray:
        x = np.clip((np.asarray(obs) - self.mean) / np.sqrt(self.var + 1e-8), -10, 10)
        with torch.no_grad():
            action = self.agent.actor_mean(torch.as_tensor(x, dtype=torch.float32)).numpy()
        return np.clip(action, -1.0, 1.0)


def train(args: Args) -> dict[str, Any]:
    """Run PPO; returns the final evaluation (empty without ``eval_seeds``)."""
    random.seed(args.seed)
    np.random.seed(args.seed)  # noqa: NPY002 (the global state, for any library using it)
    rng = np.random.default_rng(args.seed)  # minibatch shuffling
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = True
    torch.set_num_threads(args.torch_threads)
    device = torch.device("cpu")
    batch_size = args.num_envs * args.num_steps
    minibatch_size = max(1, batch_size // args.num_minibatches)
    num_iterations = max(1, args.total_timesteps // batch_size)

    envs = gym.vector.SyncVectorEnv(
        [make_env(args, i) for i in range(args.num_envs)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    obs_size = int(np.prod(envs.single_observation_space.shape))
    act_size = int(np.prod(envs.single_action_space.shape))
    agent = Agent(obs_size, act_size, args.hidden).to(device)
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)

    obs_buf = torch.zeros((args.num_steps, args.num_envs, obs_size))
    act_buf = torch.zeros((args.num_steps, args.num_envs, act_size))
    logp_buf = torch.zeros((args.num_steps, args.num_envs))
    rew_buf = torch.zeros((args.num_steps, args.num_envs))
    done_buf = torch.zeros((args.num_steps, args.num_envs))
    val_buf = torch.zeros((args.num_steps, args.num_envs))

    start = time.time()
    global_step = 0
    next_obs, _ = envs.reset(seed=[args.seed + i for i in range(args.num_envs)])
    next_obs = torch.as_tensor(next_obs, dtype=torch.float32)
    next_done = torch.zeros(args.num_envs)
    returns: list[float] = []
    for iteration in range(1, num_iterations + 1):
        frac = 1.0 - (iteration - 1.0) / num_iterations
        optimizer.param_groups[0]["lr"] = frac * args.learning_rate
        for step in range(args.num_steps):
            global_step += args.num_envs
            obs_buf[step], done_buf[step] = next_obs, next_done
            with torch.no_grad():
                action, logprob, _, value = agent.get_action_and_value(next_obs)
            val_buf[step], act_buf[step], logp_buf[step] = value.flatten(), action, logprob
            obs, reward, terminated, truncated, infos = envs.step(action.numpy())
            reward = torch.as_tensor(reward, dtype=torch.float32)
            # A time limit is not a terminal state: bootstrap from the true last observation.
            for i in np.flatnonzero(truncated & ~terminated):
                final = torch.as_tensor(infos["final_obs"][i], dtype=torch.float32)
                with torch.no_grad():
                    reward[i] += args.gamma * agent.get_value(final[None]).item()
            rew_buf[step] = reward
            next_obs = torch.as_tensor(obs, dtype=torch.float32)
            next_done = torch.as_tensor(terminated | truncated, dtype=torch.float32)
            if "final_info" in infos and "episode" in infos["final_info"]:
                ep = infos["final_info"]["episode"]
                for i in np.flatnonzero(infos["final_info"]["_episode"]):
                    returns.append(float(ep["r"][i]))
                    print(f"global_step={global_step}, episodic_return={ep['r'][i]:.1f}")

        with torch.no_grad():  # generalised advantage estimation
            next_value = agent.get_value(next_obs).reshape(1, -1)
            advantages = torch.zeros_like(rew_buf)
            lastgaelam = 0.0
            for t in reversed(range(args.num_steps)):
                if t == args.num_steps - 1:
                    nonterminal, nextvalues = 1.0 - next_done, next_value
                else:
                    nonterminal, nextvalues = 1.0 - done_buf[t + 1], val_buf[t + 1]
                delta = rew_buf[t] + args.gamma * nextvalues * nonterminal - val_buf[t]
                lastgaelam = delta + args.gamma * args.gae_lambda * nonterminal * lastgaelam
                advantages[t] = lastgaelam
            returns_buf = advantages + val_buf

        b_obs, b_act = obs_buf.reshape(-1, obs_size), act_buf.reshape(-1, act_size)
        b_logp, b_adv = logp_buf.reshape(-1), advantages.reshape(-1)
        b_ret = returns_buf.reshape(-1)
        indices = np.arange(batch_size)
        for _epoch in range(args.update_epochs):
            rng.shuffle(indices)
            for lo in range(0, batch_size, minibatch_size):
                mb = indices[lo : lo + minibatch_size]
                _, newlogp, entropy, newvalue = agent.get_action_and_value(b_obs[mb], b_act[mb])
                ratio = (newlogp - b_logp[mb]).exp()
                adv = b_adv[mb]
                adv = (adv - adv.mean()) / (adv.std() + 1e-8) if len(mb) > 1 else adv
                pg_loss = torch.max(
                    -adv * ratio, -adv * torch.clamp(ratio, 1 - args.clip_coef, 1 + args.clip_coef)
                ).mean()
                v_loss = 0.5 * ((newvalue.view(-1) - b_ret[mb]) ** 2).mean()
                loss = pg_loss - args.ent_coef * entropy.mean() + args.vf_coef * v_loss
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                optimizer.step()
        sps = int(global_step / (time.time() - start))
        print(f"iteration {iteration}/{num_iterations}: {global_step} steps, {sps} steps/s")

    obs_rms = envs.envs[0].get_wrapper_attr("obs_rms")
    envs.close()
    args.out.mkdir(parents=True, exist_ok=True)
    torch.save(
        {"agent": agent.state_dict(), "obs_mean": obs_rms.mean, "obs_var": obs_rms.var},
        args.out / "agent.pt",
    )
    result: dict[str, Any] = {"steps": global_step, "episodic_returns": returns}
    if args.eval_seeds and args.env_id.endswith("CableRobot-v0"):
        from cable_env.bench.evaluation import evaluate

        scored = evaluate(
            DeterministicPolicy(agent, obs_rms), [args.eval_scenario], args.eval_seeds
        )
        result["eval"] = scored.overall
        rmse = scored.overall["rmse_m"]["mean"]
        print(
            f"evaluation on {args.eval_scenario}, seeds {list(args.eval_seeds)}: RMSE {rmse:.3f} m"
        )
    return result


if __name__ == "__main__":
    train(parse_args())
