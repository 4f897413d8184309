"""Reading run directories and plotting them (the notebooks call these)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from quadteam.fileio import save_figure
from quadteam.rundir import CONFIG_FILE, METRICS_FILE, metrics_path, read_metrics

REPO = Path(__file__).resolve().parent.parent
"""The repository's root: where ``runs/`` and ``results/`` are, wherever a
notebook or script runs from."""
HEADLINE_RUN = REPO / "results" / "recipe-S0"
"""The committed run shown where no run of one's own exists yet."""


def find_run(
    run_dir: str | os.PathLike | None = None, root: str | os.PathLike | None = None
) -> Path:
    """``run_dir``, else ``$QUADTEAM_RUN_DIR``, else the newest run under ``root``
    (default the repository's ``runs/``), else the committed headline run.

    A relative path is read from the working directory, else from the
    repository's root (a notebook runs in ``notebooks/``).
    """
    chosen = run_dir or os.environ.get("QUADTEAM_RUN_DIR")
    if chosen:
        path = Path(chosen)
        if not path.is_absolute() and not path.exists() and (REPO / path).exists():
            path = REPO / path
    else:
        root = Path(root) if root is not None else REPO / "runs"
        runs = sorted(root.glob(f"*/{CONFIG_FILE}"), key=lambda p: p.stat().st_mtime)
        if runs:
            path = runs[-1].parent
        elif (HEADLINE_RUN / CONFIG_FILE).exists():
            path = HEADLINE_RUN
        else:
            raise FileNotFoundError(f"no run directory under {root}/: run `make train` first")
    if not (path / CONFIG_FILE).exists():
        raise FileNotFoundError(f"{path} is not a run directory ({CONFIG_FILE} missing)")
    return path


def load_metrics(run_dir: Path) -> dict[str, np.ndarray]:
    """Every scalar metric of ``metrics.jsonl`` (or ``.gz``) as an array over logged iterations.

    A torn last line (the run was killed while writing it) is skipped.
    """
    if metrics_path(run_dir) is None:
        raise FileNotFoundError(f"{Path(run_dir) / METRICS_FILE} (or .gz) is missing")
    rows = read_metrics(run_dir)
    keys = sorted({k for r in rows for k, v in r.items() if isinstance(v, int | float)})
    return {k: np.array([r.get(k, np.nan) for r in rows], dtype=float) for k in keys}


def load_evaluations(run_dir: Path) -> list[tuple[dict[str, Any], dict[str, np.ndarray]]]:
    """``(summary, trajectory)`` for every evaluation written under ``run_dir/eval``.

    Summaries whose trajectory file was not kept (a committed run keeps a
    few) are left out.
    """
    out = []
    for summary_path in sorted((Path(run_dir) / "eval").glob("*.json")):
        if not summary_path.with_suffix(".npz").exists():
            continue
        with np.load(summary_path.with_suffix(".npz")) as f:
            traj = {k: f[k] for k in f.files}
        out.append((json.loads(summary_path.read_text()), traj))
    return out


def plot_learning_curves(metrics: dict[str, np.ndarray], fig=None):
    """Return, reward terms, losses, curriculum and throughput against env steps."""
    import matplotlib.pyplot as plt

    fig = fig or plt.figure(figsize=(14, 8))
    steps = metrics["env_steps"]
    panels = [
        ("episode return", ["episode/return"]),
        ("reward terms (weighted, per step)", [k for k in metrics if k.startswith("reward/")]),
        ("losses", ["loss/policy", "loss/value", "loss/approx_kl"]),
        ("policy", ["policy/std", "policy/std_ceiling", "loss/explained_variance"]),
        ("payload", ["payload/forward_speed", "payload/yaw_rate"]),
        ("curriculum level", ["curriculum/level_mean", "curriculum/level_max"])
        if np.nanmax(metrics.get("curriculum/level_max", [0.0])) > 0  # terrain rose
        else ("episodes ended early, per iteration",
              ["event/fall", "event/payload_drop", "event/payload_tilt"]),
    ]  # fmt: skip
    for i, (title, keys) in enumerate(panels):
        ax = fig.add_subplot(2, 3, i + 1)
        for k in keys:
            if k in metrics:
                y = metrics[k]
                if k == "policy/std_ceiling":  # logged as 1e9 while there is none
                    y = np.where(y > 1e8, np.nan, y)
                ax.plot(steps, y, label=k.split("/", 1)[1])
        ax.set_title(title)
        ax.set_xlabel("env steps")
        if len(keys) > 1:
            ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def plot_tracking(summary: dict[str, Any], traj: dict[str, np.ndarray], fig=None):
    """Payload speed and yaw rate against time (paper Figs. 4-7), knee angles (Fig. 8)."""
    import matplotlib.pyplot as plt

    fig = fig or plt.figure(figsize=(14, 3.5))
    dt = float(traj["dt"])
    alive = traj["alive"] > 0
    t = np.arange(alive.shape[0]) * dt
    title = f"{summary['scenario']}, {summary['payload_mass']:g} kg"
    for i, (key, cmd, label) in enumerate(
        [
            ("forward_speed", summary["command"]["forward_speed"], "payload speed (m/s)"),
            ("yaw_rate", summary["command"]["yaw_rate"], "payload yaw rate (rad/s)"),
        ]
    ):
        ax = fig.add_subplot(1, 3, i + 1)
        x = np.where(alive, traj[key], np.nan)
        ax.plot(t, np.nanmean(x, axis=1), label="mean over episodes")
        ax.fill_between(t, np.nanmin(x, axis=1), np.nanmax(x, axis=1), alpha=0.25)
        ax.axhline(cmd, ls="--", c="k", label="command")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(label)
        ax.set_title(title)
        ax.legend(fontsize=7)
    ax = fig.add_subplot(1, 3, 3)
    # Episode 0, every agent's LF KFE, masked after the episode ends (a fall
    # resets the environment and the trace would go on into a new episode).
    knee = np.where(alive[:, 0, None], traj["joint_angles"][:, 0, :, 2], np.nan)
    for a in range(knee.shape[1]):
        ax.plot(t, knee[:, a], label=f"agent {a}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("left-front knee (rad)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def plot_sweep(run_dir: Path, name: str = "sweep", out: Path | None = None) -> Path:
    """The sweep's traces, one line per cell, saved as ``run_dir/sweep/<name>.png``.

    Forward speed against time for straight and terrain runs (Figs. 4, 6, 7),
    and the yaw rate too where a cell commands one (Fig. 5); the mean over the
    cell's episodes, each masked after its end, dashed lines the commands.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    rows = sweep_rows(run_dir, name)
    out = out or run_dir / "sweep" / f"{name}.png"
    if out.exists() and not any((run_dir / "eval" / r["trajectory"]).exists() for r in rows):
        return out  # a committed sweep without its trajectories: its saved figure stands
    turning = any(r["yaw_rate"] != 0 for r in rows)
    fig, axes = plt.subplots(1, 2 if turning else 1, figsize=(12 if turning else 7, 3.8))
    axes = np.atleast_1d(axes)
    teams = len({r.get("num_agents", 4) for r in rows}) > 1
    for r in rows:
        if not (run_dir / "eval" / r["trajectory"]).exists():
            continue  # a committed run keeps the table, not every trajectory
        with np.load(run_dir / "eval" / r["trajectory"]) as f:
            alive = f["alive"] > 0
            t = np.arange(alive.shape[0]) * float(f["dt"])
            # Mean over the episodes still running; nan once none is (every one fell).
            count = alive.sum(axis=1)
            series = {
                k: np.where(count > 0, np.where(alive, f[k], 0.0).sum(axis=1), np.nan)
                / np.maximum(count, 1)
                for k in ("forward_speed", "yaw_rate")
            }
        label = f"{r['payload_mass']:g} kg, {r['forward_speed']:g} m/s"
        if teams:
            label = f"{r.get('num_agents', 4)} robots, {label}"
        if turning:
            label += f", {r['yaw_rate']:g} rad/s"
        for ax, key in zip(axes, ("forward_speed", "yaw_rate"), strict=False):
            (line,) = ax.plot(t, series[key], label=label)
            cmd = r["forward_speed"] if key == "forward_speed" else r["yaw_rate"]
            ax.axhline(cmd, ls="--", lw=0.8, c=line.get_color())
    for ax, ylabel in zip(axes, ("payload forward speed (m/s)", "payload yaw rate (rad/s)"),
                          strict=False):  # fmt: skip
        ax.set_xlabel("time (s)")
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=7)
    fig.suptitle(f"{rows[0]['scenario']}: {run_dir.name}")
    fig.tight_layout()
    save_figure(fig, out, dpi=110)  # atomic: it sits beside the tables, as whole as they are
    plt.close(fig)
    return out


# The columns the notebook prints of each sweep row.
SWEEP_SUMMARY = (
    "num_agents", "payload_mass", "forward_speed", "yaw_rate", "falls", "mean_forward_speed",
    "speed_settling_time", "speed_rms_error", "speed_std", "joint_jerk",
)  # fmt: skip


def sweep_names(run_dir: Path) -> list[str]:
    """Stems of the sweep tables under ``run_dir/sweep``."""
    return sorted(p.stem for p in (Path(run_dir) / "sweep").glob("*.json"))


def sweep_rows(run_dir: Path, name: str) -> list[dict[str, Any]]:
    from quadteam.sweep import read_table

    return read_table(Path(run_dir) / "sweep" / name)


def plot_comparison(out_stem: Path, out: Path | None = None) -> Path:
    """Fig. 8 across runs, saved as ``out_stem.png``: each run's joint jerk and knee
    similarity by layout (a filled marker: no episode fell; hollow: some fell),
    and episode 0's left-front knee angles of each layout's first run whose
    trajectory is kept, masked after the episode ends."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from quadteam import compare

    out_stem = Path(out_stem)
    rows, summary = compare.read(out_stem)
    out = out or Path(out_stem).with_name(Path(out_stem).name + ".png")
    layouts = list(summary)
    fig, axes = plt.subplots(1, 3, figsize=(15, 3.8))
    for ax, key, label in ((axes[0], "joint_jerk", "joint jerk (rad²/s⁶)"),
                           (axes[1], "knee_similarity", "knee similarity")):  # fmt: skip
        for x, layout in enumerate(layouts):
            for r in (r for r in rows if r["layout"] == layout):
                if r.get(key) is None:
                    continue
                walked = r["falls"] == 0
                ax.scatter(x, r[key], s=40, edgecolors=f"C{x}",
                           facecolors=f"C{x}" if walked else "none")  # fmt: skip
                ax.annotate(f"s{r['seed']}", (x, r[key]), xytext=(6, -3),
                            textcoords="offset points", fontsize=7)  # fmt: skip
            mean = summary[layout][key]["mean"]
            if mean is not None:
                ax.hlines(mean, x - 0.25, x + 0.25, colors=f"C{x}")
        ax.set_xticks(range(len(layouts)), layouts)
        ax.set_xlim(-0.6, len(layouts) - 0.4)
        ax.set_ylabel(label)
    axes[0].set_yscale("log")
    _plot_knees(axes[2], rows, layouts)
    fig.suptitle(f"{out_stem.name}: {rows[0]['payload_mass']:g} kg, "
                 f"{rows[0]['forward_speed']:g} m/s, "
                 f"{'mean' if rows[0]['deterministic'] else 'stochastic'} policy")  # fmt: skip
    fig.tight_layout()
    save_figure(fig, out, dpi=110)
    plt.close(fig)
    return out


def _plot_knees(ax, rows: list[dict], layouts: list[str]) -> None:
    """Episode 0's left-front knee angle of every robot, for each layout's first
    run whose trajectory is kept (masked after the episode ends)."""
    for x, layout in enumerate(layouts):
        for r in (r for r in rows if r["layout"] == layout):
            path = Path(r.get("eval_dir") or Path(r["run"]) / "eval") / r["trajectory"]
            if not path.exists():
                continue
            with np.load(path) as f:
                alive = f["alive"][:, 0] > 0
                t = np.arange(alive.shape[0]) * float(f["dt"])
                knee = np.where(alive[:, None], f["joint_angles"][:, 0, :, 2], np.nan)
            for a in range(knee.shape[1]):
                ax.plot(t, knee[:, a], c=f"C{x}", lw=0.8, alpha=0.5 + 0.5 * (a == 0),
                        label=f"{layout} s{r['seed']}" if a == 0 else None)  # fmt: skip
            break
    ax.set_xlabel("time (s)")
    ax.set_ylabel("left-front knee (rad), every agent")
    if ax.lines:
        ax.legend(fontsize=7)
