"""``make results``: the committed headline evaluations made again, and checked.

``results/headlines.toml`` lists them: each ``[[headline]]`` a grid of
deterministic evaluations of committed policies (the flags of
``train.sweep``), one row of RESULTS.md's table.  :func:`remake` runs every
grid into a scratch folder (``runs/remake/`` by default, never the
committed run), compares every fresh summary with the committed number of
the same evaluation (same tag: scenario, mass, command, backend, starts,
seed) and redraws the figures RESULTS.md shows from the fresh trajectories.
The committed runs change only when every number of a run came out as
committed (its figures are replaced: :func:`publish`) or when the fresh
numbers are accepted (:func:`accept`: summaries, tables and figures).

A number has moved when the fresh and committed fall counts differ beyond
what the draw of the starts explains (Fisher's exact test at the 5 % level),
or the mean payload speed (or yaw rate, on a
turning command) over seconds 2-4 differs by more than
:data:`SPEED_TOLERANCE` (:data:`YAW_TOLERANCE`).  The evaluation is
deterministic for a given code, seed and machine; the tolerances absorb
what another machine's floating point may change (a fall, or a few mm/s).
"""

from __future__ import annotations

import dataclasses
import json
import time
import tomllib
from pathlib import Path
from typing import Any

from quadteam.fileio import atomic_write_bytes, atomic_write_text

REPO = Path(__file__).resolve().parent.parent
HEADLINES = REPO / "results" / "headlines.toml"
SPEED_TOLERANCE = 0.02
"""m/s: how far a mean payload speed may move and still count as the same."""
YAW_TOLERANCE = 0.02
"""rad/s: the same for a mean yaw rate."""
FALLS_SIGNIFICANCE = 0.05
"""Two fall counts differ when Fisher's exact test gives a p-value below this."""

_GRID_KEYS = (
    "masses",
    "speeds",
    "yaw_rates",
    "num_agents",
    "mass_per_robot",
    "name",
)  # SweepConfig's
_ROLLOUT_KEYS = ("level", "episodes", "seed", "backend")  # each cell's EvalConfig


@dataclasses.dataclass(frozen=True)
class Headline:
    """One row's evaluations: ``runs`` each evaluated over ``grid`` (SweepConfig's fields)."""

    row: str
    what: str
    runs: tuple[str, ...]
    grid: dict[str, Any]
    """:class:`quadteam.sweep.SweepConfig`'s fields, ``rollout`` an EvalConfig."""
    figure: bool = False
    curves: bool = False


def load_headlines(path: Path = HEADLINES) -> list[Headline]:
    """The headline list; a bad key or value is a ValueError naming the file and entry."""
    from quadteam.evaluate import EvalConfig
    from quadteam.sweep import SweepConfig

    path = Path(path)
    try:
        tree = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ValueError(f"{path}: {e}") from None
    entries = tree.get("headline")
    if not isinstance(entries, list) or not entries:
        raise ValueError(f"{path}: no [[headline]] entries")
    out = []
    for i, entry in enumerate(entries):
        where = f"{path.name} [[headline]] {i} (row {entry.get('row', '?')})"
        known = {"row", "what", "runs", "figure", "curves", *_GRID_KEYS, *_ROLLOUT_KEYS}
        unknown = sorted(set(entry) - known)
        if unknown:
            raise ValueError(
                f"{where}: unknown key {unknown[0]!r} (known: {', '.join(sorted(known))})"
            )
        runs = entry.get("runs")
        if not runs or not all(isinstance(r, str) for r in runs):
            raise ValueError(f"{where}: 'runs' must list run directories")
        grid = {k: entry[k] for k in _GRID_KEYS if k in entry}
        for k in ("masses", "speeds", "yaw_rates"):
            if k in grid:
                grid[k] = tuple(float(x) for x in grid[k])
        if "num_agents" in grid:
            grid["num_agents"] = tuple(int(x) for x in grid["num_agents"])
        try:
            grid["rollout"] = EvalConfig(**{k: entry[k] for k in _ROLLOUT_KEYS if k in entry})
            SweepConfig(**grid)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{where}: {e}") from None
        row, what = str(entry.get("row", i)), str(entry.get("what", ""))
        flags = bool(entry.get("figure")), bool(entry.get("curves"))
        out.append(Headline(row, what, tuple(runs), grid, *flags))
    return out


def committed(run_dir: Path, tag: str) -> dict[str, Any] | None:
    """The committed numbers of evaluation ``tag`` of ``run_dir``: its summary
    (``eval/<tag>.json``), else the row of a committed sweep table that holds it."""
    path = run_dir / "eval" / f"{tag}.json"
    if path.is_file():
        s = json.loads(path.read_text())
        return {"falls": s["falls"], "episodes": s["episodes"], "source": str(path),
                "mean_forward_speed": s["mean_forward_speed"],
                "mean_yaw_rate": s["mean_yaw_rate"]}  # fmt: skip
    for table in sorted((run_dir / "sweep").glob("*.json")):
        for r in json.loads(table.read_text()):
            if isinstance(r, dict) and r.get("trajectory") == f"{tag}.npz":
                return {**{k: r[k] for k in ("falls", "episodes", "mean_forward_speed",
                                             "mean_yaw_rate")}, "source": str(table)}  # fmt: skip
    return None


def compare(fresh: dict[str, Any], old: dict[str, Any] | None) -> tuple[str, list[str]]:
    """``("same" | "moved" | "new", reasons)``: a fresh sweep row against the committed one.

    The fall counts have moved when they differ beyond what the draw of the
    starts explains: Fisher's exact test of the two counts at the 5 % level
    (0 against 1 of 64 is the same; 1 against 8, or 0 against 6, of 64 has moved).  The mean
    speed (and the yaw rate on a turning command) must lie within the
    tolerance.
    """
    if old is None:
        return "new", ["nothing committed to compare with"]
    reasons = []
    p = falls_differ(fresh["falls"], fresh["episodes"], int(old["falls"]), int(old["episodes"]))
    if p < FALLS_SIGNIFICANCE:
        was = f"{old['falls']}/{old['episodes']}"
        reasons.append(f"falls {fresh['falls']}/{fresh['episodes']} against the committed "
                       f"{was} (Fisher's exact p = {p:.3f})")  # fmt: skip
    checks = [("mean_forward_speed", SPEED_TOLERANCE, "m/s")]
    if fresh["yaw_rate"] != 0:
        checks.append(("mean_yaw_rate", YAW_TOLERANCE, "rad/s"))
    for key, tol, unit in checks:
        a, b = fresh[key], old[key]
        if (a is None) != (b is None) or (a is not None and abs(a - b) > tol):
            reasons.append(f"{key} {_num(a)} against the committed {_num(b)} {unit} "
                           f"(tolerance {tol:g})")  # fmt: skip
    return ("moved" if reasons else "same"), reasons


def falls_differ(falls: int, episodes: int, old_falls: int, old_episodes: int) -> float:
    """Fisher's exact two-sided p-value that two fall counts come from one fall rate."""
    from scipy.stats import fisher_exact

    table = [[falls, episodes - falls], [old_falls, old_episodes - old_falls]]
    return float(fisher_exact(table)[1])


def _num(x) -> str:
    return "none" if x is None else f"{x:.3f}"


def _run_dir(run: str) -> Path:
    return REPO / run if not Path(run).is_absolute() else Path(run)


def remake(
    headlines: list[Headline], out: Path, figures: bool = True, progress=print
) -> list[dict[str, Any]]:  # fmt: skip
    """Evaluates every headline's grid into ``out/<run>/`` and compares; returns one
    record per evaluation (row, run, cell, fresh and committed numbers, verdict).

    Nothing committed is written here: the figures are drawn into ``out``
    too (:func:`publish` and :func:`accept` copy what may be kept).
    """
    from quadteam import results
    from quadteam.sweep import SweepConfig, sweep

    out = Path(out)
    if out.resolve().is_relative_to((REPO / "results").resolve()):
        raise ValueError(f"--out {out} lies inside results/: the fresh evaluations go beside "
                         "the committed ones, not over them (default runs/remake)")  # fmt: skip
    names = [_run_dir(r).name for h in headlines for r in h.runs]
    if len(set(names)) != len(set(r for h in headlines for r in h.runs)):
        raise ValueError("two runs of the list share a folder name; their evaluations would "
                         "meet in one scratch folder")  # fmt: skip
    records = []
    for h in headlines:
        name = h.grid.get("name", "sweep")
        for run in h.runs:
            run_dir = _run_dir(run)
            if not (run_dir / "policy.npz").is_file():
                raise ValueError(f"row {h.row}: {run} holds no policy.npz")
            scratch = out / run_dir.name
            progress(f"row {h.row}: {h.what} -- {run}")
            t0 = time.perf_counter()
            rows = sweep(run_dir, SweepConfig(**h.grid), progress=lambda m: progress(f"  {m}"),
                         out=scratch)  # fmt: skip
            drawn = []
            if figures and h.figure:
                drawn.append(str(results.plot_sweep(scratch, name)))
            if figures and h.curves and run == h.runs[0]:
                drawn.append(str(_draw_curves(run_dir, scratch)))
            for r in rows:
                tag = r["trajectory"].removesuffix(".npz")
                old = committed(run_dir, tag)
                verdict, reasons = compare(r, old)
                records.append({
                    "row": h.row, "run": run, "tag": tag, "table": name, "figures": drawn,
                    "verdict": verdict, "reasons": reasons,
                    "falls": r["falls"], "episodes": r["episodes"],
                    "mean_forward_speed": r["mean_forward_speed"],
                    "mean_yaw_rate": r["mean_yaw_rate"],
                    "committed": old, "seconds": round(time.perf_counter() - t0, 1),
                })  # fmt: skip
                if verdict != "same":
                    progress(f"  {verdict}: {tag}: {'; '.join(reasons)}")
    return records


def _committed_path(run: str, scratch: Path, drawn: Path) -> Path:
    return _run_dir(run) / Path(drawn).relative_to(scratch)


def publish(records: list[dict[str, Any]], out: Path) -> list[Path]:
    """Copies the redrawn figures into the committed runs, for the runs whose
    every number came out as committed (their figures show the same numbers)."""
    copied = []
    for run in dict.fromkeys(r["run"] for r in records):
        mine = [r for r in records if r["run"] == run]
        if any(r["verdict"] != "same" for r in mine):
            continue
        scratch = Path(out) / _run_dir(run).name
        for drawn in dict.fromkeys(f for r in mine for f in r["figures"]):
            dest = _committed_path(run, scratch, Path(drawn))
            atomic_write_bytes(dest, Path(drawn).read_bytes())  # never half a figure
            copied.append(dest)
    return copied


def accept(records: list[dict[str, Any]], out: Path) -> list[Path]:
    """Makes the fresh numbers the committed ones: each record's summary
    (``eval/<tag>.json``, its paths made the repository's), the tables and
    the figures these headlines made are copied into the committed runs (no
    trajectory: they are never kept)."""
    copied = []
    for run in dict.fromkeys(r["run"] for r in records):
        mine = [r for r in records if r["run"] == run]
        run_dir, scratch = _run_dir(run), Path(out) / _run_dir(run).name
        for r in mine:
            summary = json.loads((scratch / "eval" / f"{r['tag']}.json").read_text())
            summary.update(run_dir=run, out_dir=f"{run}/eval")  # no machine's paths
            dest = run_dir / "eval" / f"{r['tag']}.json"
            dest.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(dest, json.dumps(summary, indent=2) + "\n")
            copied.append(dest)
        names = dict.fromkeys(r["table"] for r in mine)
        tables = [scratch / "sweep" / f"{n}{ext}" for n in names for ext in (".json", ".csv")]
        figures = [Path(f) for f in dict.fromkeys(f for r in mine for f in r["figures"])]
        for src in tables + figures:
            dest = _committed_path(run, scratch, src)
            dest.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(dest, src.read_bytes())
            copied.append(dest)
    return copied


def _draw_curves(run_dir: Path, out: Path) -> Path:
    """``out/learning_curves.png`` from ``run_dir``'s metrics (980 x 560 px, as committed)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from quadteam import results
    from quadteam.fileio import save_figure

    fig = results.plot_learning_curves(results.load_metrics(run_dir))
    out = Path(out) / "learning_curves.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, out, dpi=70)
    plt.close(fig)
    return out


def table(records: list[dict[str, Any]]) -> str:
    """The records as a Markdown table: committed and fresh numbers side by side."""
    lines = ["| row | run | evaluation | committed falls, speed | now | verdict |",
             "| --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    for r in records:
        old = r["committed"]
        was = "-" if old is None else (f"{old['falls']}/{old['episodes']}, "
                                       f"{_num(old['mean_forward_speed'])}")  # fmt: skip
        now = f"{r['falls']}/{r['episodes']}, {_num(r['mean_forward_speed'])}"
        lines.append(f"| {r['row']} | {Path(r['run']).name} | {r['tag']} | {was} | {now} | "
                     f"{r['verdict']} |")  # fmt: skip
    return "\n".join(lines) + "\n"
