"""Sweep the residual agent's hyperparameters and training seeds as Ray Tune trials.

python sweep.py sweep.yaml                        # local Ray, every core
python sweep.py sweep.yaml --num-cpus 2           # local Ray, two cores
python sweep.py sweep.yaml --address auto         # the running Ray cluster
"""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    from cable_env.bench.commandline import OneLineParser, error_message

    p = OneLineParser(description=__doc__.splitlines()[0])
    p.add_argument("file", help="sweep YAML (see agents/sweep.py)")
    p.add_argument("--address", help="Ray cluster address (default: start Ray locally)")
    p.add_argument("--num-cpus", type=int, help="CPUs of the local Ray (default: all)")
    args = p.parse_args(argv)
    if args.num_cpus is not None and args.num_cpus <= 0:
        p.error(f"--num-cpus must be positive, got {args.num_cpus}")
    if args.address and args.num_cpus is not None:
        p.error("--num-cpus is for a local Ray; a cluster brings its own")
    from agents.sweep import load_sweep, require_ray, run_sweep

    try:
        require_ray(search=False)  # before the file's trial configs are checked (seconds)
        sweep = load_sweep(args.file)
        require_ray(search=sweep.search is not None)
        rows = run_sweep(sweep, address=args.address, num_cpus=args.num_cpus)
    except KeyboardInterrupt:
        print("interrupted: finished trials' run folders are kept", file=sys.stderr)
        return 130
    except ImportError as exc:  # installed but broken: still one line
        print(
            f"error: {error_message(exc)} (a broken install of the sweep extra?)", file=sys.stderr
        )
        return 2
    except (ValueError, OSError) as exc:
        print(f"error: {error_message(exc)}", file=sys.stderr)
        return 2
    best = min(rows, key=lambda r: r["rmse_m"])
    print(f"{len(rows)} trials; best {1000 * best['rmse_m']:.2f} mm ({best['runs'][0]})")
    print(f"wrote {sweep.out / 'results.csv'}, {sweep.out / 'results.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
