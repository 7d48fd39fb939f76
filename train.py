"""Train an RL agent (Stable-Baselines3 SAC, TD3 or PPO): a residual on MSMC, or from scratch.

python train.py --algo ppo --timesteps 2000000 --seed 0 --out runs/ppo
python train.py --algo sac --timesteps 300000 --seed 0 --out runs/sac
python train.py --algo sac --timesteps 500000 --seed 0 --out runs/sac --resume
python train.py --agent scratch --algo ppo --timesteps 8000000 --seed 0 --out runs/scratch_ppo

--agent residual (default) trains a force residual on a base law in CableRobotResidual-v0;
--agent scratch trains the plain policy on CableRobot-v0 itself (its observation in, its
tension action out), for the rows that show what the residual structure buys.
"""

from __future__ import annotations

import sys
from pathlib import Path

NOTHING_WRITTEN = "interrupted before the first training step: nothing was written"


def _interrupted_message(out: Path) -> str:
    """What a Ctrl-C before training started left: only say what exists."""
    from agents.runs import checkpoint_paths

    found = checkpoint_paths(out / "checkpoints")
    if found:
        path, steps = found[0]
        return f"interrupted: newest checkpoint {path} (step {steps}); continue with --resume"
    return "interrupted before the first training step: no checkpoint was written"


def main(argv: list[str] | None = None) -> int:
    try:  # importing the simulator takes seconds: a Ctrl-C there is no traceback either
        from agents.kinds import AGENTS
        from cable_env.bench.commandline import OneLineParser, error_message
    except KeyboardInterrupt:
        print(NOTHING_WRITTEN, file=sys.stderr)
        return 130
    p = OneLineParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--agent",
        choices=AGENTS,
        default=AGENTS[0],
        help="residual: a force residual on a base law (CableRobotResidual-v0); "
        "scratch: the policy alone on CableRobot-v0",
    )
    p.add_argument("--algo", required=True, help="sac, td3 or ppo")
    p.add_argument("--timesteps", type=int, required=True, help="total environment steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument(
        "--config",
        help="hyperparameter YAML (default: agents/configs/ALGO.yaml, scratch_ALGO.yaml)",
    )
    p.add_argument("--resume", action="store_true", help="continue from the last checkpoint")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="start afresh in a folder that holds another run (its run files are deleted)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    if args.resume and args.overwrite:
        p.error("--resume continues the run in --out and --overwrite deletes it; give one")
    for flag, value in (("--out", args.out), ("--config", args.config)):
        if value is not None and not value.strip():  # Path("") would be the current folder
            p.error(f"{flag}: the path is empty")
    args.out = Path(args.out)
    args.config = Path(args.config) if args.config is not None else None
    try:  # importing torch and SB3 takes seconds: a Ctrl-C there is no traceback either
        from agents.runs import NothingToDo, TrainingInterrupted
        from agents.training import TrainArgs, train
        from cable_env.inputs import LockedError
    except KeyboardInterrupt:
        print(NOTHING_WRITTEN, file=sys.stderr)
        return 130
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
                args.overwrite,
                args.agent,
            )
        )
    except TrainingInterrupted as exc:
        print(
            f"interrupted at step {exc.steps}: checkpoint {exc.path} written; "
            "continue with --resume",
            file=sys.stderr,
        )
        return 130
    except KeyboardInterrupt:
        print(_interrupted_message(args.out), file=sys.stderr)
        return 130
    except NothingToDo as exc:
        print(exc)
        return 0
    except MemoryError:
        print("error: out of memory; lower buffer_size or n_envs", file=sys.stderr)
        return 2
    except (ValueError, OSError, LockedError) as exc:
        print(f"error: {error_message(exc)}", file=sys.stderr)
        return 2
    print(f"done: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
