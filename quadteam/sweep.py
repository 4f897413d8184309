"""A trained run evaluated over a grid of payload masses and commands: one table.

``sweep(run_dir, SweepConfig(masses=(5, 8, 10, 30), speeds=(0.75,)))``
evaluates the run's policy deterministically at every (mass, speed, yaw
rate) of the grid (:func:`quadteam.evaluate.evaluate`, which also writes
each trajectory under ``run_dir/eval``) and writes one row per cell to
``run_dir/sweep/<name>.csv`` and ``.json``; :func:`quadteam.results.plot_sweep`
draws the figure beside them.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import json
from pathlib import Path

from quadteam.evaluate import EvalConfig, evaluate, speed_text, writable_dir
from quadteam.fileio import atomic_write_text

COLUMNS = (
    "scenario", "backend", "trained_backend", "deterministic", "payload_mass", "forward_speed",
    "yaw_rate", "zscale", "joint_noise", "push_speed", "obs_noise_scale", "ground_friction",
    "payload_com_offset",
    "episodes", "falls", "payload_drops", "mean_forward_speed", "mean_yaw_rate",
    "speed_settling_time", "speed_settled", "speed_rms_error", "speed_std",
    "yaw_rate_settling_time", "yaw_rate_settled", "yaw_rate_rms_error", "joint_jerk",
    "knee_similarity", "trajectory",
)  # fmt: skip


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """The grid; ``None`` in a list means the run's own value."""

    masses: tuple[float, ...] = (8.0,)
    """Payload masses (kg)."""
    speeds: tuple[float | None, ...] = (None,)
    """Commanded forward speeds (m/s); None: the middle of the run's range."""
    yaw_rates: tuple[float | None, ...] = (None,)
    """Commanded yaw rates (rad/s); None: the middle of the run's range."""
    scenario: str | None = None
    level: int | None = None
    episodes: int = 16
    seed: int = 0
    backend: str = "auto"
    deterministic: bool = True
    """Act with the policy's mean (False: sample its noise)."""
    joint_noise: float = EvalConfig.joint_noise
    """Joint-angle noise at each episode's start (rad; :class:`EvalConfig`)."""
    push_speed: float = EvalConfig.push_speed
    """Payload kicks (m/s) every ``push_every_s`` (:class:`EvalConfig`)."""
    push_every_s: float = EvalConfig.push_every_s
    obs_noise_scale: float = EvalConfig.obs_noise_scale
    """Sensor noise, a multiple of the reference (:class:`EvalConfig`)."""
    ground_friction: float | None = EvalConfig.ground_friction
    """Terrain-foot friction (:class:`EvalConfig`)."""
    payload_com_offset: float = EvalConfig.payload_com_offset
    """The payload's centre-of-mass offset (m; :class:`EvalConfig`)."""
    name: str = "sweep"
    """File stem of the table under ``run_dir/sweep/``."""

    def __post_init__(self):
        for field in ("masses", "speeds", "yaw_rates"):
            if not getattr(self, field):
                raise ValueError(f"{field} needs at least one value")
        if any(m is None or not m > 0 for m in self.masses):
            raise ValueError(f"masses={self.masses} must all be positive")
        if not self.name or "/" in self.name or "\\" in self.name or self.name.startswith("."):
            raise ValueError(
                f"name={self.name!r} must be a plain file stem (no '/', not starting with '.')"
            )


def row(summary: dict) -> dict:
    """One table row from an evaluation summary."""
    m = summary["metrics"]
    return {
        "scenario": summary["scenario"],
        "backend": summary["backend"],
        "trained_backend": summary["trained_backend"],
        "deterministic": summary["deterministic"],
        "payload_mass": summary["payload_mass"],
        "forward_speed": summary["command"]["forward_speed"],
        "yaw_rate": summary["command"]["yaw_rate"],
        "zscale": summary["zscale"],
        "joint_noise": summary.get("joint_noise", 0.0),  # older summaries had none
        "push_speed": summary.get("push_speed", 0.0),
        "obs_noise_scale": summary.get("obs_noise_scale", 0.0),
        "ground_friction": summary.get("ground_friction"),
        "payload_com_offset": summary.get("payload_com_offset", 0.0),
        "episodes": summary["episodes"],
        "falls": summary["falls"],
        "payload_drops": summary["events"].get("event/payload_drop", 0),
        "mean_forward_speed": summary["mean_forward_speed"],
        "mean_yaw_rate": summary["mean_yaw_rate"],
        **{k: m[k] for k in COLUMNS if k in m},
        "trajectory": summary["trajectory"],
    }


def sweep(run_dir: Path, sc: SweepConfig, progress=print, out: Path | None = None) -> list[dict]:
    """Evaluates every cell of the grid; writes and returns the table's rows.

    Under ``out`` (default ``run_dir``), laid out as a run's: the table in
    ``out/sweep/``, each cell's evaluation in ``out/eval/``.
    """
    run_dir = Path(run_dir)
    out = Path(out) if out is not None else run_dir
    writable_dir(out / "sweep")
    cells = list(itertools.product(sc.masses, sc.speeds, sc.yaw_rates))
    # Every cell checked before the first is evaluated: a bad one loses no work.
    configs = [
        EvalConfig(
            scenario=sc.scenario,
            payload_mass=mass,
            forward_speed=speed,
            yaw_rate=yaw,
            level=sc.level,
            episodes=sc.episodes,
            seed=sc.seed,
            backend=sc.backend,
            deterministic=sc.deterministic,
            joint_noise=sc.joint_noise,
            push_speed=sc.push_speed,
            push_every_s=sc.push_every_s,
            obs_noise_scale=sc.obs_noise_scale,
            ground_friction=sc.ground_friction,
            payload_com_offset=sc.payload_com_offset,
        )  # fmt: skip
        for mass, speed, yaw in cells
    ]
    rows = []
    for i, ec in enumerate(configs, 1):
        summary = evaluate(run_dir, ec, video=False, out_dir=out / "eval")
        rows.append(row(summary))
        r = rows[-1]
        progress(
            f"[{i}/{len(cells)}] {ec.payload_mass:g} kg, {r['forward_speed']:g} m/s, "
            f"{r['yaw_rate']:g} rad/s: speed {speed_text(r['mean_forward_speed'])}, "
            f"falls {r['falls']}/{r['episodes']}"
        )
    write_table(out / "sweep" / sc.name, rows)
    return rows


def write_table(stem: Path, rows: list[dict], columns: tuple[str, ...] = COLUMNS) -> None:
    """``stem.csv`` (``columns``) and ``stem.json`` (whole rows), each written atomically."""
    stem.parent.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    # with_name, not with_suffix: a stem may hold dots of its own ("v0.5").
    atomic_write_text(stem.with_name(stem.name + ".csv"), buf.getvalue())
    atomic_write_text(stem.with_name(stem.name + ".json"), json.dumps(rows, indent=2) + "\n")


def read_table(stem: Path) -> list[dict]:
    stem = Path(stem)
    return json.loads(stem.with_name(stem.name + ".json").read_text())
