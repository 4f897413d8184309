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

from quadteam import rundir
from quadteam.evaluate import EvalConfig, eval_scenario, evaluate, speed_text, writable_dir
from quadteam.fileio import atomic_write_text

COLUMNS = (
    "scenario", "backend", "trained_backend", "deterministic", "num_agents", "payload_mass",
    "forward_speed",
    "yaw_rate", "zscale", "joint_noise", "push_speed", "obs_noise_scale", "ground_friction",
    "payload_com_offset", "action_delay",
    "episodes", "falls", "payload_drops", "mean_forward_speed", "mean_yaw_rate",
    "speed_settling_time", "speed_settled", "speed_rms_error", "speed_std",
    "yaw_rate_settling_time", "yaw_rate_settled", "yaw_rate_rms_error", "joint_jerk",
    "knee_similarity", "trajectory",
)  # fmt: skip


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """The grid, and how each of its evaluations rolls out.

    ``None`` in a list means the run's own value.  ``rollout`` is every
    cell's :class:`EvalConfig` but for the three quantities the grid sets
    (scenario, terrain level, starts, seed, backend, perturbations: one
    place, the evaluation's own fields, for ``train.evaluate`` and
    ``train.sweep`` alike).
    """

    masses: tuple[float, ...] | None = None
    """Payload masses (kg); None: 8 (the paper's), or ``mass_per_robot``'s."""
    speeds: tuple[float | None, ...] = (None,)
    """Commanded forward speeds (m/s); None: the middle of the run's range."""
    yaw_rates: tuple[float | None, ...] = (None,)
    """Commanded yaw rates (rad/s); None: the middle of the run's range."""
    num_agents: tuple[int | None, ...] = (None,)
    """Team sizes; None: the run's (another needs a policy for any team)."""
    mass_per_robot: float | None = None
    """Instead of ``masses``: each cell's payload is this many kg per robot of
    its team (2.0: the paper's 8 kg for four robots), so that every team
    carries the same share; ``num_agents`` must then name every size."""
    rollout: EvalConfig = EvalConfig()
    """Every cell's evaluation, its mass and command set by the grid."""
    name: str = "sweep"
    """File stem of the table under ``run_dir/sweep/``."""

    def __post_init__(self):
        if self.mass_per_robot is not None:
            if not self.mass_per_robot > 0:
                raise ValueError(f"mass_per_robot={self.mass_per_robot} must be positive")
            if self.masses is not None or None in self.num_agents:
                raise ValueError("mass_per_robot sets each cell's mass from its team size: give "
                                 "num_agents for every cell and no masses")  # fmt: skip
        elif self.masses is None:
            object.__setattr__(self, "masses", (8.0,))
        masses = ("masses",) if self.masses is not None else ()  # None: mass_per_robot's
        for field in ("speeds", "yaw_rates", "num_agents", *masses):
            if not getattr(self, field):
                raise ValueError(f"{field} needs at least one value")
        if self.masses is not None and any(m is None or not m > 0 for m in self.masses):
            raise ValueError(f"masses={self.masses} must all be positive")
        if self.rollout.num_agents is not None:
            raise ValueError("rollout.num_agents is the grid's to set (num_agents)")
        if not self.name or "/" in self.name or "\\" in self.name or self.name.startswith("."):
            raise ValueError(
                f"name={self.name!r} must be a plain file stem (no '/', not starting with '.')"
            )
        set_by_grid = [f for f in ("payload_mass", "forward_speed", "yaw_rate")
                       if getattr(self.rollout, f) is not None]  # fmt: skip
        if set_by_grid:
            raise ValueError(f"rollout.{set_by_grid[0]} is the grid's to set (masses, speeds, "
                             "yaw_rates), not the rollout's")  # fmt: skip

    def cells(self) -> list[EvalConfig]:
        """One evaluation per (team size, mass, speed, yaw rate) of the grid, in order;
        each is checked as it is made, before the first is evaluated."""
        cells = []
        masses = (None,) if self.mass_per_robot is not None else self.masses
        for n, m, v, w in itertools.product(self.num_agents, masses, self.speeds, self.yaw_rates):
            if self.mass_per_robot is not None:
                m = round(self.mass_per_robot * n, 6)
            cells.append(dataclasses.replace(self.rollout, payload_mass=m, forward_speed=v,
                                             yaw_rate=w, num_agents=n))  # fmt: skip
        return cells


def row(summary: dict) -> dict:
    """One table row from an evaluation summary."""
    m = summary["metrics"]
    return {
        "scenario": summary["scenario"],
        "backend": summary["backend"],
        "trained_backend": summary["trained_backend"],
        "deterministic": summary["deterministic"],
        "num_agents": summary.get("num_agents", 4),  # older summaries: the paper's four
        "payload_mass": summary["payload_mass"],
        "forward_speed": summary["command"]["forward_speed"],
        "yaw_rate": summary["command"]["yaw_rate"],
        "zscale": summary["zscale"],
        "joint_noise": summary.get("joint_noise", 0.0),  # older summaries had none
        "push_speed": summary.get("push_speed", 0.0),
        "obs_noise_scale": summary.get("obs_noise_scale", 0.0),
        "ground_friction": summary.get("ground_friction"),
        "payload_com_offset": summary.get("payload_com_offset", 0.0),
        "action_delay": summary.get("action_delay", 0),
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

    Under ``out`` (default ``run_dir``; for a run committed under results/,
    ``runs/results/<run>``: :func:`rundir.output_root`), laid out as a run's:
    the table in ``out/sweep/``, each cell's evaluation in ``out/eval/``.
    """
    run_dir = Path(run_dir)
    rundir.check_run(run_dir)
    out = Path(out) if out is not None else rundir.output_root(run_dir)
    configs = sc.cells()
    for ec in configs:  # every cell's world checked before the first is evaluated
        eval_scenario(run_dir, ec)
    writable_dir(out / "sweep")  # a refused sweep leaves no folder behind
    rows = []
    for i, ec in enumerate(configs, 1):
        summary = evaluate(run_dir, ec, video=False, out_dir=out / "eval")
        rows.append(row(summary))
        r = rows[-1]
        team = f"{r['num_agents']} robots, " if len(sc.num_agents) > 1 else ""
        progress(
            f"[{i}/{len(configs)}] {team}{ec.payload_mass:g} kg, {r['forward_speed']:g} m/s, "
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
