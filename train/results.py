"""``make results``: the committed headline evaluations made again and checked.

``python -m train.results [--rows 0 1] [--out runs/remake] [--no-figures]``
re-evaluates every grid of ``results/headlines.toml`` (:mod:`quadteam.remake`)
into ``--out``, prints each fresh number beside the committed one, writes
``OUT/remake.md`` and ``OUT/remake.json``, and either redraws RESULTS.md's
figures in the committed runs (every number as committed) or exits with an
error naming every number that moved beyond its interval or has nothing
committed to compare with, leaving the committed files alone.  ``--accept``
makes the fresh numbers, tables and figures the committed ones.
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
        help="make the fresh numbers the committed ones: copy every fresh summary, "
        "table and figure into its run and rewrite results/MANIFEST.json",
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
    from quadteam import manifest

    def record_manifest(copied):
        if any(c.resolve().is_relative_to(manifest.ROOT) for c in copied):
            manifest.main()  # results/ changed: its manifest follows

    if args.accept:
        copied = remake.accept(records, args.out)
        record_manifest(copied)
        print(f"accepted: {len(copied)} summaries, tables and figures copied into the "
              "committed runs")  # fmt: skip
        return records
    moved = [r for r in records if r["verdict"] == "moved"]
    new = [r for r in records if r["verdict"] == "new"]
    if moved or new:
        lines = [f"  row {r['row']} {r['run']} {r['tag']}: {'; '.join(r['reasons'])}"
                 for r in moved + new]  # fmt: skip
        raise SystemExit(
            f"error: {len(moved)} numbers moved beyond their intervals and {len(new)} have no "
            "committed number to compare with (--accept commits the fresh ones); the "
            "committed figures are left alone:\n" + "\n".join(lines)
        )
    copied = remake.publish(records, args.out)
    record_manifest(copied)
    if copied:
        print(f"redrew {len(copied)} committed figures: {', '.join(map(str, copied))}")
    return records


if __name__ == "__main__":
    main(sys.argv[1:])
