"""Train a residual RL agent on top of MSMC (Stable-Baselines3 SAC, TD3 or PPO).

python train.py --algo sac --timesteps 300000 --seed 0 --out runs/sac
python train.py --algo sac --timesteps 500000 --seed 0 --out runs/sac --resume
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


class _OneLineParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:
        self.exit(2, f"error: {message}\n")


def main(argv: list[str] | None = None) -> int:
    p = _OneLineParser(description=__doc__.splitlines()[0])
    p.add_argument("--algo", required=True, help="sac, td3 or ppo")
    p.add_argument("--timesteps", type=int, required=True, help="total environment steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True, help="run folder")
    p.add_argument("--config", type=Path, help="hyperparameter YAML (default: agents/configs)")
    p.add_argument("--resume", action="store_true", help="continue from the last checkpoint")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    from agents.training import TrainArgs, train

    try:
        out = train(
            TrainArgs(
                args.algo,
                args.timesteps,
                args.seed,
                args.out,
                args.resume,
                args.config,
                not args.no_progress,
            )
        )
    except KeyboardInterrupt:
        print(
            "interrupted: checkpoints written so far are kept; continue with --resume",
            file=sys.stderr,
        )
        return 130
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"done: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
