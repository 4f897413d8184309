"""Reading run directories and plotting them (the notebooks call these)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from quadteam.ppo.runner import CONFIG_FILE, METRICS_FILE


def find_run(run_dir: str | os.PathLike | None = None, root: str = "runs") -> Path:
    """``run_dir``, else ``$QUADTEAM_RUN_DIR``, else the newest run under ``root``."""
    chosen = run_dir or os.environ.get("QUADTEAM_RUN_DIR")
    if chosen:
        path = Path(chosen)
    else:
        runs = sorted(Path(root).glob(f"*/{CONFIG_FILE}"), key=lambda p: p.stat().st_mtime)
        if not runs:
            raise FileNotFoundError(f"no run directory under {root}/: run `make train` first")
        path = runs[-1].parent
    if not (path / CONFIG_FILE).exists():
        raise FileNotFoundError(f"{path} is not a run directory ({CONFIG_FILE} missing)")
    return path


def load_metrics(run_dir: Path) -> dict[str, np.ndarray]:
    """Every scalar metric of ``metrics.jsonl`` as an array over logged iterations."""
    rows = [json.loads(x) for x in (Path(run_dir) / METRICS_FILE).read_text().splitlines() if x]
    keys = sorted({k for r in rows for k, v in r.items() if isinstance(v, int | float)})
    return {k: np.array([r.get(k, np.nan) for r in rows], dtype=float) for k in keys}


def load_evaluations(run_dir: Path) -> list[tuple[dict[str, Any], dict[str, np.ndarray]]]:
    """``(summary, trajectory)`` for every evaluation written under ``run_dir/eval``."""
    out = []
    for summary_path in sorted((Path(run_dir) / "eval").glob("*.json")):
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
        ("policy", ["policy/entropy", "loss/explained_variance"]),
        ("payload", ["payload/forward_speed", "payload/yaw_rate"]),
        ("curriculum level", ["curriculum/level_mean", "curriculum/level_max"]),
    ]
    for i, (title, keys) in enumerate(panels):
        ax = fig.add_subplot(2, 3, i + 1)
        for k in keys:
            if k in metrics:
                ax.plot(steps, metrics[k], label=k.split("/", 1)[1])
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
    knee = traj["joint_angles"][:, 0, :, 2]  # episode 0, every agent, LF KFE
    for a in range(knee.shape[1]):
        ax.plot(t, knee[:, a], label=f"agent {a}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("left-front knee (rad)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig
