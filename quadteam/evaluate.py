"""Deterministic evaluation of a trained run: trajectories, a summary and a video.

The policy acts with its Gaussian's mean (``deterministic=False``: samples
its noise, as in training).  Every episode runs the full episode length;
once an episode ends (a fall, a dropped payload) its later steps are masked
out.  Written to ``<run_dir>/eval/<tag>.npz`` (payload
forward speed and yaw rate ``[T, N]``, each agent's joint angles
``[T, N, A, 12]``, ``alive [T, N]``), ``<tag>.json`` (the summary) and
``<tag>.mp4`` or ``.gif`` (episode 0, when an OpenGL backend exists).
"""

from __future__ import annotations

import collections
import dataclasses
import json
import os
import weakref
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jp
import mujoco
import numpy as np

from quadteam import metrics, physics, rewards, rundir, spatial
from quadteam.choices import EVAL_JOINT_NOISE
from quadteam.config import (
    COMMAND_LIMITS,
    MAX_ACTION_DELAY,
    REFERENCE_OBS_NOISE,
    load_scenario,
    override_scenario,
)
from quadteam.env import TeamEnv, shared_env
from quadteam.fileio import atomic_path, atomic_savez_compressed, atomic_write_text
from quadteam.networks import LAYOUT_REGISTRY, make_networks, make_policy
from quadteam.normalizer import preprocessor
from quadteam.randomize import QUANTITIES
from quadteam.scene import MAX_AGENTS, MAX_PAYLOAD_MASS, MIN_AGENTS


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """What to evaluate: scenario, payload and a fixed command."""

    scenario: str | None = None
    """Scenario name; default the run's own."""
    payload_mass: float | None = None
    """Payload mass (kg); default the run's."""
    forward_speed: float | None = None
    """Commanded payload speed (m/s); default the middle of the run's range."""
    yaw_rate: float | None = None
    """Commanded yaw rate (rad/s); default the middle of the run's range."""
    level: int | None = None
    """Terrain level (zScale = level * 0.05); default the top level the scenario holds."""
    episodes: int = 16
    seed: int = 0
    window: tuple[float, float] = (2.0, 4.0)
    """Seconds over which the mean forward speed is taken."""
    deterministic: bool = True
    """Act with the Gaussian's mean (the paper's figures); False samples the
    policy's noise as in training."""
    backend: str = "auto"
    """Physics to evaluate under, whichever trained the policy (sim-to-sim):
    ``mjx``, ``mujoco`` or ``auto`` (see :mod:`quadteam.physics`)."""
    terrain_seed: int | None = None
    """Seed of the terrain stack (``TerrainConfig.seed``); default the run's.
    Another seed draws terrains the policy never saw, at the same zScale."""
    joint_noise: float = EVAL_JOINT_NOISE
    """Half-width (rad) of the uniform draw added to every joint angle at each
    episode's start (``ScenarioConfig.reset_joint_noise``), so that the
    episodes of a deterministic policy differ; 0 repeats one episode on flat
    ground."""

    push_speed: float = 0.0
    """A horizontal kick of this speed (m/s) on the payload every
    ``push_every_s`` seconds, a random direction each (0: none; see
    :class:`quadteam.config.PushConfig`)."""
    push_every_s: float = 3.0
    obs_noise_scale: float = 0.0
    """Sensor noise: this multiple of the reference noise
    (:data:`quadteam.config.REFERENCE_OBS_NOISE`; 0: exact readings)."""
    ground_friction: float | None = None
    """Terrain-foot sliding friction; default the scene's (0.7)."""
    payload_com_offset: float = 0.0
    """The payload's centre of mass moved this far (m) along its own x axis."""
    action_delay: int | None = None
    """Control steps of action latency (``ScenarioConfig.action_delay``);
    default the run's own (0 unless it trained with one)."""
    num_agents: int | None = None
    """Robots in the team; default the run's.  Another team size needs a
    policy for any team (the ``local`` observation and the ``pooled`` layout)."""
    payload_size: tuple[float, float] | None = None
    """Payload length and width (m); default the run's (its thickness is kept)."""

    def __post_init__(self):
        if self.num_agents is not None and not MIN_AGENTS <= self.num_agents <= MAX_AGENTS:
            raise ValueError(f"num_agents={self.num_agents} must lie in [{MIN_AGENTS}, "
                             f"{MAX_AGENTS}]")  # fmt: skip
        if self.payload_size is not None and (
            len(self.payload_size) != 2 or not all(x > 0 for x in self.payload_size)
        ):
            raise ValueError(f"payload_size={self.payload_size} needs a positive length and width")
        if not 0 <= self.push_speed <= 2.0:
            raise ValueError(f"push_speed={self.push_speed} must lie in [0, 2] m/s")
        if not self.push_every_s > 0:
            raise ValueError(f"push_every_s={self.push_every_s} must be positive")
        if not 0 <= self.obs_noise_scale <= 10:
            raise ValueError(f"obs_noise_scale={self.obs_noise_scale} must lie in [0, 10]")
        lo, hi = QUANTITIES["ground_friction"][:2]
        if self.ground_friction is not None and not lo <= self.ground_friction <= hi:
            raise ValueError(f"ground_friction={self.ground_friction} must lie in [{lo:g}, {hi:g}]")
        lo, hi = QUANTITIES["payload_com_offset"][:2]
        if not lo <= self.payload_com_offset <= hi:
            raise ValueError(
                f"payload_com_offset={self.payload_com_offset} must lie in [{lo:g}, {hi:g}] m"
            )
        if self.action_delay is not None and not 0 <= self.action_delay <= MAX_ACTION_DELAY:
            raise ValueError(f"action_delay={self.action_delay} must lie in [0, "
                             f"{MAX_ACTION_DELAY}] control steps")  # fmt: skip
        if self.terrain_seed is not None and self.terrain_seed < 0:
            raise ValueError(f"terrain_seed={self.terrain_seed} must be >= 0")
        if not 0 <= self.joint_noise <= 0.5:
            raise ValueError(f"joint_noise={self.joint_noise} must lie in [0, 0.5] rad")
        if self.episodes < 1:
            raise ValueError(f"episodes={self.episodes} must be at least 1")
        if self.payload_mass is not None and not 0 < self.payload_mass <= MAX_PAYLOAD_MASS:
            raise ValueError(
                f"payload_mass={self.payload_mass} must lie in (0, {MAX_PAYLOAD_MASS:g}] kg"
            )
        for name, limit, unit in COMMAND_LIMITS:
            value = getattr(self, name, None)  # EvalConfig has no lateral_speed
            if value is not None and not -limit <= value <= limit:
                raise ValueError(f"{name}={value} must lie within +-{limit} {unit}")
        physics.check_backend(self.backend)
        lo, hi = self.window
        if not 0 <= lo < hi:
            raise ValueError(f"window={self.window} needs 0 <= start < end")


def eval_env(run_dir: Path, ec: EvalConfig) -> TeamEnv:
    """The world the run trained in (its ``config.json``), changed only where
    ``ec`` names a value, at one fixed command.  Another ``ec.scenario`` than
    the run's starts from that scenario's file, with the run's team."""
    return shared_env(eval_scenario(run_dir, ec))


def eval_scenario(run_dir: Path, ec: EvalConfig):
    """:func:`eval_env`'s :class:`ScenarioConfig`, checked (the team the policy can
    drive, the payload's layout, every field's range), no environment built."""
    trained, train_cfg = rundir.load_config(run_dir)
    own = ec.scenario is None or ec.scenario == trained.name
    base = trained if own else load_scenario(ec.scenario)
    overrides: dict[str, Any] = {"payload_mass": ec.payload_mass or trained.scene.payload_mass}
    check_team_size(run_dir, trained, train_cfg, ec.num_agents)
    overrides["num_agents"] = ec.num_agents or trained.scene.num_agents
    overrides["observation"] = trained.observation
    overrides["observation_frame"] = trained.observation_frame  # as it read them
    overrides.update({"scan.x": trained.scan.x, "scan.y": trained.scan.y})  # what it reads
    if ec.payload_size is not None:
        overrides["payload_size"] = (*ec.payload_size, trained.scene.payload_size[2])
    elif not own:
        overrides["payload_size"] = trained.scene.payload_size
    speed = ec.forward_speed
    if speed is None:
        speed = float(np.mean(base.command.forward_speed))
    yaw = ec.yaw_rate if ec.yaw_rate is not None else float(np.mean(base.command.yaw_rate))
    overrides.update(forward_speed=(speed, speed), lateral_speed=(0.0, 0.0))
    overrides["command.yaw_rate"] = (yaw, yaw)
    levels = base.terrain.num_levels
    overrides["initial_level"] = levels - 1 if ec.level is None else ec.level
    overrides["terrain.curriculum"] = "fixed"
    overrides["backend"] = ec.backend  # auto: resolved by the environment (flat or not)
    overrides["reset_joint_noise"] = ec.joint_noise
    if ec.action_delay is not None:
        overrides["action_delay"] = ec.action_delay
    if ec.terrain_seed is not None:
        overrides["terrain.seed"] = ec.terrain_seed
    # Perturbations are the evaluation's own: off unless named, whatever the run trained with.
    overrides.update({"push.payload_speed": ec.push_speed, "push.robot_speed": 0.0,
                      "push.every_s": ec.push_every_s})  # fmt: skip
    noise = REFERENCE_OBS_NOISE.scaled(ec.obs_noise_scale)
    overrides.update({f"obs_noise.{k}": v for k, v in dataclasses.asdict(noise).items()})
    # So is the world: the nominal model (a randomized run evaluated at its
    # scene's values), with a fixed friction or payload offset where named.
    overrides.update({f"randomize.{q}": () for q in QUANTITIES})
    if ec.ground_friction is not None:
        overrides["randomize.ground_friction"] = (ec.ground_friction, ec.ground_friction)
    if ec.payload_com_offset:
        overrides["randomize.payload_com_offset"] = (ec.payload_com_offset,) * 2
    return override_scenario(base, **overrides)


def check_team_size(run_dir: Path, trained, train_cfg, num_agents: int | None) -> None:
    """A ValueError unless the run's policy can drive ``num_agents`` robots:
    the paper's observation and every layout but ``pooled`` fix the team's size."""
    if num_agents is None or num_agents == trained.scene.num_agents:
        return
    layout = LAYOUT_REGISTRY[train_cfg.layout]
    if trained.observation != "local" or not layout.any_team:
        raise ValueError(
            f"num_agents={num_agents}: {run_dir} trained a team of {trained.scene.num_agents} "
            f"on the {trained.observation} observation with the {layout.name} layout, which fix "
            "its size; a policy for any team trains with --env observation=local --layout pooled"
        )


def evaluate(
    run_dir: Path, ec: EvalConfig = EvalConfig(), video: bool = True, trajectory: bool = True,
    out_dir: Path | None = None, progress: bool = True,
) -> dict:  # fmt: skip
    """Rolls out the run's final policy; writes and returns the summary.

    ``trajectory=False`` writes the summary alone (no ``.npz`` beside it).
    ``out_dir`` (default ``run_dir/eval``; for a run committed under
    results/, ``runs/results/<run>/eval``: :func:`rundir.output_root`) is
    checked for writing before the rollout, so a read-only folder loses no
    work.
    """
    run_dir = Path(run_dir)
    trained, train_cfg = rundir.load_config(run_dir)
    rundir.check_policy(run_dir)
    out_dir = Path(out_dir) if out_dir is not None else rundir.output_root(run_dir) / "eval"
    env = eval_env(run_dir, ec)  # a bad override is refused before any folder is made
    nets = make_networks(env, train_cfg)
    # A template of the network's shapes, made as one program (eager: ~70 compiles).
    params, stats = rundir.load_policy(run_dir, jax.jit(nets.init)(jax.random.PRNGKey(0)))
    stats = jax.tree.map(jp.asarray, stats)
    writable_dir(out_dir)  # before the rollout, whose work a late refusal would lose
    traj = _rollout(env, nets, train_cfg.normalize_observations, params, stats, ec)

    summary = {
        "run_dir": str(run_dir),
        **_world_fields(env, trained, ec, traj),
        **_outcome_fields(env, traj, ec),
    }
    summary["outside_training"] = outside_training(summary, trained)
    tag = _tag(summary)
    summary["trajectory"] = f"{tag}.npz" if trajectory else None
    if trajectory:
        # Atomic: a killed evaluation leaves an earlier file with this tag whole.
        # float32: the trajectories are for plots and metrics, at half the size.
        atomic_savez_compressed(
            out_dir / f"{tag}.npz",
            **{k: v.astype(np.float32) for k, v in traj.items() if k not in ("events", "qpos0")},
            dt=env.dt,
        )
    if video:
        summary["video"] = render_video(env, traj["qpos0"], out_dir / tag, progress=progress)
    summary["out_dir"] = str(out_dir)
    atomic_write_text(out_dir / f"{tag}.json", json.dumps(summary, indent=2) + "\n")
    return summary


def _world_fields(env, trained, ec: EvalConfig, traj: dict) -> dict:
    """The summary's world: what was evaluated, beside what the policy trained on."""
    return {
        "scenario": env.config.name,
        "backend": env.backend,
        "trained_backend": trained.backend,
        # What the policy trained on, to read the evaluation's command against.
        "trained": {
            "scenario": trained.name,
            "payload_mass": trained.scene.payload_mass,
            "forward_speed": list(trained.command.forward_speed),
            "yaw_rate": list(trained.command.yaw_rate),
        },
        "seed": ec.seed,
        "deterministic": ec.deterministic,
        "num_agents": env.num_agents,
        "trained_num_agents": trained.scene.num_agents,
        "payload_size": list(env.config.scene.payload_size[:2]),
        "trained_payload_size": list(trained.scene.payload_size[:2]),
        "payload_mass": env.config.scene.payload_mass,
        "command": {
            "forward_speed": env.config.command.forward_speed[0],
            "yaw_rate": env.config.command.yaw_rate[0],
        },
        "zscale": env.config.terrain.initial_level * env.config.terrain.zscale_step,
        "level": env.config.terrain.initial_level,
        "terrain_seed": env.config.terrain.seed,
        # Which terrain of the level each episode drew (of terrain.variants).
        "terrain_variants": [int(v) for v in traj["terrain_variant"]],
        "joint_noise": ec.joint_noise,
        "push_speed": ec.push_speed,
        "push_every_s": ec.push_every_s,
        "obs_noise_scale": ec.obs_noise_scale,
        "ground_friction": ec.ground_friction,  # None: the scene's (scene.friction)
        "payload_com_offset": ec.payload_com_offset,
        "action_delay": env.config.action_delay,
        "trained_action_delay": trained.action_delay,
        "trained_randomize": {
            q: list(getattr(trained.randomize, q)) for q in trained.randomize.active
        },
    }


def _outcome_fields(env, traj: dict, ec: EvalConfig) -> dict:
    """The summary's outcome: falls, their times and robots, and the tracking."""
    dt = env.dt
    alive = traj["alive"]
    t0, t1 = (int(round(s / dt)) for s in ec.window)
    window = slice(t0, min(t1, alive.shape[0]))
    survived = alive[-1] > 0
    speed = traj["forward_speed"][window]
    mask = alive[window]
    return {
        "episodes": ec.episodes,
        "falls": int(np.sum(~survived)),
        # What the count says about the rate: 0 in 16 still allows 21 %.
        "fall_rate_95ci": list(metrics.fall_rate_interval(int(np.sum(~survived)), ec.episodes)),
        "fall_times_s": [round(t, 3) for t in metrics.fall_times(alive, dt)],
        "fall_agents": metrics.fall_agents(traj["agent_tilt"], alive),
        "window_s": list(ec.window),
        # None, not 0.0, when no episode lived into the window: 0.0 reads "stood still".
        "mean_forward_speed": metrics.masked_mean(speed, mask),
        "mean_yaw_rate": metrics.masked_mean(traj["yaw_rate"][window], mask),
        "events": {k: int(v) for k, v in traj["events"].items()},
        "metrics": tracking_metrics(traj, env.config.command, dt, ec.window),
    }


def writable_dir(path: Path) -> Path:
    """``path`` made if need be and checked for writing, or an OSError-free
    ValueError naming it (before any work that would be lost)."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".write-check-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise ValueError(
            f"cannot write in {path}: {e.strerror or e} (give --out DIR, a writable folder)"
        ) from None
    return path


def speed_text(speed: float | None) -> str:
    """A mean speed for a progress line: ``0.712 m/s``, or ``-`` where there is none."""
    return "-" if speed is None else f"{speed:.3f} m/s"


def outside_training(summary: dict, trained) -> list[str]:
    """What of an evaluation lies outside what the policy trained on: a command
    beyond its range, another payload mass, a terrain level above the top one
    its curriculum reached (``trained``: the run's ScenarioConfig)."""
    notes = []
    for name, unit in (("forward_speed", "m/s"), ("yaw_rate", "rad/s")):
        value = summary["command"][name]
        lo, hi = getattr(trained.command, name)
        if not lo - 1e-9 <= value <= hi + 1e-9:
            notes.append(f"{name} {value:g} {unit} is outside the trained {lo:g}-{hi:g}")
    mass, drawn = summary["payload_mass"], trained.randomize.payload_mass_range
    if drawn:  # trained on a mass drawn at every reset
        if not drawn[0] - 1e-9 <= mass <= drawn[1] + 1e-9:
            notes.append(f"payload {mass:g} kg is outside the trained {drawn[0]:g}-{drawn[1]:g} kg")
    elif mass != trained.scene.payload_mass:
        notes.append(f"payload {mass:g} kg, trained at {trained.scene.payload_mass:g} kg")
    top = trained.terrain.num_levels - 1
    if summary["scenario"] == trained.name and summary.get("level", 0) > top:
        notes.append(f"terrain level {summary['level']} is above the trained top level {top}")
    if summary.get("zscale", 0) > 0 and summary.get("terrain_seed", 0) != trained.terrain.seed:
        notes.append(f"terrain drawn from seed {summary['terrain_seed']}, trained on seed "
                     f"{trained.terrain.seed}'s")  # fmt: skip
    if summary["scenario"] != trained.name:
        notes.append(f"scenario {summary['scenario']}, trained on {trained.name}")
    if summary.get("num_agents", trained.scene.num_agents) != trained.scene.num_agents:
        notes.append(f"a team of {summary['num_agents']}, trained with "
                     f"{trained.scene.num_agents}")  # fmt: skip
    if summary.get("payload_size", list(trained.scene.payload_size[:2])) != list(
        trained.scene.payload_size[:2]
    ):
        x, y = summary["payload_size"]
        notes.append(
            f"a {x:g} x {y:g} m payload, trained with "
            f"{trained.scene.payload_size[0]:g} x {trained.scene.payload_size[1]:g} m"
        )
    if summary.get("action_delay", 0) != trained.action_delay:
        notes.append(f"action delay {summary['action_delay']} control steps, trained with "
                     f"{trained.action_delay}")  # fmt: skip
    return notes


def command_span(bounds: tuple[float, float]) -> list[float]:
    """The low end, middle and high end of a command range (one value if fixed)."""
    lo, hi = (float(b) for b in bounds)
    return [lo] if lo == hi else [lo, round((lo + hi) / 2, 6), hi]


def end_of_run(run_dir: Path, episodes: int = 64, seed: int = 1) -> list[dict]:
    """The evaluation a run ends with: its mean policy on MuJoCo C at its
    training mass, ``episodes`` drawn starts at the low end, middle and high
    end of its forward-speed range (the middle of its yaw-rate range).

    Summaries go to ``run_dir/eval/`` (no trajectories, no video); returned
    in the order of the speeds.
    """
    trained, _ = rundir.load_config(run_dir)
    yaw = float(np.mean(trained.command.yaw_rate))
    return [
        evaluate(
            run_dir,
            EvalConfig(
                forward_speed=v, yaw_rate=yaw, episodes=episodes, seed=seed, backend="mujoco"
            ),
            video=False,
            trajectory=False,
        )  # fmt: skip
        for v in command_span(trained.command.forward_speed)
    ]


def report(summaries: list[dict], more: bool = True) -> list[str]:
    """A few lines that say how well an evaluated policy walks, and (``more``)
    what to run next."""
    lines = []
    for s in summaries:
        lo, hi = s["fall_rate_95ci"]
        v = s["command"]["forward_speed"]
        speed = s["mean_forward_speed"]
        speed_text = "no episode lived into the window" if speed is None else (
            f"payload {speed:.2f} m/s over {s['window_s'][0]:g}-{s['window_s'][1]:g} s "
            f"({speed - v:+.2f})"
        )  # fmt: skip
        yaw = [e for e in s["metrics"]["agent_yaw_error_per_agent"] if e is not None]
        turned = f", robots off the payload's heading by up to {max(yaw):.2f} rad" if yaw else ""
        lines.append(
            f"{v:g} m/s, {s['payload_mass']:g} kg: {s['falls']} / {s['episodes']} falls "
            f"(95 % interval {100 * lo:.0f}-{100 * hi:.0f} %), {speed_text}{turned}"
        )
        lines += [f"  note: {n} (the policy never saw this)" for n in s.get("outside_training", [])]
    if summaries and more:
        run, py = summaries[0]["run_dir"], rundir.python_command()
        mass = summaries[0]["payload_mass"]
        speeds = " ".join(f"{s['command']['forward_speed']:g}" for s in summaries)
        out = summaries[0].get("out_dir", run + "/eval")
        lines += [
            f"summaries: {out}/   policy: {run}/policy.npz",
            f"further: {py} -m train.evaluate {run} --speed V --payload-mass {mass:g} "
            "--episodes 64 --seed 1",
            f"   or:   {py} -m train.sweep {run} --payload-mass 5 8 10 30 --speed {speeds}",
        ]
    return lines


# Left-front knee (KFE) in each agent's 12 joints (scene.JOINT_NAMES): Fig. 8.
KNEE = 2


def tracking_metrics(traj: dict, command, dt: float, window: tuple[float, float]) -> dict:
    """The paper's figures as numbers (:mod:`quadteam.metrics`), over an evaluation.

    Per-episode values are averaged over the episodes that have one (a fall
    leaves the settling time undefined; ``settled`` counts those that settled
    at all).  Speeds in m/s, yaw rates in rad/s, times in s.
    """
    alive = traj["alive"]
    # The state-derived signals (joint angles, agent yaw) of the last row show
    # the reset pose of an episode truncated there, though it is alive: leave
    # that row out of them.  (The speeds are the step's own readings.)
    posed = np.asarray(alive).copy()
    posed[-1] = 0
    v_cmd, w_cmd = command.forward_speed[0], command.yaw_rate[0]
    speed, yaw = traj["forward_speed"], traj["yaw_rate"]
    settle_v = metrics.settling_time(speed, v_cmd, alive, dt)
    # A yaw rate of -0.2 rad/s gets a band of 0.05 rad/s at least: 10 % of it
    # (0.02) is below the payload's sway at a walking gait.
    settle_w = metrics.settling_time(yaw, w_cmd, alive, dt, min_band=0.05)
    jerk = metrics.mean_squared_jerk(traj["joint_angles"], posed, dt)  # [N, A]
    # |psi_i - psi_p| (rad) over the window, per episode and agent: [N, A].
    yaw_err = np.stack(
        [
            metrics.window_mean(traj["agent_yaw_error"][..., a], posed, dt, window)
            for a in range(traj["agent_yaw_error"].shape[-1])
        ],
        axis=-1,
    )

    def mean(x):
        x = np.asarray(x, float)
        x = x[np.isfinite(x)]
        return float(x.mean()) if x.size else None

    return {
        "speed_settling_time": mean(settle_v),
        "speed_settled": int(np.sum(np.isfinite(settle_v))),
        "speed_rms_error": mean(metrics.window_rms_error(speed, v_cmd, alive, dt, window)),
        "speed_std": mean(metrics.window_std(speed, alive, dt, window)),
        "yaw_rate_settling_time": mean(settle_w),
        "yaw_rate_settled": int(np.sum(np.isfinite(settle_w))),
        "yaw_rate_rms_error": mean(metrics.window_rms_error(yaw, w_cmd, alive, dt, window)),
        "joint_jerk_per_agent": [mean(j) for j in jerk.T],
        "agent_yaw_error_per_agent": [mean(e) for e in yaw_err.T],
        "agent_yaw_error": mean(yaw_err),
        "joint_jerk": mean(jerk),
        "knee_similarity": mean(metrics.knee_similarity(traj["joint_angles"][..., KNEE], posed)),
    }


def _tag(s: dict) -> str:
    c = s["command"]
    return (
        f"{s['scenario']}_m{s['payload_mass']:g}_v{c['forward_speed']:g}"
        f"_w{c['yaw_rate']:g}_z{s['zscale']:g}_{s['backend']}"
        f"{'' if s['deterministic'] else '_stochastic'}"
        f"{'_j{:g}'.format(s['joint_noise']) if s.get('joint_noise') else ''}"
        f"{'_t{}'.format(s['terrain_seed']) if s.get('terrain_seed') else ''}"
        f"{'_p{:g}e{:g}'.format(s['push_speed'], s['push_every_s']) if s.get('push_speed') else ''}"
        f"{'_o{:g}'.format(s['obs_noise_scale']) if s.get('obs_noise_scale') else ''}"
        f"{'_f{:g}'.format(s['ground_friction']) if s.get('ground_friction') is not None else ''}"
        f"{'_c{:g}'.format(s['payload_com_offset']) if s.get('payload_com_offset') else ''}"
        f"{'_d{}'.format(s['action_delay']) if s.get('action_delay') else ''}"
        f"{_team_tag(s)}_n{s['episodes']}_s{s['seed']}"
    )


def _team_tag(s: dict) -> str:
    """``_a6`` (and ``_P3x3``) where the team or the payload is not the run's own."""
    n = s.get("num_agents")
    tag = f"_a{n}" if n is not None and n != s.get("trained_num_agents", n) else ""
    size = s.get("payload_size")
    if size is not None and size != s.get("trained_payload_size", size):
        tag += "_P{:g}x{:g}".format(*size)
    return tag


def agent_yaw_error(qpos: jax.Array, idx) -> jax.Array:
    """r_ya's angle: each agent's yaw from the payload's, wrapped, ``[..., nq]`` -> ``[..., A]``.

    A robot that walks turned under its corner (sideways: about pi / 2) shows
    here; r_ya pays each agent 0.02 exp(-2 x this) (Table III), averaged
    over the team under ``team_mean``.
    """
    payload_yaw = spatial.quat_to_euler(qpos[..., idx.payload_qpos[3:7]])[..., 2]
    agent_yaw = spatial.quat_to_euler(qpos[..., idx.root_qpos[:, 3:7]])[..., 2]
    return rewards.yaw_error(payload_yaw, agent_yaw)


# The compiled rollouts of this process (at most _ROLLOUTS_MAX): a reset and
# a run for each environment object (matched by identity: the program steps
# that object's physics, and keeps it alive while its entry is kept), network
# and episode count.  The policy's parameters are arguments, not constants,
# so another policy of the same network (the runs of a comparison, a seed's
# checkpoints), another seed or a second evaluation of one world reuses them:
# a MuJoCo C rollout compiles in 3-5 s on 2 cores, an MJX one in 30-60 s.
_ROLLOUTS: collections.OrderedDict = collections.OrderedDict()
_ROLLOUTS_MAX = 4


def _rollout_program(env: TeamEnv, nets, normalize: bool, deterministic: bool, n: int):
    """``(reset(keys, level), run(params, stats, state, keys))``, jitted, for ``env``."""
    net = (nets.layout.name, nets.num_agents, nets.obs_size, nets.action_size, nets.cfg)
    key = (id(env), net, normalize, deterministic, n)
    hit = _ROLLOUTS.get(key)
    if hit is not None and hit[0]() is env:
        _ROLLOUTS.move_to_end(key)
        return hit[1]
    idx = env.index

    def run(params, stats, state, keys):
        policy = make_policy(nets, params, preprocessor(stats, normalize), deterministic)
        events = [k for k in state.metrics if k.startswith("event/") and k != "event/truncation"]

        def body(carry, key):
            state, alive = carry
            action, _ = policy(state.obs, key)
            nxt = jax.vmap(env.step)(state, action)
            ended = sum(nxt.metrics[k] for k in events) > 0
            out = {
                "forward_speed": nxt.metrics["payload/forward_speed"],
                "yaw_rate": nxt.metrics["payload/yaw_rate"],
                "joint_angles": nxt.data.qpos[:, idx.joint_qpos],
                "agent_yaw_error": agent_yaw_error(nxt.data.qpos, idx),
                "agent_tilt": spatial.tilt(nxt.data.qpos[:, idx.root_qpos[:, 3:7]]),
                "alive": alive * (1.0 - ended),
                "qpos0": nxt.data.qpos[0],
                **{k: nxt.metrics[k] * alive for k in events},
            }
            return (nxt, out["alive"]), out

        _, out = jax.lax.scan(body, (state, jp.ones(n)), keys)
        return out

    program = (jax.jit(jax.vmap(env.reset)), jax.jit(run))
    _ROLLOUTS[key] = (weakref.ref(env), program)
    while len(_ROLLOUTS) > _ROLLOUTS_MAX:
        _ROLLOUTS.popitem(last=False)
    return program


def _rollout(env: TeamEnv, nets, normalize: bool, params, stats, ec: EvalConfig) -> dict:
    n, steps = ec.episodes, env.config.episode_length
    max_batch = getattr(env.physics, "max_batch", None)
    if max_batch is not None and n > max_batch:
        raise ValueError(
            f"episodes={n} is more than the {max_batch} environments the {env.backend} physics "
            "has contact buffers for; evaluate fewer at a time or use backend mjx or mujoco"
        )
    reset, run = _rollout_program(env, nets, normalize, ec.deterministic, n)
    keys = jax.random.split(jax.random.PRNGKey(ec.seed), n)
    level = jp.full(n, env.config.terrain.initial_level, jp.int32)
    state = reset(keys, level)
    env.use_terrain(int(state.info["level"][0]), int(state.info["variant"][0]))  # for the video
    step_keys = jax.random.split(jax.random.PRNGKey(ec.seed + 1), steps)
    out = jax.device_get(run(params, stats, state, step_keys))
    traj = {k: np.asarray(v) for k, v in out.items() if not k.startswith("event/")}
    traj["events"] = {k: float(np.sum(v)) for k, v in out.items() if k.startswith("event/")}
    traj["terrain_variant"] = np.asarray(state.info["variant"])  # [n] the terrain each drew
    return traj


# Why the offscreen renderer could not start, once it has failed: MuJoCo
# aborts the process on a second attempt to create a GL context after a
# failed one, so the first failure is remembered instead of retried.
_NO_GL: str | None = None


def video_file(stem: Path, suffix: str) -> Path:
    """``stem`` + ``suffix``: ``with_suffix`` would cut a stem's own dots
    (``..._j0.05_n1_s0`` -> ``..._j0.gif``), and videos of other seeds, counts
    and speeds would overwrite each other."""
    return Path(stem).with_name(Path(stem).name + suffix)


def render_frames(model, renderer, qpos: np.ndarray, progress: str | None = None) -> list:
    """One RGB image ``[H, W, 3]`` per row of ``qpos [T, nq]``, from the chase camera."""
    from tqdm.auto import tqdm

    data = mujoco.MjData(model)
    frames = []
    for q in tqdm(qpos, desc=progress, unit="frame", leave=False, disable=progress is None):
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        renderer.update_scene(data, camera="chase")
        frames.append(renderer.render().copy())
    return frames


def render_video(
    env: TeamEnv, qpos: np.ndarray, stem: Path, fps: int = 25, size: tuple[int, int] = (480, 270),
    progress: bool = True,
) -> str | None:  # fmt: skip
    """Renders ``qpos [T, nq]`` from the chase camera to ``stem.gif``; returns the file or None.

    Needs an OpenGL backend for MuJoCo's offscreen renderer: ``MUJOCO_GL=egl``
    (``import quadteam`` sets it where libEGL exists and no display does: a
    GPU machine, or a CPU one with Mesa's EGL, Debian's ``libegl1`` and
    ``libgl1-mesa-dri``).  Without one it says so and returns None; the
    trajectory is written regardless.  ``fps`` frames a second of simulated
    time (25: every fourth control step), ``size`` (width, height) in pixels:
    a 4 s episode is 100 frames, about 1-2 MB, a minute or two on 2 CPU cores.
    The file is ``stem`` + ``.gif``: the stem's own dots (``_j0.05``) are kept.
    """
    global _NO_GL
    model = env.mj_model
    width, height = size
    if _NO_GL is None:
        try:
            renderer = mujoco.Renderer(model, height=height, width=width)
        except Exception as e:  # noqa: BLE001 - every GL failure means the same here
            _NO_GL = str(e)
    if _NO_GL is not None:
        hint = "" if os.environ.get("MUJOCO_GL") == "egl" else (
            "; try MUJOCO_GL=egl (Debian: libegl1 libgl1-mesa-dri)"
        )  # fmt: skip
        print(f"no video: MuJoCo's offscreen renderer needs an OpenGL backend "
              f"({_NO_GL.splitlines()[0] if _NO_GL else 'unknown'}){hint}")  # fmt: skip
        return None
    every = max(1, int(round(1.0 / (fps * env.dt))))
    try:
        desc = f"video {stem.name}" if progress else None  # None: no bar
        frames = render_frames(model, renderer, qpos[::every], progress=desc)
    finally:
        renderer.close()
    from PIL import Image

    path = video_file(stem, ".gif")
    images = [Image.fromarray(f) for f in frames]
    with atomic_path(path) as tmp:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                       duration=1000 // fps, loop=0, optimize=True)  # fmt: skip
    return str(path)
