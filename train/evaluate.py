"""Evaluate a run: ``python -m train.evaluate RUN_DIR [--scenario curve] [--payload-mass 20]``.

Rolls out the run's final policy deterministically (``--stochastic``: with
its noise) and writes the
trajectory, a summary and a video under ``RUN_DIR/eval/``.
"""

from __future__ import annotations

if __name__ == "__main__":  # Ctrl-C while JAX loads: one line; --help before it loads
    from train import exit_quietly_while_starting

    exit_quietly_while_starting("evaluate")

import json
import sys
from pathlib import Path

from quadteam import physics, rundir
from quadteam.evaluate import EvalConfig, _tag, eval_scenario, evaluate, report
from train import restore_interrupts
from train.flags import add_rollout_args  # noqa: F401 (its home before)
from train.flags import evaluate_parser as build_parser


def os_error_line(e: OSError, folder: Path) -> str:
    """One line for a failed write: the file (or else the folder written to)
    and why; the work is not kept."""
    where = e.filename or folder
    return f"could not write {where}: {e.strerror or e}; nothing of this evaluation was kept"


def rollout_fields(args) -> dict:
    """The :class:`EvalConfig` fields :func:`add_rollout_args` sets, by name."""
    return {
        "episodes": args.episodes, "seed": args.seed, "backend": args.backend,
        "deterministic": not args.stochastic, "joint_noise": args.joint_noise,
        "push_speed": args.push_speed, "push_every_s": args.push_every,
        "obs_noise_scale": args.obs_noise, "ground_friction": args.ground_friction,
        "payload_com_offset": args.payload_com_offset, "action_delay": args.action_delay,
        "payload_size": tuple(args.payload_size) if args.payload_size else None,
    }  # fmt: skip


def _physics_of(run_dir, ec: EvalConfig) -> str:
    """The physics the evaluation will run (``auto`` resolved for its scene)."""
    cfg = eval_scenario(run_dir, ec)
    return physics.resolve_backend(cfg.backend, flat=cfg.flat)


def main(argv: list[str] | None = None) -> dict:
    args = build_parser().parse_args(argv)
    restore_interrupts()
    try:
        ec = EvalConfig(
            scenario=args.scenario, payload_mass=args.payload_mass, forward_speed=args.speed,
            yaw_rate=args.yaw_rate, level=args.level, terrain_seed=args.terrain_seed,
            num_agents=args.num_agents, **rollout_fields(args),
        )  # fmt: skip
        rundir.say_output(args.run_dir, args.out, "eval", "eval")  # before any building
        print(f"evaluating {args.run_dir}: {ec.episodes} episodes "
              f"({'mean' if ec.deterministic else 'stochastic'} policy, "
              f"{_physics_of(args.run_dir, ec)} physics; compiling first)...",
              flush=True)  # fmt: skip
        summary = evaluate(args.run_dir, ec, video=not args.no_video, out_dir=args.out,
                           progress=not args.no_progress)  # fmt: skip
    except (ValueError, FileNotFoundError) as e:
        raise SystemExit(f"error: {e}") from None
    except OSError as e:  # a full disk, a read-only folder, a file where a folder must be
        where = args.out or rundir.output_root(args.run_dir) / "eval"
        raise SystemExit(f"error: {os_error_line(e, where)}") from None
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        for line in report([summary], more=False):
            print(line)
    out = Path(summary["out_dir"])
    tag = _tag(summary)
    wrote = [out / f"{tag}.json"] + ([out / summary["trajectory"]] if summary["trajectory"] else [])
    wrote += [Path(summary["video"])] if summary.get("video") else []
    print("wrote " + ", ".join(str(w) for w in wrote), flush=True)
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
