"""Distil a privileged residual teacher into a student that reads observations only.

python scripts/distill.py --teacher runs/teacher_s0 --out runs/student_s0

The teacher is a ``train.py --algo ppo`` run whose config says ``privileged: teacher``;
the student (``DIR/student.zip``) is a residual PPO model the evaluator scores as
``residual`` (``--policy residual --model DIR/student.zip``). See agents/distill.py.
"""

from __future__ import annotations

import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    from agents.distill import DistillArgs, distill
    from cable_env.bench.commandline import OneLineParser, error_message

    p = OneLineParser(description=__doc__.splitlines()[0])
    p.add_argument("--teacher", required=True, help="the teacher's run folder")
    p.add_argument("--out", required=True, help="folder for the student")
    defaults = DistillArgs(Path(), Path())
    for name in ("rounds", "steps_per_round", "epochs", "batch_size", "seed", "validate_every"):
        p.add_argument(f"--{name.replace('_', '-')}", type=int, default=getattr(defaults, name))
    p.add_argument("--learning-rate", type=float, default=defaults.learning_rate)
    a = p.parse_args(argv)
    args = DistillArgs(
        Path(a.teacher), Path(a.out), a.rounds, a.steps_per_round, a.epochs, a.batch_size,
        a.learning_rate, defaults.max_labels, a.seed, a.validate_every,
    )  # fmt: skip
    try:
        out = distill(args)
    except KeyboardInterrupt:
        print(f"interrupted: the best student so far is in {args.out}/student.zip", file=sys.stderr)
        return 130
    except (ValueError, OSError) as exc:
        print(f"error: {error_message(exc)}", file=sys.stderr)
        return 2
    print(f"done: {out / 'student.zip'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
