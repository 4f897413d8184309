"""TeamEnv: four robots and a payload as one environment, Brax-style, on either physics.

``reset(key) -> State`` and ``step(state, action) -> State`` for one
environment; ``jax.vmap`` them for a batch (every environment keeps its own
terrain level, command and key in ``state.info``).  ``action`` is
``[num_agents, 12]``; ``state.obs`` is ``[num_agents, 196]`` (72 a robot for any
team under ``observation = "local"``, 208 under ``scan``); ``state.reward``
is the team's one shared scalar.

Each control step (100 Hz) sets the position actuators' targets, lets the
physics backend (:mod:`quadteam.physics`: MJX or MuJoCo C) run four physics
steps, then computes the tracking targets (Eq. 2, Appendix A, Eq. 3), the
Table III reward terms and the observation.  An episode ends on a fall, a
dropped or tipped payload, a non-finite simulation state (recorded as
``event/nan``) or after ``episode_length`` steps (truncation); the
environment then resets itself, keeping its terrain level, and the returned
state carries the new episode's first observation with the ending step's
reward and ``done = 1`` (Brax's auto-reset convention).  Of a just-reset
state's physics data the fields the next step reads (positions, velocities,
controls, warm start, time) are the new episode's; derived ones (sensors,
contacts, ...) still describe the ended episode's last step until that next
step recomputes them.

The physics is read only through :func:`quadteam.readings.read`; everything
computed from it goes through :class:`quadteam.readout.Readout` (targets,
reward terms, events, observation) over the pure functions of
:mod:`quadteam.targets`, :mod:`quadteam.rewards`,
:mod:`quadteam.observations` and :mod:`quadteam.terrain`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jp
import mujoco
import numpy as np

from quadteam import (
    observations,
    physics,
    readings,
    rewards,
    scene,
    spatial,
    targets,
)
from quadteam.config import ScenarioConfig, load_scenario
from quadteam.mjx_import import mjx
from quadteam.readout import Readout
from quadteam.world import State, TeamWorld

__all__ = ["State", "TeamEnv", "make_env", "shared_env", "mujoco_data_like"]


class TeamEnv(TeamWorld):
    """The collaborative-manipulation environment of the paper, on either physics
    (the scene, terrain and physics it steps: :class:`quadteam.world.TeamWorld`)."""

    def __init__(self, config: ScenarioConfig):
        super().__init__(config)
        sc = config.scene
        self.num_agents = sc.num_agents
        self.action_size = scene.NUM_JOINTS
        self.observation_size = observations.observation_size(
            sc.num_agents, config.observation, config.scan
        )
        self.dt = sc.control_dt
        resample = config.command.resample_s
        self._resample_steps = max(1, round(resample / self.dt)) if resample > 0 else 0
        self.readout = Readout(config, self._standing, self.terrain_under)

    # --- model and terrain --------------------------------------------------

    @property
    def episode_length(self) -> int:
        """Control steps before truncation (:class:`quadteam.contract.TrainableEnv`)."""
        return self.config.episode_length

    @property
    def metric_aggregation(self) -> dict[str, str]:
        """Every key of ``state.metrics`` and how an iteration aggregates it
        (:data:`quadteam.contract.AGGREGATIONS`): the reward terms, payload and
        terrain readings averaged, events counted, the finished episode's
        progress averaged over the episodes that ended."""
        return dict(METRIC_AGGREGATION)

    # --- reset --------------------------------------------------------------

    def reset(self, rng: jax.Array, level: jax.Array | int | None = None) -> State:
        """A new episode, standing still at the spawn on terrain ``level``."""
        if level is None:
            level = self.config.terrain.initial_level
        data, info, obs = self._fresh(rng, jp.asarray(level, jp.int32))
        metrics = {n: jp.zeros(()) for n in METRIC_NAMES}
        return State(data, obs, jp.zeros(()), jp.zeros(()), metrics, info)

    def _fresh(self, rng: jax.Array, level: jax.Array) -> tuple[mjx.Data, dict, jax.Array]:
        """Data, info and first observation of a new episode on ``level``."""
        data, info = self._new_episode(rng, level)
        return data, info, self.readout.observation(self._read(data, info, fresh=True), info)

    def _new_episode(self, rng: jax.Array, level: jax.Array) -> tuple[mjx.Data, dict]:
        cfg = self.config
        rng, key_variant, key_cmd = jax.random.split(rng, 3)
        variant = jax.random.randint(key_variant, (), 0, cfg.terrain.variants)
        command = self._draw_command(key_cmd)
        noise = cfg.reset_joint_noise
        if noise > 0:  # split only then: a run without noise keeps its random stream
            rng, key_noise = jax.random.split(rng)
        if self.randomizer is not None:  # likewise
            rng, key_randomize = jax.random.split(rng)

        data = self._spawn(level, variant, key_noise if noise > 0 else None, noise)

        h = cfg.targets.history_length
        info = {
            "rng": rng,
            "step": jp.zeros((), jp.int32),
            "level": level,
            "next_level": level,
            "variant": variant,
            "command": command,
            "heading": jp.zeros(()),
            "yaw_rate_history": jp.zeros(h),
            "yaw_error_history": jp.zeros(h),
            "truncation": jp.zeros(()),
        }
        if self._resample_steps:  # only then: the paper's scenarios keep their state's layout
            info["commanded_distance"] = jp.zeros(())
        if cfg.action_delay:  # the actions on their way to the controller, oldest first
            info["action_queue"] = jp.zeros((cfg.action_delay, self.num_agents, self.action_size))
        if self.randomizer is not None:  # this episode's world: {quantity: draw}
            info["randomize"] = self.randomizer.draw(key_randomize)
        return data, info

    def _draw_command(self, key: jax.Array) -> jax.Array:
        """(forward, lateral, yaw rate), each uniform in its configured range."""
        c = self.config.command
        lo, hi = np.array([c.forward_speed, c.lateral_speed, c.yaw_rate]).T
        return jax.random.uniform(key, (3,), minval=lo, maxval=hi)

    def _joystick(self, info: dict) -> dict:
        """Every ``resample_s`` seconds a new command (from the next step on),
        as a joystick would give; the heading to track goes on from where it was."""
        rng, key = jax.random.split(info["rng"])
        due = (info["step"] > 0) & (info["step"] % self._resample_steps == 0)
        command = jp.where(due, self._draw_command(key), info["command"])
        return {**info, "rng": rng, "command": command}

    # --- step ---------------------------------------------------------------

    def step(self, state: State, action: jax.Array) -> State:
        """One control step: action ``[A, 12]`` in, the next state out."""
        cfg = self.config
        info = state.info
        if self._resample_steps:
            info = self._joystick(info)
        action = self._check_action(action)
        if cfg.action_delay:  # the controller acts on the action of action_delay steps ago
            queue = info["action_queue"]
            info = {**info, "action_queue": jp.concatenate([queue[1:], action[None]])}
            action = queue[0]
        data = state.data.replace(ctrl=self._ctrl(state.data.ctrl, action))
        if cfg.push.on:
            data, info = self._push(data, info)
        params = None if self.randomizer is None else self.randomizer.values(info["randomize"])
        data = self.physics.step(data, info["level"], info["variant"], params)
        finite = jp.all(jp.isfinite(data.qpos)) & jp.all(jp.isfinite(data.qvel))

        kin = self._read(data, info)
        info, commanded_distance = self._advance(info, kin)

        out = self.readout
        tgt = out.targets(kin, info)
        terms = out.reward_terms(kin, info, tgt)
        reward = rewards.combine(terms, cfg.weights)
        events = out.events(kin)
        events["nan"] = 1.0 - finite.astype(jp.float32)
        terminated = jp.clip(sum(events.values()), 0.0, 1.0)
        truncated = (info["step"] >= cfg.episode_length).astype(jp.float32) * (1.0 - terminated)
        done = jp.maximum(terminated, truncated)
        events["truncation"] = truncated
        info["truncation"] = truncated

        obs = out.observation(kin, info, tgt)
        metrics = _step_metrics(cfg, terms, events, kin, info, commanded_distance)
        # A non-finite simulation ends the episode with no reward and no
        # non-finite number leaking into the learner.
        reward = jp.where(finite, reward, 0.0)
        obs = jp.where(finite, obs, 0.0)
        metrics = {k: jp.where(finite, v, 0.0) for k, v in metrics.items()}
        metrics["event/nan"] = events["nan"]
        _check_metric_names(metrics)  # at trace time: free

        state = State(data, obs, reward, done, metrics, info)
        return self._auto_reset(state)

    def _advance(self, info: dict, kin: readings.Readings) -> tuple[dict, jax.Array]:
        """The episode's clock, heading and yaw histories one step on; with
        the distance the command asked for by now."""
        heading = info["heading"] + info["command"][2] * self.dt
        yaw_error = targets.wrap_angle(kin.payload_euler[2] - heading)
        push = targets.push_history
        info = {
            **info,
            "step": info["step"] + 1,
            "heading": heading,
            "yaw_rate_history": push(info["yaw_rate_history"], kin.payload_angvel[2]),
            "yaw_error_history": push(info["yaw_error_history"], yaw_error),
        }
        speed = jp.linalg.norm(info["command"][:2])
        if not self._resample_steps:
            return info, speed * info["step"] * self.dt
        # The commanded path changes speed: integrate it.
        info["commanded_distance"] = info["commanded_distance"] + speed * self.dt
        return info, info["commanded_distance"]

    def _check_action(self, action: jax.Array) -> jax.Array:
        """The action as ``[A, 12]``, or a ValueError saying what was expected (trace time)."""
        want = (self.num_agents, self.action_size)
        if jp.shape(action) != want:
            raise ValueError(f"action has shape {jp.shape(action)}; expected {want}")
        return action

    def _auto_reset(self, state: State) -> State:
        rng, key_reset = jax.random.split(state.info["rng"])
        data0, info0, obs0 = self._fresh(key_reset, self._level_after(state))
        done = state.done > 0

        def pick(fresh, old):
            return jp.where(done, fresh, old)

        # Of mjx.Data only what the next mjx.step reads is swapped in (the
        # rest it recomputes): selecting the whole constraint workspace of
        # every environment every step costs as much memory traffic again.
        data = state.data.replace(
            **{k: pick(getattr(data0, k), getattr(state.data, k)) for k in physics.CARRIED}
        )
        info = jax.tree.map(pick, info0, state.info)
        info["rng"] = rng
        info["truncation"] = state.info["truncation"]
        obs = jp.where(done, obs0, state.obs)
        return state.replace(data=data, obs=obs, info=info)

    def _level_after(self, state: State) -> jax.Array:
        """Terrain level of the episode that follows ``state``'s."""
        return self.curriculum.level_after(
            state.info["level"],
            state.info["next_level"],
            state.metrics["episode/distance"],
            state.metrics["episode/commanded_distance"],
        )


# --- The metrics of every step: one table --------------------------------
#
# ``state.metrics`` holds exactly these keys (reset starts them at 0, step
# checks at trace time that it computed every one and no other); the
# trainer averages ``reward/*`` and ``payload/*`` over samples and sums
# ``event/*`` over the iteration.

EVENTS = {
    "fall": "a trunk below termination.min_trunk_height above its terrain, or "
    "tilted more than termination.max_trunk_tilt",
    "payload_drop": "the payload's centre termination.max_payload_drop below its rest height",
    "payload_tilt": "the payload tilted more than termination.max_payload_tilt",
    "nan": "a non-finite physics state (the step's reward and observation are zeroed)",
    "truncation": "episode_length steps reached",
}
"""``event/<name>``: 1.0 on the step it happens (every event but truncation ends
the episode as a termination)."""
PROGRESS = {
    "payload/forward_speed": "the payload's velocity along its own x axis (m/s)",
    "payload/yaw_rate": "the payload's world yaw rate (rad/s)",
    "episode/distance": "the payload's planar distance from the spawn (m)",
    "episode/commanded_distance": "command speed x elapsed time: where it should be (m)",
    "terrain/level": "the terrain level under the team",
}
METRIC_NAMES = (
    *(f"reward/{n}" for n in rewards.TERM_NAMES),
    *(f"event/{n}" for n in EVENTS),
    *PROGRESS,
)
"""Every key of ``state.metrics`` (``reward/<term>`` is the weighted term)."""
METRIC_AGGREGATION = {
    name: "sum" if name.startswith("event/") else
    "done_mean" if name.startswith("episode/") else "mean"
    for name in METRIC_NAMES
}  # fmt: skip
"""How the trainer aggregates each metric over an iteration (:mod:`quadteam.contract`)."""


def _step_metrics(cfg, terms: dict, events: dict, kin, info: dict, commanded_distance) -> dict:
    """``state.metrics`` of a step: the weighted reward terms, the events and
    the progress readings of :data:`PROGRESS`."""
    weights = cfg.weights.as_dict()
    metrics = {f"reward/{n}": weights[n] * terms[n] for n in rewards.TERM_NAMES}
    metrics.update({f"event/{n}": v for n, v in events.items()})
    forward = spatial.to_local(spatial.quat_to_mat(kin.payload_quat), kin.payload_vel)[0]
    metrics.update(
        {
            "payload/forward_speed": forward,
            "payload/yaw_rate": kin.payload_angvel[2],
            # Progress of the episode so far; read where done = 1 it is the
            # finished episode's (the adaptive curriculum's measure).
            "episode/distance": jp.linalg.norm(kin.payload_pos[:2]),
            "episode/commanded_distance": commanded_distance,
            "terrain/level": info["level"].astype(jp.float32),
        }
    )
    return metrics


def _check_metric_names(metrics: dict) -> None:
    if set(metrics) != set(METRIC_NAMES):
        raise AssertionError(
            f"step computed metrics {sorted(set(metrics) ^ set(METRIC_NAMES))} that are "
            "not (or not all) in env.METRIC_NAMES: update the table"
        )


def make_env(scenario: str | ScenarioConfig = "straight", **overrides: Any) -> TeamEnv:
    """The environment for a scenario (``straight``, ``curve``, ``terrain``).

    ``overrides`` change any scenario field by its name or dotted path, e.g.
    ``make_env("straight", payload_mass=20.0, forward_speed=(1.0, 1.0))``; a
    ready :class:`ScenarioConfig` is taken as it is.
    """
    if isinstance(scenario, ScenarioConfig):
        if overrides:
            raise ValueError("overrides need a scenario name, not a ScenarioConfig")
        return TeamEnv(scenario)
    return TeamEnv(load_scenario(scenario, **overrides))


# Environments built in this process, by their config (the newest last).
# Four: a sweep's mass rows (5, 8, 10 and 30 kg) over several seeds' runs
# visit four worlds in turn, and a cache of three missed on each (make
# results built 44 environments and compiled 43 rollouts for its 33 worlds).
_BUILT: dict = {}
_BUILT_MAX = 4


def shared_env(config: ScenarioConfig) -> TeamEnv:
    """The environment of ``config``: the one already built in this process for
    an equal config (the last three kept), or a new one.  A second training or
    evaluation of one world in a process (a notebook, a chain of runs, a sweep,
    the test suite) then reuses what was compiled for it: the runner's
    training iteration (:func:`quadteam.ppo.runner.compile_iteration`), the
    evaluation's rollout (:func:`quadteam.evaluate.evaluate`).  A TeamEnv is
    not changed after it is built (``use_terrain`` only sets the model the
    video renders)."""
    # Keyed on the physics that will run (auto resolved), so a run and its
    # resume (config.json names the choice) share one environment.
    backend = physics.resolve_backend(config.backend, flat=config.flat)
    config = dataclasses.replace(config, backend=backend)
    env = _BUILT.pop(config, None) or TeamEnv(config)
    _BUILT[config] = env
    while len(_BUILT) > _BUILT_MAX:
        _BUILT.pop(next(iter(_BUILT)))
    return env


def mujoco_data_like(env: TeamEnv, state: State) -> mujoco.MjData:
    """A MuJoCo C ``MjData`` holding an (unbatched) env state's qpos, qvel, ctrl.

    Sets ``env.mj_model``'s heightfield to the state's terrain, so MuJoCo C
    steps the same scene MJX does.
    """
    env.use_terrain(int(state.info["level"]), int(state.info["variant"]))
    d = mujoco.MjData(env.mj_model)
    d.qpos[:] = np.asarray(state.data.qpos)
    d.qvel[:] = np.asarray(state.data.qvel)
    d.ctrl[:] = np.asarray(state.data.ctrl)
    mujoco.mj_forward(env.mj_model, d)
    return d
