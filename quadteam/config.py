"""Scenario configuration: what the robots must do.  Typed, frozen, checked.

A scenario (``envs/scenarios/<name>.toml``) sets the command, the reward
weights, the terrain and anything else that differs from the defaults here.
``load_scenario(name, **overrides)`` reads it and applies overrides, given
either by a field's own name where that is unambiguous (``payload_mass=10``)
or by its dotted path (``command.yaw_rate=(-0.2, -0.2)``).  Every value is
checked when its dataclass is built: a bad one raises ``ValueError`` naming
the field.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from typing import Any

from quadteam.checks import (
    NON_NEGATIVE,
    POSITIVE,
    at_least,
    between,
    check_type,
    one_of,
    ordered_pair,
    require,
    validate,
)

# The scenario files, and names the CLIs offer, where --help reads them without JAX.
from quadteam.choices import BACKENDS, SCENARIO_DIR, parse_bool, scenario_names  # noqa: F401
from quadteam.observations import FRAMES, OBSERVATIONS, ScanConfig
from quadteam.randomize import RandomizeConfig
from quadteam.rewards import AGGREGATIONS, Sharpness, Weights
from quadteam.scene import STANDING_HEIGHT, SceneConfig
from quadteam.terrain import TerrainConfig


@dataclasses.dataclass(frozen=True)
class CommandConfig:
    """The payload's command, drawn uniformly per episode from each [low, high].

    Equal bounds fix the command; a range gives the parameterized-velocity
    policy of Section IV-C.
    """

    forward_speed: tuple[float, float] = (0.5, 1.0)
    """Payload-frame x velocity (m/s)."""
    lateral_speed: tuple[float, float] = (0.0, 0.0)
    """Payload-frame y velocity (m/s)."""
    yaw_rate: tuple[float, float] = (0.0, 0.0)
    """Payload yaw rate (rad/s); the paper's curve motion uses -0.2."""
    resample_s: float = 0.0
    """A joystick: every ``resample_s`` seconds of an episode the command is
    drawn again from the same ranges (0: once per episode, the paper's)."""

    def __post_init__(self):
        pairs = {f.name: ordered_pair() for f in dataclasses.fields(self) if f.name != "resample_s"}
        validate(self, {**pairs, "resample_s": at_least(0.0)})
        for name, limit, unit in COMMAND_LIMITS:
            lo, hi = getattr(self, name)
            why = f"must lie within +-{limit} {unit} (what four such robots can walk)"
            require(-limit <= lo and hi <= limit, name, (lo, hi), why)


# Commands beyond these are no walking gait of an ANYmal-sized robot (Table
# II: legs of 2 x 0.25 m; legged_gym's ANYmal commands reach 1 m/s, 1 rad/s):
# refused rather than trained or evaluated in silence.
COMMAND_LIMITS = (
    ("forward_speed", 2.0, "m/s"),
    ("lateral_speed", 1.0, "m/s"),
    ("yaw_rate", 1.0, "rad/s"),
)


MAX_ACTION_DELAY = 3
"""Control steps of action latency a scenario may ask for (30 ms)."""


@dataclasses.dataclass(frozen=True)
class TargetConfig:
    """Constants of the tracking targets (Eq. 3 and Table III)."""

    h0: float = STANDING_HEIGHT
    """Initial agent height above terrain (the standing pose's 0.49 m)."""
    k_h: float = 0.1
    """Height change per metre off the critical line (Eq. 3)."""
    h_min: float = 0.40
    """Lowest stable trunk height above terrain (Eq. 3)."""
    h_max: float = 0.52
    """Highest stable trunk height above terrain (Eq. 3)."""
    history_length: int = 12
    """Length of the yaw-rate and yaw histories (Appendix B: 12)."""

    def __post_init__(self):
        validate(self, {"h0": POSITIVE, "k_h": NON_NEGATIVE, "history_length": at_least(1)})
        require(
            0 < self.h_min <= self.h0 <= self.h_max,
            "h_min, h0, h_max",
            (self.h_min, self.h0, self.h_max),
            "need 0 < h_min <= h0 <= h_max",
        )


@dataclasses.dataclass(frozen=True)
class PushConfig:
    """Velocity kicks (legged_gym's ``push_robots``; off in the paper's scenarios).

    Every ``every_s`` seconds of an episode the payload's and each robot
    base's horizontal velocity jump by the given speed, each in its own
    random direction: the same kick under MJX and MuJoCo C, written into the
    state's velocities before the physics step.
    """

    payload_speed: float = 0.0
    """Horizontal kick on the payload (m/s); 0: none."""
    robot_speed: float = 0.0
    """Horizontal kick on each robot's base (m/s); 0: none."""
    every_s: float = 3.0
    """Seconds between kicks (the first at ``every_s``)."""

    def __post_init__(self):
        speed = between(0.0, 2.0)
        validate(self, {"payload_speed": speed, "robot_speed": speed, "every_s": POSITIVE})

    @property
    def on(self) -> bool:
        return self.payload_speed > 0 or self.robot_speed > 0


@dataclasses.dataclass(frozen=True)
class ObsNoiseConfig:
    """Sensor noise: a uniform draw in +-value added to each observation block
    at every step (legged_gym's ``noise_scales``; 0 everywhere in the paper's
    scenarios).  SI units of the block."""

    joint_pos: float = 0.0
    """Joint angles (rad)."""
    joint_vel: float = 0.0
    """Joint velocities (rad/s)."""
    base_euler: float = 0.0
    """Each trunk's roll, pitch, yaw (rad)."""
    base_angvel: float = 0.0
    """Each trunk's angular velocity (rad/s)."""
    base_vel: float = 0.0
    """Each trunk's linear velocity in its own frame (m/s)."""
    payload: float = 0.0
    """Every payload reading: position (m), angles (rad), velocities (m/s, rad/s)."""

    def __post_init__(self):
        validate(self, {f.name: between(0.0, 10.0) for f in dataclasses.fields(self)})

    @property
    def on(self) -> bool:
        return any(getattr(self, f.name) > 0 for f in dataclasses.fields(self))

    def scaled(self, scale: float) -> ObsNoiseConfig:
        return dataclasses.replace(
            self, **{f.name: scale * getattr(self, f.name) for f in dataclasses.fields(self)}
        )


# The sensor noise an evaluation's ``obs_noise_scale`` multiplies: legged_gym's
# ``noise_scales`` (dof_pos 0.01, dof_vel 1.5, ang_vel 0.2, gravity 0.05,
# lin_vel 0.1), with 0.02 on the payload's readings.
REFERENCE_OBS_NOISE = ObsNoiseConfig(
    joint_pos=0.01, joint_vel=1.5, base_euler=0.05, base_angvel=0.2, base_vel=0.1, payload=0.02
)


@dataclasses.dataclass(frozen=True)
class TerminationConfig:
    """When an episode ends early (a fall or a dropped payload)."""

    min_trunk_height: float = 0.25
    """A robot whose trunk is lower than this above the terrain has fallen."""
    max_trunk_tilt: float = 1.0
    """A robot tilted more than this (rad, from upright) has fallen."""
    max_payload_drop: float = 0.3
    """The payload has dropped when its centre sinks this far below its resting
    height above the terrain beneath it."""
    max_payload_tilt: float = 0.6
    """The payload has tipped when tilted more than this (rad, from level)."""

    def __post_init__(self):
        validate(
            self,
            {
                "min_trunk_height": POSITIVE,
                "max_trunk_tilt": (lambda v: 0 < v <= math.pi, "must lie in (0, pi]"),
                "max_payload_drop": POSITIVE,
                "max_payload_tilt": (lambda v: 0 < v <= math.pi, "must lie in (0, pi]"),
            },
        )


@dataclasses.dataclass(frozen=True)
class ScenarioConfig:
    """Everything the environment needs to know."""

    name: str = "straight"
    scene: SceneConfig = SceneConfig()
    command: CommandConfig = CommandConfig()
    targets: TargetConfig = TargetConfig()
    weights: Weights = Weights()
    sharpness: Sharpness = Sharpness()
    terrain: TerrainConfig = TerrainConfig()
    termination: TerminationConfig = TerminationConfig()
    push: PushConfig = PushConfig()
    obs_noise: ObsNoiseConfig = ObsNoiseConfig()
    randomize: RandomizeConfig = RandomizeConfig()
    episode_length: int = 400
    """Control steps per episode before truncation (Section IV-A: 400)."""
    action_scale: float = 0.5
    """Desired joint position = standing pose + action_scale * action (rad)."""
    reward_aggregation: str = "team_mean"
    """How a per-agent exp term becomes the team's: ``team_mean`` (the mean of
    the agents' exp terms, in [0, 1] for any team size) or ``stacked`` (one exp
    of the norm of all agents' errors stacked, the paper's matrix notation read
    literally); see :mod:`quadteam.rewards`."""
    backend: str = "auto"
    """Physics: ``mjx`` (MuJoCo MJX, jitted), ``mjx-warp`` (MJX through Warp),
    ``mujoco`` (MuJoCo C on every CPU core) or ``auto`` (``mujoco`` on a CPU;
    on one GPU ``mjx-warp`` where Warp is installed, else ``mjx``); see
    :func:`quadteam.physics.resolve_backend`."""
    action_delay: int = 0
    """Control steps between a policy's action and the PD controller acting on
    it: 0 (the paper's) applies each action in the step it is computed; 1 is
    a one-step (10 ms) latency, as a real team's sensing, inference and
    communication add; the controller holds the standing pose until the
    first action arrives."""
    reset_joint_noise: float = 0.0
    """Half-width (rad) of a uniform draw added to each robot's 12 joint angles
    at every reset, a draw per environment and episode.  0 (the default, as
    the paper gives none): every episode starts from the same standing pose,
    so on flat ground a deterministic policy repeats one episode; evaluations
    set their own (:class:`quadteam.evaluate.EvalConfig`)."""

    observation: str = "paper"
    """What each robot's network reads: ``paper`` (Section II-B: every robot's
    46 numbers and the payload's 12, 196 for four robots), ``local`` (its
    own block, its vertex and the payload seen from its trunk, and its two
    neighbours on the payload: 72 numbers for any team size) or ``scan``
    (the paper's row with the robot's own terrain height scan appended: 208
    for four robots on the default grid); see :mod:`quadteam.observations`."""
    scan: ScanConfig = ScanConfig()
    """The grid of the terrain height scan (``observation = "scan"`` only)."""
    observation_frame: str = "world"
    """Where the observation's world-frame fields are read: ``world`` (the
    paper's) or ``command``, the frame of the commanded heading, which turns
    with the yaw-rate command (beyond the paper; the same numbers while that
    command is 0); see :data:`quadteam.observations.FRAMES`."""

    @property
    def flat(self) -> bool:
        """No heightfield terrain at any level: the scene stands on a plane."""
        return not any(self.terrain.zscales)

    def __post_init__(self):
        validate(
            self,
            {
                "observation": one_of(OBSERVATIONS),
                "observation_frame": one_of(FRAMES),
                "episode_length": at_least(1),
                "reset_joint_noise": between(0.0, 0.5),
                "action_delay": between(0, MAX_ACTION_DELAY),
                "action_scale": POSITIVE,
                "backend": one_of(BACKENDS),
                "reward_aggregation": one_of(AGGREGATIONS),
            },
        )
        require(
            self.observation == "scan" or self.scan == ScanConfig(),
            "scan",
            self.scan,
            f"sets a grid that observation={self.observation} does not read (set "
            "observation=scan, or leave scan out)",
        )
        require(
            self.terrain.zscale_max <= self.scene.terrain_max_height,
            "terrain.zscale_max",
            self.terrain.zscale_max,
            f"exceeds scene.terrain_max_height={self.scene.terrain_max_height}",
        )


def load_scenario(name: str, **overrides: Any) -> ScenarioConfig:
    """Reads ``envs/scenarios/<name>.toml`` and applies ``overrides``."""
    path = SCENARIO_DIR / f"{name}.toml"
    if not path.exists():
        raise ValueError(f"scenario={name!r} is unknown; known: {', '.join(scenario_names())}")
    with path.open("rb") as f:
        tree: dict[str, Any] = tomllib.load(f)
    tree["name"] = name
    for key, value in overrides.items():
        _set_path(tree, _resolve(key), value)
    return from_dict(ScenarioConfig, tree)


def override_scenario(cfg: ScenarioConfig, **overrides: Any) -> ScenarioConfig:
    """``cfg`` with ``overrides`` applied (the names :func:`load_scenario` takes).

    For a world rebuilt from a run's recorded ``config.json`` rather than
    from the scenario file: what the run trained in, changed only where named.
    """
    tree = dataclasses.asdict(cfg)
    for key, value in overrides.items():
        _set_path(tree, _resolve(key), value)
    return from_dict(ScenarioConfig, tree)


def _leaf_paths(cls, prefix: str = "") -> dict[str, list[str]]:
    """Leaf field name -> dotted paths where it occurs in ``cls``."""
    out: dict[str, list[str]] = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        path = f"{prefix}{f.name}"
        sub = hints[f.name]
        if dataclasses.is_dataclass(sub):
            for leaf, paths in _leaf_paths(sub, path + ".").items():
                out.setdefault(leaf, []).extend(paths)
        else:
            out.setdefault(f.name, []).append(path)
    return out


def _resolve(key: str) -> str:
    key = key.replace("__", ".")
    leaves = _leaf_paths(ScenarioConfig)
    all_paths = {p for paths in leaves.values() for p in paths}
    if key in all_paths:
        return key
    paths = leaves.get(key, [])
    if len(paths) == 1:
        return paths[0]
    if len(paths) > 1:
        raise ValueError(f"override {key!r} is ambiguous: name one of {', '.join(paths)}")
    import difflib

    near = difflib.get_close_matches(key, sorted(all_paths | set(leaves)), n=3, cutoff=0.75)
    hint = f" (did you mean {' or '.join(near)}?)" if near else ""
    raise ValueError(f"override {key!r} names no scenario field{hint}")


def _set_path(tree: dict, path: str, value: Any) -> None:
    *heads, leaf = path.split(".")
    for h in heads:
        tree = tree.setdefault(h, {})
    tree[leaf] = value


def from_dict(cls, tree: dict, prefix: str = ""):
    """Builds dataclass ``cls`` from a nested dict (as ``dataclasses.asdict`` writes it)."""
    if not isinstance(tree, dict):
        raise ValueError(f"{prefix.rstrip('.') or cls.__name__}={tree!r} must be a table of fields")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(tree) - names
    if unknown:
        raise ValueError(f"unknown field(s) {', '.join(prefix + u for u in sorted(unknown))}")
    kwargs = {}
    for key, value in tree.items():
        typ = hints[key]
        if dataclasses.is_dataclass(typ):
            kwargs[key] = from_dict(typ, value, f"{prefix}{key}.")
            continue
        check_type(f"{prefix}{key}", typ, value)
        if typing.get_origin(typ) is tuple:
            kind = int if typing.get_args(typ)[0] is int else float
            kwargs[key] = tuple(kind(v) for v in value)
        else:
            kwargs[key] = value
    try:
        return cls(**kwargs)
    except ValueError as e:
        message = str(e) if not prefix or str(e).startswith(prefix) else f"{prefix}{e}"
        raise ValueError(message) from None
