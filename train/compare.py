"""Compare runs at one test point: ``python -m train.compare RUN... --out results/fig8``.

Evaluates each run's policy (16 episodes, 8 kg, 0.75 m/s unless told) and
writes ``OUT.csv`` / ``OUT.json`` (one row per run: layout, seed, env steps,
falls, speed, joint jerk, knee similarity, ...), ``OUT-summary.json`` (per
layout: mean, std, min, max over its runs) and ``OUT.png`` (the paper's
Fig. 8 across runs).  For the decentralized-against-centralized claim, pass
the same seeds of each layout trained on the same budget.
"""

from __future__ import annotations

if __name__ == "__main__":  # Ctrl-C while JAX loads: one line; --help before it loads
    from train import exit_quietly_while_starting

    exit_quietly_while_starting("compare")

import sys
from pathlib import Path

from quadteam import compare, results, rundir
from quadteam.evaluate import EvalConfig
from train.evaluate import os_error_line, rollout_fields
from train.flags import compare_parser as build_parser


def out_stem(out: Path) -> Path:
    """The file stem ``--out`` names: itself, or ``OUT/comparison`` for a folder
    that exists (evaluate's and sweep's ``--out`` is a folder); one line for a
    name with a suffix."""
    if out.is_dir():
        return out / "comparison"
    if out.suffix:
        raise SystemExit(f"error: --out {out} is a file stem (no suffix): OUT.csv, OUT.png")
    return out


def main(argv: list[str] | None = None) -> tuple[list[dict], dict]:
    args = build_parser().parse_args(argv)
    args.out = out_stem(args.out)
    try:
        ec = EvalConfig(
            scenario=args.scenario, payload_mass=args.payload_mass, forward_speed=args.speed,
            **rollout_fields(args),
        )  # fmt: skip
        compare.check_runs(args.run_dirs)  # each a run with its policy, before any note
        for run in args.run_dirs:
            rundir.say_output(run, None, "eval", None)  # no flag moves them
        quiet = lambda line: None  # noqa: E731
        rows, summary = compare.compare(args.run_dirs, ec, args.out,
                                        progress=quiet if args.no_progress else print)  # fmt: skip
    except (ValueError, FileNotFoundError) as e:
        raise SystemExit(f"error: {e}") from None
    except OSError as e:  # a full disk, a read-only folder, a file where a folder must be
        raise SystemExit(f"error: {os_error_line(e, args.out.parent)}") from None
    figure = results.plot_comparison(args.out)
    for layout, s in summary.items():
        jerk = s["joint_jerk"]
        shown = "-" if jerk["mean"] is None else f"{jerk['mean']:.3g} +- {jerk['std']:.2g}"
        print(f"{layout}: {s['runs']} runs (seeds {s['seeds']}), {s['walking_runs']} without a "
              f"fall, joint jerk {shown}")  # fmt: skip
    print(f"wrote {args.out}.csv, .json, -summary.json and {figure}")
    return rows, summary


if __name__ == "__main__":
    main(sys.argv[1:])
