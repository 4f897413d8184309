"""Several runs evaluated at one test point and compared by layout (Fig. 8).

``compare([run, ...], EvalConfig(payload_mass=8, forward_speed=0.75))``
evaluates each run's final policy (:func:`quadteam.evaluate.evaluate`, which
writes the trajectory under that run's ``eval/``), makes one row per run
(its layout, seed and training budget beside the evaluation's numbers: the
run's own ``env_steps`` and, for a run fine-tuned from another, the whole
``total_env_steps`` back to training from scratch) and
one summary per layout over its runs (mean, standard deviation, min and max
over seeds of the joint jerk, knee similarity, falls and speed).  The paper's
Fig. 8 claim, decentralized policies move more smoothly than a centralized
one, is read from the summaries' ``joint_jerk``.

Only the smoothness of a run whose policy walks says something about its
gait: a falling robot's joints jerk.  Each row keeps ``falls``, and each
summary counts the runs whose episodes all survived (``walking_runs``) and
averages the jerk over those as well (``joint_jerk_walking``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from quadteam import rundir
from quadteam.evaluate import EvalConfig, evaluate, speed_text, writable_dir
from quadteam.fileio import atomic_write_text
from quadteam.sweep import COLUMNS as SWEEP_COLUMNS
from quadteam.sweep import row as sweep_row
from quadteam.sweep import write_table

COLUMNS = ("run", "layout", "seed", "iteration", "env_steps", "total_env_steps", *SWEEP_COLUMNS)
# The numbers each layout's summary aggregates over its runs.
AGGREGATED = ("joint_jerk", "knee_similarity", "falls", "mean_forward_speed", "speed_rms_error")


def total_env_steps(run_dir: Path, own: int | None, _depth: int = 0) -> int | None:
    """The policy's whole budget: the run's own ``env_steps`` plus, for a run
    fine-tuned with ``--init-from``, its source's (from ``init_from.json``,
    followed back through sources that were themselves fine-tuned, where
    their directories are still where the record says).  None if unknown."""
    record = Path(run_dir) / rundir.INIT_FILE
    if own is None or not record.is_file():
        return own
    try:
        info = json.loads(record.read_text())
        source, source_dir = info["source_env_steps"], Path(info["policy"]).parent
    except (OSError, ValueError, KeyError, TypeError):
        return None  # a record that says nothing usable: the budget is not known
    if source is None:
        return None
    if _depth < 16 and (source_dir / rundir.INIT_FILE).is_file():
        before = total_env_steps(source_dir, source, _depth + 1)  # source counts its own only
        return None if before is None else own + before
    return own + source


def run_row(run_dir: Path, summary: dict) -> dict:
    """One table row: the run, its layout, seed and budget, and its evaluation."""
    _, train_cfg = rundir.load_config(run_dir)
    iteration = env_steps = None
    try:
        rows = rundir.read_metrics(run_dir)
    except (OSError, ValueError) as e:  # the evaluation still stands; the budget is unknown
        print(f"warning: {run_dir}: no iteration or env-step count ({e})", flush=True)
        rows = []
    if rows:
        iteration, env_steps = rows[-1].get("iteration"), rows[-1].get("env_steps")
    return {
        "run": str(run_dir),
        "layout": train_cfg.layout,
        "seed": train_cfg.seed,
        "iteration": iteration,
        "env_steps": env_steps,
        "total_env_steps": total_env_steps(run_dir, env_steps),
        **sweep_row(summary),
    }


def _stats(values: list) -> dict[str, float | None]:
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], float)
    if not x.size:
        return {"mean": None, "std": None, "min": None, "max": None, "n": 0}
    return {"mean": float(x.mean()), "std": float(x.std()), "min": float(x.min()),
            "max": float(x.max()), "n": int(x.size)}  # fmt: skip


def summarize(rows: list[dict]) -> dict[str, dict[str, Any]]:
    """Per layout (in the order first seen): its runs' seeds and budgets, and the
    mean / std / min / max over runs of each :data:`AGGREGATED` number.

    ``joint_jerk_walking`` aggregates the jerk over the runs with no fall only
    (a falling robot's joints jerk whatever the gait was).
    """
    out: dict[str, dict[str, Any]] = {}
    for layout in dict.fromkeys(r["layout"] for r in rows):
        mine = [r for r in rows if r["layout"] == layout]
        walking = [r for r in mine if r["falls"] == 0]
        out[layout] = {
            "runs": len(mine),
            "seeds": [r["seed"] for r in mine],
            "env_steps": [r["env_steps"] for r in mine],
            "total_env_steps": [r.get("total_env_steps") for r in mine],
            "walking_runs": len(walking),
            **{k: _stats([r.get(k) for r in mine]) for k in AGGREGATED},
            "joint_jerk_walking": _stats([r.get("joint_jerk") for r in walking]),
        }
    return out


def check_runs(run_dirs: list[Path]) -> None:
    """Each of ``run_dirs`` a run with its policy, or one line on the first that is not."""
    if not run_dirs:
        raise ValueError("compare needs at least one run directory")
    for d in run_dirs:
        rundir.check_run(Path(d))


def compare(
    run_dirs: list[Path], ec: EvalConfig, out_stem: Path, progress=print
) -> tuple[list[dict], dict]:
    """Evaluates every run at ``ec``; writes ``out_stem``.csv/.json (one row per run)
    and ``out_stem``-summary.json (per layout); returns both."""
    check_runs(run_dirs)  # every run is readable before any is evaluated
    writable_dir(Path(out_stem).parent)  # before the evaluations, which a refusal would lose
    rows = []
    for i, d in enumerate(run_dirs, 1):
        # Each run's own eval/ (a committed run's: runs/results/<run>/eval).
        summary = evaluate(Path(d), ec, video=False)
        rows.append({**run_row(Path(d), summary), "eval_dir": summary["out_dir"]})
        r = rows[-1]
        jerk = "-" if r["joint_jerk"] is None else f"{r['joint_jerk']:.3g}"
        progress(
            f"[{i}/{len(run_dirs)}] {d}: {r['layout']} seed {r['seed']}, falls "
            f"{r['falls']}/{r['episodes']}, {speed_text(r['mean_forward_speed'])}, "
            f"joint jerk {jerk}"
        )
    out_stem = Path(out_stem)
    write_table(out_stem, rows, columns=COLUMNS)
    summary = summarize(rows)
    atomic_write_text(
        out_stem.with_name(out_stem.name + "-summary.json"), json.dumps(summary, indent=2) + "\n"
    )
    return rows, summary


def read(out_stem: Path) -> tuple[list[dict], dict]:
    """The rows and the per-layout summary a :func:`compare` wrote."""
    out_stem = Path(out_stem)
    rows = json.loads(out_stem.with_name(out_stem.name + ".json").read_text())
    summary = json.loads(out_stem.with_name(out_stem.name + "-summary.json").read_text())
    return rows, summary
