"""Evaluate a run over a grid: ``python -m train.sweep RUN_DIR --payload-mass 5 8 10 30``.

Writes ``RUN_DIR/sweep/<name>.csv`` and ``.json`` (one row per payload mass x
commanded speed x yaw rate: falls, speed and yaw-rate settling times, RMS
tracking error, oscillation, joint jerk, knee similarity) and
``<name>.png`` (the payload's forward speed or yaw rate over time, one line
per cell, as the paper's Figs. 4-7 draw it).
"""

from __future__ import annotations

if __name__ == "__main__":  # Ctrl-C while JAX loads: one line; --help before it loads
    from train import exit_quietly_while_starting

    exit_quietly_while_starting("sweep")

import sys

from quadteam import results, rundir
from quadteam.evaluate import EvalConfig
from quadteam.sweep import SweepConfig, sweep
from train import restore_interrupts
from train.evaluate import os_error_line, rollout_fields
from train.flags import sweep_parser as build_parser


def main(argv: list[str] | None = None) -> list[dict]:
    args = build_parser().parse_args(argv)
    args.masses_given = args.masses is not None
    restore_interrupts()
    try:
        if args.mass_per_robot is not None and args.masses_given:
            raise ValueError("--mass-per-robot and --payload-mass each set the payload: give one")
        sc = SweepConfig(
            masses=tuple(args.masses) if args.masses_given else None,
            num_agents=tuple(args.num_agents) if args.num_agents else (None,),
            mass_per_robot=args.mass_per_robot,
            speeds=tuple(args.speeds) if args.speeds else (None,),
            yaw_rates=tuple(args.yaw_rates) if args.yaw_rates else (None,),
            rollout=EvalConfig(scenario=args.scenario, level=args.level, **rollout_fields(args)),
            name=args.name,
        )
        # sweep's --out DIR holds DIR/sweep/ and DIR/eval/: the run itself is beside.
        rundir.say_output(args.run_dir, args.out, "sweep", ".")
        quiet = lambda line: None  # noqa: E731
        rows = sweep(args.run_dir, sc, out=args.out, progress=quiet if args.no_progress else print)
    except (ValueError, FileNotFoundError) as e:
        raise SystemExit(f"error: {e}") from None
    except OSError as e:  # a full disk, a read-only folder, a file where a folder must be
        where = args.out or rundir.output_root(args.run_dir)
        raise SystemExit(f"error: {os_error_line(e, where)}") from None
    root = args.out or rundir.output_root(args.run_dir)
    figure = results.plot_sweep(root, args.name)
    print(f"wrote {root / 'sweep' / args.name}.csv, .json and {figure}")
    return rows


if __name__ == "__main__":
    main(sys.argv[1:])
