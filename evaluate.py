"""Score a policy on the benchmark's scenarios, or build the leaderboard.

python evaluate.py --policy msmc
python evaluate.py --policy smc --scenario paper crosswind --seeds 0 1 2 --json out.json
python evaluate.py --policy residual --model runs/sac/best_model.zip --split test
python evaluate.py --leaderboard [--out leaderboard] [--ray [ADDRESS]]
python evaluate.py --policy mypkg.controllers:make_controller --split test --json results.json
python evaluate.py --leaderboard --merge results.json [--out leaderboard]
"""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    try:  # the imports take seconds on a busy machine: a Ctrl-C there is no traceback either
        from cable_env.bench.cli import build_parser, run_evaluate

        args = build_parser(__doc__.splitlines()[0]).parse_args(argv)
    except KeyboardInterrupt:
        import signal

        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C still ends with 130
        print("interrupted: files written before stay as they were", file=sys.stderr)
        return 130
    return run_evaluate(args)


if __name__ == "__main__":
    sys.exit(main())
