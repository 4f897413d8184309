"""Evaluate a run over a grid: ``python -m train.sweep RUN_DIR --payload-mass 5 8 10 30``.

Writes ``RUN_DIR/sweep/<name>.csv`` and ``.json`` (one row per payload mass x
commanded speed x yaw rate: falls, speed and yaw-rate settling times, RMS
tracking error, oscillation, joint jerk, knee similarity) and
``<name>.png`` (the payload's forward speed or yaw rate over time, one line
per cell, as the paper's Figs. 4-7 draw it).
"""

from __future__ import annotations

if __name__ == "__main__":  # Ctrl-C while JAX loads: one line, not a traceback
    from train import exit_quietly_while_starting

    exit_quietly_while_starting()

import argparse
import sys
from pathlib import Path

from quadteam import results, rundir
from quadteam.evaluate import EvalConfig
from quadteam.sweep import SweepConfig, sweep
from train import restore_interrupts
from train.evaluate import add_rollout_args, os_error_line, rollout_fields


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m train.sweep", description=__doc__.splitlines()[0])
    p.add_argument("run_dir", type=Path)
    # The grid's quantities under train.evaluate's names (--payload-mass,
    # --speed, --yaw-rate), each taking a list here; the old plural names are
    # read too.
    p.add_argument(
        "--payload-mass",
        "--masses",
        dest="masses",
        type=float,
        nargs="+",
        default=None,
        metavar="KG",
        help="payload masses (default 8)",
    )
    p.add_argument(
        "--speed", "--speeds", dest="speeds", type=float, nargs="+", default=None,
        metavar="M_PER_S", help="commanded forward speeds (default: the trained range's middle)",
    )  # fmt: skip
    p.add_argument("--yaw-rate", "--yaw-rates", dest="yaw_rates", type=float, nargs="+",
                   default=None, metavar="RAD_PER_S")  # fmt: skip
    p.add_argument(
        "--num-agents", dest="num_agents", type=int, nargs="+", default=None, metavar="N",
        help="team sizes (default: the run's; others need a policy trained with "
        "--env observation=local --layout pooled)",
    )  # fmt: skip
    p.add_argument(
        "--mass-per-robot", type=float, default=None, metavar="KG",
        help="instead of --payload-mass: each team's payload is KG x its size (2: 8 kg for four)",
    )  # fmt: skip
    p.add_argument(
        "--scenario",
        default=None,
        help="evaluate in another scenario's world and command (default: the run's)",
    )
    p.add_argument("--level", type=int, default=None, help="terrain level (zScale / 0.05)")
    p.add_argument("--name", default="sweep", help="file stem under RUN_DIR/sweep/")
    p.add_argument(
        "--out", type=Path, default=None, metavar="DIR",
        help="write the table (DIR/sweep/) and evaluations (DIR/eval/) here, not in RUN_DIR "
        "(for a run committed under results/, the default is runs/results/RUN)",
    )  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no line per evaluated cell")
    add_rollout_args(p)
    return p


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
