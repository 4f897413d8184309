"""Evaluate a run: ``python -m train.evaluate RUN_DIR [--scenario curve] [--payload-mass 20]``.

Rolls out the run's final policy deterministically (``--stochastic``: with
its noise) and writes the
trajectory, a summary and a video under ``RUN_DIR/eval/``.
"""

from __future__ import annotations

if __name__ == "__main__":  # Ctrl-C while JAX loads: one line, not a traceback
    from train import exit_quietly_while_starting

    exit_quietly_while_starting()

import argparse
import json
import sys
from pathlib import Path

from quadteam import physics, rundir
from quadteam.evaluate import EvalConfig, _tag, evaluate, report
from train import restore_interrupts


def add_rollout_args(p: argparse.ArgumentParser) -> None:
    """How each evaluation rolls out, the same flags for evaluate, sweep and compare:
    ``--episodes``, ``--seed``, ``--backend``, ``--stochastic``, ``--joint-noise``."""
    p.add_argument("--episodes", type=int, default=16)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--stochastic", action="store_true",
        help="sample the policy's noise as in training (default: act with its mean)",
    )  # fmt: skip
    p.add_argument(
        "--backend", choices=physics.BACKENDS, default="auto",
        help="physics to evaluate under, whichever trained the policy (default auto)",
    )  # fmt: skip
    p.add_argument(
        "--joint-noise", type=float, default=EvalConfig.joint_noise, metavar="RAD",
        help="joint-angle noise at each episode's start, so that a deterministic "
        "policy's episodes differ (default %(default)s; 0: one episode repeated)",
    )  # fmt: skip
    p.add_argument(
        "--push-speed", type=float, default=0.0, metavar="M_PER_S",
        help="kick the payload horizontally by this speed every --push-every seconds (default 0)",
    )  # fmt: skip
    p.add_argument("--push-every", type=float, default=3.0, metavar="S")
    p.add_argument(
        "--obs-noise", type=float, default=0.0, metavar="SCALE",
        help="sensor noise, this multiple of legged_gym's noise scales (default 0: exact)",
    )  # fmt: skip
    p.add_argument(
        "--ground-friction", type=float, default=None, metavar="MU",
        help="terrain-foot sliding friction (default: the scene's, 0.7)",
    )  # fmt: skip
    p.add_argument(
        "--payload-com-offset", type=float, default=0.0, metavar="M",
        help="move the payload's centre of mass this far along its x axis (default 0)",
    )  # fmt: skip
    p.add_argument(
        "--payload-size", type=float, nargs=2, default=None, metavar=("X", "Y"),
        help="payload length and width in metres (default: the run's)",
    )  # fmt: skip
    p.add_argument(
        "--action-delay", type=int, default=None, metavar="STEPS",
        help="control steps between the policy's action and the controller (default: the "
        "run's own, 0 unless it trained with a latency)",
    )  # fmt: skip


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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m train.evaluate", description=__doc__.splitlines()[0]
    )
    p.add_argument("run_dir", type=Path)
    p.add_argument(
        "--scenario",
        default=None,
        help="evaluate in another scenario's world and command (default: the run's)",
    )
    p.add_argument(
        "--payload-mass",
        type=float,
        default=None,
        metavar="KG",
        help="the payload's mass (default: the run's)",
    )
    p.add_argument("--speed", type=float, default=None, help="commanded forward speed (m/s)")
    p.add_argument("--yaw-rate", type=float, default=None, help="commanded yaw rate (rad/s)")
    p.add_argument("--level", type=int, default=None, help="terrain level (zScale / 0.05)")
    p.add_argument(
        "--num-agents", type=int, default=None, metavar="N",
        help="robots in the team (default: the run's; another N needs a policy trained with "
        "--env observation=local --layout pooled)",
    )  # fmt: skip
    p.add_argument(
        "--terrain-seed", type=int, default=None, metavar="N",
        help="draw the terrain stack from seed N (default: the run's own, the terrain it "
        "trained on); another seed tests terrain the policy never saw",
    )  # fmt: skip
    p.add_argument("--no-video", action="store_true")
    p.add_argument(
        "--out", type=Path, default=None, metavar="DIR",
        help="write the summary, trajectory and video here (default RUN_DIR/eval; for a run "
        "committed under results/, runs/results/RUN/eval, so its tracked summaries change "
        "only when --out names them)",
    )  # fmt: skip
    p.add_argument("--json", action="store_true", help="print the whole summary as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (the video's)")
    add_rollout_args(p)
    return p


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
              f"{physics.resolve_backend(ec.backend)} physics; compiling first)...",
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
