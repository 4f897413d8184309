"""``make results``: the committed headline evaluations made again and checked.

``python -m train.results [--rows 0 1] [--out runs/remake] [--no-figures]``
re-evaluates every grid of ``results/headlines.toml`` (:mod:`quadteam.remake`)
into ``--out``, prints each fresh number beside the committed one, redraws
RESULTS.md's figures from the fresh trajectories, writes ``OUT/remake.md``
and ``OUT/remake.json``, and exits with an error naming every number that
moved beyond its interval.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m train.results",
                                description=__doc__.splitlines()[0])  # fmt: skip
    p.add_argument(
        "--headlines",
        type=Path,
        default=None,
        metavar="TOML",
        help="the list of evaluations (default results/headlines.toml)",
    )
    p.add_argument(
        "--rows",
        nargs="+",
        default=None,
        metavar="ROW",
        help="only these rows of the list (default every row)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("runs/remake"),
        metavar="DIR",
        help="where the fresh evaluations go (default runs/remake)",
    )
    p.add_argument(
        "--no-figures",
        action="store_true",
        help="check the numbers only; leave the committed figures alone",
    )
    p.add_argument(
        "--accept",
        action="store_true",
        help="make the fresh numbers the committed ones: copy every fresh summary "
        "and sweep table into its run and rewrite results/MANIFEST.json",
    )
    return p  # fmt: skip


def main(argv: list[str] | None = None) -> list[dict]:
    args = build_parser().parse_args(argv)
    from quadteam import remake
    from quadteam.fileio import atomic_write_text

    try:
        headlines = remake.load_headlines(args.headlines or remake.HEADLINES)
        if args.rows:
            unknown = sorted(set(args.rows) - {h.row for h in headlines})
            if unknown:
                raise ValueError(
                    f"--rows {' '.join(unknown)}: not in the list "
                    f"(rows: {', '.join(dict.fromkeys(h.row for h in headlines))})"
                )
            headlines = [h for h in headlines if h.row in args.rows]
        args.out.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        records = remake.remake(headlines, args.out, figures=not args.no_figures)
    except (ValueError, FileNotFoundError, OSError) as e:
        raise SystemExit(f"error: {e}") from None
    minutes = (time.perf_counter() - t0) / 60
    text = remake.table(records)
    atomic_write_text(args.out / "remake.md", text)
    atomic_write_text(args.out / "remake.json", json.dumps(records, indent=1) + "\n")
    print(text)
    counts = {v: sum(r["verdict"] == v for r in records) for v in ("same", "moved", "new")}
    print(f"{len(records)} evaluations in {minutes:.1f} min: {counts['same']} as committed, "
          f"{counts['moved']} moved, {counts['new']} with nothing committed; "
          f"wrote {args.out}/remake.md and remake.json")  # fmt: skip
    moved = [r for r in records if r["verdict"] == "moved"]
    if args.accept:
        from quadteam import manifest

        copied = remake.accept(records, args.out)
        if any(c.resolve().is_relative_to(manifest.ROOT) for c in copied):
            manifest.main()  # results/ changed: its manifest follows
        print(f"accepted: {len(copied)} summaries and tables copied into the committed runs")
        return records
    if moved:
        lines = [
            f"  row {r['row']} {r['run']} {r['tag']}: {'; '.join(r['reasons'])}" for r in moved
        ]
        raise SystemExit(f"error: {len(moved)} numbers moved beyond their intervals:\n"
                         + "\n".join(lines))  # fmt: skip
    return records


if __name__ == "__main__":
    main(sys.argv[1:])
