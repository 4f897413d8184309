"""Export a trained team to ONNX: ``python -m train.export RUN_DIR [--out DIR]``.

One ``robot_<i>.onnx`` per robot (raw observation -> action mean and joint
target, the normalizer folded in) and ``team.json`` (what the numbers mean);
see :mod:`quadteam.export`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m train.export", description=__doc__.splitlines()[0])
    p.add_argument("run_dir", type=Path)
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="where to write the files (default RUN_DIR/onnx; for a run "
                   "committed under results/, runs/results/RUN/onnx)")  # fmt: skip
    return p


def main(argv: list[str] | None = None) -> dict:
    args = build_parser().parse_args(argv)
    from quadteam import rundir
    from quadteam.export import export

    try:
        rundir.say_output(args.run_dir, args.out, "onnx", "onnx")
        team = export(args.run_dir, args.out)
    except (ValueError, FileNotFoundError, OSError) as e:
        raise SystemExit(f"error: {e}") from None
    out = args.out or rundir.output_root(args.run_dir) / "onnx"
    sizes = ", ".join(f"{f} {(out / f).stat().st_size / 1e6:.2f} MB" for f in team["files"])
    print(f"wrote {out}/: {sizes}, team.json, world.json ({team['layout']} layout, "
          f"{team['observation']['size']} observation numbers a robot)")  # fmt: skip
    return team


if __name__ == "__main__":
    main(sys.argv[1:])
