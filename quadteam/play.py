"""An exported team in MuJoCo C, with onnxruntime and NumPy alone: no JAX.

``python -m quadteam.play RUN_OR_EXPORT_DIR [--episodes 32] [--speed V]``
plays the ONNX files that ``python -m train.export RUN`` wrote, in the world
the run trained in (``world.json``: MuJoCo C rebuilds the same model from
the scene's configuration), and reports what ``train.evaluate`` reports:
falls with their 95 % interval, when they happened, and the payload's mean
speed over seconds 2-4.  It is the sim-to-sim check of a deployment: the
observation is computed by the same functions training used
(:mod:`quadteam.readings`, :mod:`quadteam.targets`,
:mod:`quadteam.observations`, which run on NumPy arrays as they do on JAX's),
and the policy is only what the ONNX files hold.

Importing this module loads NumPy, SciPy, MuJoCo and onnxruntime; JAX, Flax
and the trainer stay out of the process (a test checks ``sys.modules``).

The episodes run in lockstep, one ``MjData`` each, so every robot's network
is called once a control step for all of them; an episode that ends (a
fall, a dropped or tipped payload, an unstable simulation) stops there and
is masked out, as in ``train.evaluate``.  Starts are drawn with NumPy's
generator (every joint within ``--joint-noise`` of the standing pose), so
the episodes are not ``train.evaluate``'s: the two agree in distribution,
not start by start.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import types
import zipfile
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from quadteam import metrics, observations, readings, rundir, scene, spatial, targets, terrain
from quadteam.fileio import atomic_write_text

TEAM_FILE, WORLD_FILE = "team.json", "world.json"  # as quadteam.export writes them
# MuJoCo's warnings after which it resets the data itself (quadteam.physics).
_UNSTABLE = (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQPOS,
             mujoco.mjtWarning.mjWARN_BADQVEL)  # fmt: skip


class PlayError(ValueError):
    """Bad input to play: one line saying which file or value, and what to do."""


def export_dir(path: Path) -> Path:
    """The export folder of ``path``: the folder itself when it holds ``team.json``,
    else a run's ``onnx/`` (where ``train.export`` writes by default; for a run
    committed under results/, ``runs/results/<run>/onnx``)."""
    path = Path(path)
    if not path.exists():
        raise PlayError(f"{path} does not exist")
    if (path / TEAM_FILE).is_file():
        return path
    onnx = rundir.output_root(path) / "onnx"  # a committed run's: under runs/results/
    if (onnx / TEAM_FILE).is_file():
        return onnx
    if (path / "onnx" / TEAM_FILE).is_file():  # an export asked for beside the run
        return path / "onnx"
    if (path / "policy.npz").is_file() or (path / "config.json").is_file():
        raise PlayError(f"{path} is a run with no exported team (no {onnx}/{TEAM_FILE}): "
                        f"export it first with `python -m train.export {path}`")  # fmt: skip
    raise PlayError(f"{path} holds neither {TEAM_FILE} (an export) nor a run's onnx/ folder")


def _read_json(path: Path, what: str) -> dict:
    if not path.is_file():
        raise PlayError(f"{path} is missing ({what}): export the run again with "
                        "`python -m train.export RUN`")  # fmt: skip
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise PlayError(f"{path} is not readable JSON ({e})") from None


class Team:
    """The exported robots: raw observations ``[E, A, O]`` in, joint targets
    ``[E, A, 12]`` out (the normalizer and the action scaling are in the files)."""

    def __init__(self, directory: Path, threads: int = 1):
        try:
            import onnxruntime as ort
        except ImportError:
            raise PlayError("onnxruntime is not installed (pip install onnxruntime; the "
                            "project pins it in requirements.lock)") from None  # fmt: skip

        directory = Path(directory)
        self.description = _read_json(directory / TEAM_FILE, "the team's description")
        try:
            self.layout = self.description["layout"]
            files = [str(f) for f in self.description["files"]]
            self.obs_size = int(self.description["observation"]["size"])
        except (KeyError, TypeError, ValueError) as e:
            raise PlayError(
                f"{directory / TEAM_FILE} is not train.export's: its layout, files "
                f"or observation size is missing or unreadable ({e!r})"
            ) from None
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        self.sessions = []
        for name in files:
            path = directory / name
            if not path.is_file():
                raise PlayError(f"{path} is missing ({TEAM_FILE} lists it): export the run "
                                "again with `python -m train.export RUN`")  # fmt: skip
            try:
                session = ort.InferenceSession(
                    str(path), options, providers=["CPUExecutionProvider"]
                )
            except Exception as e:  # onnxruntime raises its own types for a damaged file
                first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
                raise PlayError(f"{path} is not a readable ONNX model ({first[:200]})") from None
            width = session.get_inputs()[0].shape[-1]
            if width != self.obs_size:
                raise PlayError(f"{path} reads {width} observation numbers; {TEAM_FILE} says "
                                f"{self.obs_size}")  # fmt: skip
            self.sessions.append(session)
        self.num_agents = len(files) if self.layout != "centralized" else None

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Joint targets ``[E, A, 12]`` (rad) for observations ``[E, A, O]``."""
        obs = np.asarray(obs, np.float32)
        if obs.ndim != 3 or obs.shape[-1] != self.obs_size:
            raise PlayError(f"observation of shape {obs.shape}; the exported team reads "
                            f"[episodes, robots, {self.obs_size}]")  # fmt: skip
        if self.layout == "centralized":  # one network reads row 0, acts for all
            (target,) = self.sessions[0].run(["joint_target"], {"obs": obs[:, 0]})
            return target.reshape(obs.shape[0], obs.shape[1], -1)
        if obs.shape[1] != len(self.sessions):
            raise PlayError(f"observation for {obs.shape[1]} robots; the team has "
                            f"{len(self.sessions)}")  # fmt: skip
        return np.stack(
            [s.run(["joint_target"], {"obs": obs[:, i]})[0] for i, s in enumerate(self.sessions)],
            axis=1,
        )


def _scene_config(fields: dict, payload_mass: float | None) -> scene.SceneConfig:
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}
    if payload_mass is not None:
        fields["payload_mass"] = payload_mass
    try:
        return scene.SceneConfig(**fields)
    except TypeError as e:  # a field this version does not know
        raise PlayError(f"{WORLD_FILE}'s scene does not match this quadteam ({e})") from None


def _read_heights(path: Path, grid: tuple[int, int]) -> np.ndarray:
    """The exported terrains ``[variants, nrow, ncol]`` (m), or one line naming the file."""
    if not path.is_file():
        raise PlayError(f"{path} is missing ({WORLD_FILE} names it)")
    try:
        with np.load(path, allow_pickle=False) as z:
            heights = np.asarray(z["heights"], np.float32)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
        raise PlayError(f"{path} is not readable terrain ({type(e).__name__}: {e})") from None
    if heights.ndim != 3 or heights.shape[1:] != tuple(grid) or not np.all(np.isfinite(heights)):
        raise PlayError(f"{path} holds heights of shape {heights.shape}; the scene's grid is "
                        f"[variants, {grid[0]}, {grid[1]}], finite")  # fmt: skip
    return heights


class World:
    """The run's world in MuJoCo C, and the same readings, targets,
    observation and terminations the environment computes from it."""

    def __init__(self, directory: Path, payload_mass: float | None = None):
        directory = Path(directory)
        self.description = w = _read_json(directory / WORLD_FILE, "the run's world")
        try:
            scene_fields = dict(w["scene"])
            self.targets_cfg = types.SimpleNamespace(**w["targets"])
            self.termination = types.SimpleNamespace(**w["termination"])
            self.trained_command = {k: [float(x) for x in w["command"][k]]
                                    for k in ("forward_speed", "yaw_rate")}  # fmt: skip
            self.limits = {k: float(v) for k, v in w["command_limits"].items()}
            self.episode_length = int(w["episode_length"])
            self.action_scale = float(w["action_scale"])
            self.action_delay = int(w.get("action_delay", 0))  # exports before it had none
            self.observation = str(w.get("observation", "paper"))
            observations.observation_size(2, self.observation)  # a ValueError if unknown
            self.observation_frame = str(w.get("observation_frame", "world"))  # as above
            if self.observation_frame not in observations.FRAMES:
                raise ValueError(f"observation_frame {self.observation_frame!r}")
            scan = w["scan"] if self.observation == "scan" else {}
            self.scan = observations.ScanConfig(**{k: tuple(v) for k, v in scan.items()})
            rough = w["terrain"]
            terrain_file = None if rough is None else str(rough["file"])
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise PlayError(f"{directory / WORLD_FILE} is not train.export's: a field is "
                            f"missing or unreadable ({e!r})") from None  # fmt: skip
        self.sc = sc = _scene_config(scene_fields, payload_mass)  # its own checks name a field
        self.flat = rough is None
        self.model, self.index = scene.build_model(sc, flat=self.flat)
        if self.flat:
            self.heights = np.zeros((1, *sc.grid_shape), np.float32)
        else:
            self.heights = _read_heights(directory / terrain_file, sc.grid_shape)
        self.origin = (sc.terrain_center[0] - 0.5 * sc.terrain_size[0],
                       sc.terrain_center[1] - 0.5 * sc.terrain_size[1])  # fmt: skip
        self.qpos0 = scene.standing_qpos(self.model, self.index, sc)
        self.footprints = scene.foot_footprints(self.model, self.index, self.qpos0)
        self.standing = np.asarray(scene.STANDING_POSE, np.float64)
        self.vertices, self.radii = sc.vertices, sc.critical_radii
        self.dt = sc.control_dt
        self._loaded = -1

    def _use_terrain(self, variant: int) -> None:
        """Loads terrain ``variant`` into the model (one model serves every episode)."""
        if not self.flat and self._loaded != variant:
            heights = self.heights[variant].reshape(-1)
            self.model.hfield_data[:] = heights / self.sc.terrain_max_height
            self._loaded = variant

    def height_at(self, heights: np.ndarray, xy: np.ndarray) -> np.ndarray:
        if self.flat:  # a plane at 0 (the grid's heights are all 0): no lookup
            return np.zeros(np.shape(xy)[:-1])
        return terrain.height_at(heights, xy, self.origin, self.sc.terrain_resolution)

    def reset(self, rng: np.random.Generator, joint_noise: float) -> tuple[mujoco.MjData, int]:
        """A new episode's data and terrain variant: the team standing at the
        spawn, every joint within ``joint_noise`` of the standing pose."""
        variant = int(rng.integers(self.heights.shape[0]))
        heights, idx = self.heights[variant], self.index
        qpos = self.qpos0.copy()
        # As the environment's spawn (quadteam.world.TeamWorld._spawn); 0 on a plane.
        lift = terrain.spawn_lift(heights, qpos[idx.root_qpos[:, :2]], self.footprints,
                                  self.origin, self.sc.terrain_resolution)  # fmt: skip
        qpos[idx.root_qpos[:, 2]] += lift
        qpos[idx.payload_qpos[2]] = self.sc.payload_rest_height + lift.max() + 0.005
        if joint_noise > 0:
            qpos[idx.joint_qpos] += rng.uniform(-joint_noise, joint_noise, idx.joint_qpos.shape)
        d = mujoco.MjData(self.model)
        d.qpos[:] = qpos
        d.ctrl[idx.actuators.ravel()] = np.tile(self.standing, self.sc.num_agents)
        self._use_terrain(variant)
        mujoco.mj_forward(self.model, d)
        return d, variant

    def observe(self, d, variant: int, command: np.ndarray, fresh: bool = False,
                heading: float = 0.0):  # fmt: skip
        """``(obs [A, O], readings, targets)`` of ``d``, as the environment computes
        them; ``heading`` is the commanded heading by now (``info["heading"]``)."""
        kin = readings.read(self.index, d, self.heights[variant], self.height_at, fresh)
        tgt = targets.team_targets(kin, command, self.vertices, self.radii, self.targets_cfg)
        frame = np.asarray(heading) if self.observation_frame == "command" else None
        blocks, payload = observations.blocks(kin, command, tgt, self.standing, frame)
        if self.observation == "local":
            return observations.local_rows(blocks, kin, tgt, frame), kin
        rows = observations.assemble(blocks, payload)
        if self.observation == "scan":
            under = self.heights[variant]
            scan = observations.scan_rows(kin, lambda xy: self.height_at(under, xy),
                                          self.scan.points())  # fmt: skip
            rows = np.concatenate([rows, scan], axis=-1)
        return rows, kin

    def events(self, kin) -> dict[str, float]:
        return readings.termination_events(kin, self.termination, self.sc.payload_rest_height)

    def step(self, d, variant: int, joint_target: np.ndarray) -> bool:
        """One control step at joint targets ``[A, 12]``; False where MuJoCo went unstable."""
        self._use_terrain(variant)
        d.ctrl[self.index.actuators.ravel()] = joint_target.ravel()
        before = sum(d.warning[w].number for w in _UNSTABLE)
        mujoco.mj_step(self.model, d, self.sc.n_substeps)
        stable = sum(d.warning[w].number for w in _UNSTABLE) == before
        return stable and bool(np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel)))


def check_command(world: World, speed: float, yaw_rate: float) -> list[str]:
    """Refuses an absurd command (one line); returns notes for one outside the
    trained range."""
    notes = []
    for name, value, unit in (("forward_speed", speed, "m/s"), ("yaw_rate", yaw_rate, "rad/s")):
        if not np.isfinite(value) or abs(value) > world.limits[name]:
            raise PlayError(f"{name} {value:g} {unit} must lie within "
                            f"+-{world.limits[name]:g} {unit}")  # fmt: skip
        lo, hi = world.trained_command[name]
        if not lo - 1e-9 <= value <= hi + 1e-9:
            notes.append(f"{name} {value:g} {unit} is outside the trained {lo:g}-{hi:g}")
    return notes


def play(
    path: Path, episodes: int = 32, speed: float | None = None, yaw_rate: float | None = None,
    payload_mass: float | None = None, seed: int = 0, joint_noise: float = 0.05,
    window: tuple[float, float] = (2.0, 4.0), progress: bool = True,
) -> dict[str, Any]:  # fmt: skip
    """Plays the exported team for ``episodes`` drawn starts; returns the summary."""
    if not (isinstance(episodes, int) and episodes > 0):
        raise PlayError(f"episodes must be a positive whole number, got {episodes!r}")
    if not (np.isfinite(joint_noise) and 0 <= joint_noise <= 0.5):
        raise PlayError(f"joint_noise must lie in [0, 0.5] rad, got {joint_noise!r}")
    directory = export_dir(path)
    team, world = _load(directory, payload_mass)
    cmd = world.trained_command
    speed = float(np.mean(cmd["forward_speed"])) if speed is None else float(speed)
    yaw_rate = float(np.mean(cmd["yaw_rate"])) if yaw_rate is None else float(yaw_rate)
    notes = check_command(world, speed, yaw_rate)
    command = np.array([speed, 0.0, yaw_rate])
    log, run = _episodes(team, world, command, np.random.default_rng(seed), episodes,
                         joint_noise, progress)  # fmt: skip
    dt, alive = world.dt, log["alive"]
    t0, t1 = (int(round(s / dt)) for s in window)
    win = slice(t0, min(t1, world.episode_length))
    falls = int(episodes - alive[-1].sum())
    return {
        "export_dir": str(directory), "scenario": world.description["scenario"],
        "layout": team.layout, "backend": "mujoco (quadteam.play: onnxruntime, no JAX)",
        "payload_mass": world.sc.payload_mass,
        "command": {"forward_speed": speed, "yaw_rate": yaw_rate},
        "trained": {"payload_mass": world.description["scene"]["payload_mass"],
                    "forward_speed": cmd["forward_speed"], "yaw_rate": cmd["yaw_rate"]},
        "outside_training": notes,
        "seed": seed, "joint_noise": joint_noise, "action_delay": world.action_delay,
        "episodes": episodes, "falls": falls,
        "fall_rate_95ci": list(metrics.fall_rate_interval(falls, episodes)),
        "fall_times_s": [round(x, 3) for x in metrics.fall_times(alive, dt)],
        "fall_agents": metrics.fall_agents(log["agent_tilt"], alive),
        "window_s": list(window),
        "mean_forward_speed": metrics.masked_mean(log["forward_speed"][win], alive[win]),
        "mean_yaw_rate": metrics.masked_mean(log["yaw_rate"][win], alive[win]),
        "speed_rms_error": _mean(metrics.window_rms_error(
            log["forward_speed"], speed, alive, dt, window)),
        **run,
    }  # fmt: skip


def _load(directory: Path, payload_mass: float | None) -> tuple[Team, World]:
    """The export's team and world, checked against each other."""
    team = Team(directory)
    try:
        world = World(directory, payload_mass)
    except ValueError as e:  # a mass the scene's rules refuse, say
        raise PlayError(str(e)) from None
    size = observations.observation_size(world.sc.num_agents, world.observation, world.scan)
    if size != team.obs_size:
        raise PlayError(f"{WORLD_FILE} has {world.sc.num_agents} robots, whose "
                        f"{world.observation} observation is not the {team.obs_size} numbers "
                        "the team reads")  # fmt: skip
    return team, world


def _episodes(team: Team, world: World, command: np.ndarray, rng: np.random.Generator,
              episodes: int, joint_noise: float, progress: bool) -> tuple[dict, dict]:  # fmt: skip
    """Every episode in lockstep: the per-step log (``alive``, the payload's
    forward speed and yaw rate ``[T, E]``, each robot's tilt ``[T, E, A]``) and
    the run's counts (events, steps played, seconds)."""
    starts = [world.reset(rng, joint_noise) for _ in range(episodes)]
    obs = np.stack([world.observe(d, v, command, fresh=True)[0] for d, v in starts])
    steps, n_agents = world.episode_length, world.sc.num_agents
    alive = np.ones(episodes, bool)
    # The joint targets on their way to the controller (the env's action_delay),
    # oldest first; the standing pose until the first action arrives.
    queue = list(np.broadcast_to(world.standing, (world.action_delay, episodes, n_agents, 12)))
    log = {k: np.zeros((steps, episodes)) for k in ("alive", "forward_speed", "yaw_rate")}
    log["agent_tilt"] = np.zeros((steps, episodes, n_agents))
    events = {k: 0 for k in ("fall", "payload_drop", "payload_tilt", "nan")}
    t_start, t_policy, played = time.perf_counter(), 0.0, 0
    for t in range(steps):
        t0 = time.perf_counter()
        action = team.act(obs)
        t_policy += time.perf_counter() - t0
        if queue:
            queue.append(action)
            action = queue.pop(0)
        heading = commanded_heading(t + 1, command, world.dt)
        for e in np.flatnonzero(alive):
            played += 1
            alive[e], obs[e] = _step_one(world, starts[e], action[e], command, obs[e], events,
                                         {k: v[t, e:e + 1] for k, v in log.items()},
                                         heading)  # fmt: skip
        log["alive"][t] = alive
        if progress and ((t + 1) % 100 == 0 or t + 1 == steps):
            going = f"{int(alive.sum())}/{episodes} episodes going"
            print(f"  step {t + 1}/{steps}: {going}, {time.perf_counter() - t_start:.0f} s",
                  file=sys.stderr, flush=True)  # fmt: skip
    run = {
        "events": events,
        "control_steps": played,  # episode steps, over all episodes
        "wall_s": round(time.perf_counter() - t_start, 2),
        "policy_s": round(t_policy, 2),
    }
    return log, run


def commanded_heading(steps: int, command: np.ndarray, dt: float) -> float:
    """The environment's ``info["heading"]`` after ``steps`` control steps of a
    constant command (0 at reset): what the command frame turns by."""
    return steps * float(command[2]) * dt


def _step_one(world: World, start, target: np.ndarray, command: np.ndarray, obs: np.ndarray,
              events: dict, row: dict, heading: float) -> tuple[bool, np.ndarray]:  # fmt: skip
    """One episode's control step: whether it goes on, and its next observation;
    counts its ending events and writes its readings into ``row`` (views of the log)."""
    d, variant = start
    if not world.step(d, variant, target):
        events["nan"] += 1
        return False, obs
    obs, kin = world.observe(d, variant, command, heading=heading)
    ended = world.events(kin)
    for k, v in ended.items():
        events[k] += int(v)
    rot = spatial.quat_to_mat(kin.payload_quat)
    row["forward_speed"][0] = spatial.to_local(rot, kin.payload_vel)[0]
    row["yaw_rate"][0] = kin.payload_angvel[2]
    row["agent_tilt"][0] = kin.agent_tilt
    return not any(ended.values()), obs


def _mean(x) -> float | None:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else None


def inference_rate(path: Path, steps: int = 2000, threads: int = 1) -> dict[str, float]:
    """Control steps per second of the exported team's networks alone, one
    observation per robot (batch 1), on ``threads`` cores."""
    directory = export_dir(path)
    team = Team(directory, threads=threads)
    robots = (
        team.num_agents or (team.obs_size - observations.PAYLOAD_SIZE) // observations.AGENT_SIZE
    )
    obs = np.random.default_rng(0).normal(size=(1, robots, team.obs_size)).astype(np.float32)
    for _ in range(50):  # warm-up
        team.act(obs)
    t0 = time.perf_counter()
    for _ in range(steps):
        team.act(obs)
    seconds = time.perf_counter() - t0
    return {"control_steps_per_s": steps / seconds, "steps": steps, "threads": threads}


def report(s: dict) -> list[str]:
    """The summary in three lines, as ``train.evaluate`` prints its own."""
    lo, hi = s["fall_rate_95ci"]
    speed = s["mean_forward_speed"]
    lines = [
        f"{s['scenario']}, {s['payload_mass']:g} kg, {s['command']['forward_speed']:g} m/s, "
        f"{s['command']['yaw_rate']:g} rad/s, {s['episodes']} drawn starts (seed {s['seed']}): "
        f"falls {s['falls']}/{s['episodes']} (95 % interval {100 * lo:.1f}-{100 * hi:.1f} %)",
        f"payload speed over {s['window_s'][0]:g}-{s['window_s'][1]:g} s: "
        + ("-" if speed is None else f"{speed:.3f} m/s") + f"; {s['wall_s']:.1f} s of play "
        f"({s['policy_s']:.1f} s in the networks)",
    ]  # fmt: skip
    lines += [f"note: {n}" for n in s["outside_training"]]
    return lines


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m quadteam.play", description=__doc__.splitlines()[0])
    p.add_argument("path", type=Path, metavar="RUN_OR_EXPORT_DIR")
    p.add_argument("--episodes", type=int, default=32)
    p.add_argument(
        "--speed",
        type=float,
        default=None,
        metavar="M_PER_S",
        help="commanded payload speed (default: the middle of the trained range)",
    )
    p.add_argument("--yaw-rate", type=float, default=None, metavar="RAD_PER_S")
    p.add_argument(
        "--payload-mass", type=float, default=None, metavar="KG", help="default: the run's"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--joint-noise",
        type=float,
        default=0.05,
        metavar="RAD",
        help="joint-angle noise at each episode's start (default 0.05)",
    )
    p.add_argument(
        "--out", type=Path, default=None, metavar="FILE.json", help="also write the summary here"
    )
    p.add_argument("--no-progress", action="store_true")
    return p  # fmt: skip


def main(argv: list[str] | None = None) -> dict:
    args = build_parser().parse_args(argv)
    try:
        summary = play(args.path, args.episodes, args.speed, args.yaw_rate, args.payload_mass,
                       args.seed, args.joint_noise, progress=not args.no_progress)  # fmt: skip
        if args.out is not None:
            atomic_write_text(args.out, json.dumps(summary, indent=2) + "\n")
    except (PlayError, OSError) as e:
        raise SystemExit(f"error: {e}") from None
    for line in report(summary):
        print(line)
    if args.out is not None:
        print(f"wrote {args.out}")
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
