"""Evaluate a run: ``python -m train.evaluate RUN_DIR [--scenario curve] [--payload-mass 20]``.

Rolls out the run's final policy deterministically (``--stochastic``: with
its noise) and writes the
trajectory, a summary and a video under ``RUN_DIR/eval/``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from quadteam import physics
from quadteam.evaluate import EvalConfig, evaluate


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


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dir", type=Path)
    p.add_argument("--scenario", default=None)
    p.add_argument("--payload-mass", type=float, default=None)
    p.add_argument("--speed", type=float, default=None, help="commanded forward speed (m/s)")
    p.add_argument("--yaw-rate", type=float, default=None, help="commanded yaw rate (rad/s)")
    p.add_argument("--level", type=int, default=None, help="terrain level (zScale / 0.05)")
    p.add_argument("--no-video", action="store_true")
    add_rollout_args(p)
    args = p.parse_args(argv)
    try:
        ec = EvalConfig(
            scenario=args.scenario, payload_mass=args.payload_mass, forward_speed=args.speed,
            yaw_rate=args.yaw_rate, level=args.level, episodes=args.episodes, seed=args.seed,
            backend=args.backend, deterministic=not args.stochastic, joint_noise=args.joint_noise,
        )  # fmt: skip
        summary = evaluate(args.run_dir, ec, video=not args.no_video)
    except (ValueError, FileNotFoundError) as e:
        raise SystemExit(f"error: {e}") from None
    print(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
