"""The world a :class:`quadteam.env.TeamEnv` steps: scene, terrain and physics.

:class:`TeamWorld` builds what a scenario stands on (the zScale-indexed
heightfield buffers of the terrain curriculum, the MuJoCo model, the domain
randomizer and the physics backend) and answers what the environment asks
of it: the model and heights of a terrain, the readings of a physics state,
a new episode's standing start, a kick, and a state's checkpoint form.  The
MDP (commands, targets, rewards, terminations, observations, auto-reset) is
:class:`quadteam.env.TeamEnv`'s, which builds on it.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jp
import numpy as np
from flax import struct

from quadteam import curriculum, physics, randomize, readings, scene, terrain
from quadteam.config import ScenarioConfig
from quadteam.mjx_import import mjx


@struct.dataclass
class State:
    """One environment's state (MuJoCo Playground's layout)."""

    data: mjx.Data
    obs: jax.Array  # [A, obs_size]
    reward: jax.Array  # []
    done: jax.Array  # [] 1.0 when the step ended the episode
    metrics: dict[str, jax.Array]
    info: dict[str, Any]


class TeamWorld:
    """A scenario's scene, terrain curriculum buffers and physics backend."""

    def __init__(self, config: ScenarioConfig):
        self.config = config
        sc = config.scene
        # Terrain curriculum buffers: heights [L, V, nrow, ncol] in metres, and
        # the same as MuJoCo heightfield data (normalized by the elevation scale).
        self.terrain_heights = terrain.level_buffers(
            config.terrain, sc.grid_shape, sc.terrain_resolution
        )
        num_levels, num_variants = self.terrain_heights.shape[:2]
        self.num_levels = num_levels
        self.curriculum = curriculum.Curriculum.from_terrain(config.terrain, num_levels)
        self._heights = jp.asarray(self.terrain_heights)
        # Flat-only scenarios (straight, curve) stand on a plane: fewer contacts
        # than a heightfield and no per-environment gather of terrain per step.
        self.flat = not np.any(self.terrain_heights)
        self.mj_model, self.index = scene.build_model(sc, flat=self.flat)
        # Heightfield data of every (level, variant), normalized by the
        # elevation scale as MuJoCo stores it; None on a plane.
        self._hfield_data = (
            None
            if self.flat
            else self.terrain_heights.reshape(num_levels, num_variants, -1) / sc.terrain_max_height
        )
        # Domain randomization: per-environment model values, drawn at reset.
        self.randomizer = (
            randomize.Randomizer(config.randomize, self.mj_model, self.index, sc.num_agents)
            if config.randomize.on
            else None
        )
        self.physics = physics.make_physics(
            config.backend, self.mj_model, self._hfield_data, sc.n_substeps, self.randomizer,
            bank_model=lambda tiles, atlases: (
                scene.build_model(sc, tiles=tiles, atlases=atlases)[0],
                [scene.tile_offset(sc, tiles, k) for k in range(tiles[0] * tiles[1])],
            ),
        )  # fmt: skip
        self.backend = self.physics.name
        if config.backend != self.backend:  # auto, resolved: config.json says which ran
            self.config = dataclasses.replace(config, backend=self.backend)
        self.terrain_origin = (
            sc.terrain_center[0] - 0.5 * sc.terrain_size[0],
            sc.terrain_center[1] - 0.5 * sc.terrain_size[1],
        )

        self._standing = jp.asarray(scene.STANDING_POSE)
        self._qpos0 = jp.asarray(scene.standing_qpos(self.mj_model, self.index, sc))
        # How high each robot of a new episode stands on each terrain, [L, V, A]:
        # a table made once, so a reset (every step, under auto-reset) looks it up.
        footprints = scene.foot_footprints(self.mj_model, self.index, self._qpos0)
        root_xy = np.asarray(self._qpos0)[self.index.root_qpos[:, :2]]
        self._spawn_lifts = jp.asarray(np.array([
            [terrain.spawn_lift(h, root_xy, footprints, self.terrain_origin, sc.terrain_resolution)
             for h in level]
            for level in self.terrain_heights
        ], np.float32))  # fmt: skip
        self._data0 = self.physics.make_data()

        self._push_steps = max(1, round(config.push.every_s / sc.control_dt))

    @property
    def mjx_model(self) -> mjx.Model:
        """The MJX model (``mjx`` backend only)."""
        return self._mjx_physics().mjx_model

    def model_at(self, level: jax.Array, variant: jax.Array) -> mjx.Model:
        """The MJX model with the heightfield of terrain ``(level, variant)`` (``mjx`` only)."""
        return self._mjx_physics().model_at(level, variant)

    def _mjx_physics(self) -> physics.MjxPhysics:
        if not isinstance(self.physics, physics.MjxPhysics):
            raise ValueError(
                f"this environment runs on the {self.backend!r} backend; an MJX model "
                "needs backend='mjx' (or 'mjx-warp')"
            )
        return self.physics

    def use_terrain(self, level: int, variant: int) -> None:
        """Puts terrain ``(level, variant)`` into ``mj_model`` (for MuJoCo C and rendering)."""
        if self.flat:
            return  # a plane: every level of a flat curriculum is the same ground
        self.mj_model.hfield_data[:] = self._hfield_data[level, variant]

    def heights_at(self, level: jax.Array, variant: jax.Array) -> jax.Array:
        """``[nrow, ncol]`` terrain heights of ``(level, variant)``."""
        if self.flat:
            return self._heights[0, 0]  # a constant: lookups fold away
        return self._heights[level, variant]

    def terrain_height(self, heights: jax.Array, xy: jax.Array) -> jax.Array:
        """Height of the terrain ``heights`` under ``xy [..., 2]``."""
        return terrain.height_at(
            heights, xy, self.terrain_origin, self.config.scene.terrain_resolution
        )

    def terrain_under(self, info: dict, xy: jax.Array) -> jax.Array:
        """Height under ``xy [..., 2]`` of the terrain of ``info``'s episode."""
        return self.terrain_height(self.heights_at(info["level"], info["variant"]), xy)

    def set_level(self, state: State, level: jax.Array) -> State:
        """Moves an environment to terrain ``level`` from its next episode on.

        The running episode keeps its terrain: ``info["level"]`` is the
        terrain under the team now, ``info["next_level"]`` the one the next
        reset uses (under the adaptive curriculum the reset decides itself).
        """
        level = jp.clip(jp.asarray(level, jp.int32), 0, self.num_levels - 1)
        return state.replace(info={**state.info, "next_level": level})

    def _ctrl(self, ctrl: jax.Array, action: jax.Array) -> jax.Array:
        """Desired joint positions: standing pose + action_scale * action."""
        target = self._standing + self.config.action_scale * action  # [A, 12]
        return ctrl.at[self.index.actuators.ravel()].set(target.ravel())

    def _read(self, data, info: dict, fresh: bool = False) -> readings.Readings:
        """The physics state as the targets, rewards and observations see it."""
        heights = self.heights_at(info["level"], info["variant"])
        return readings.read(self.index, data, heights, self.terrain_height, fresh)

    def _spawn(self, level: jax.Array, variant: jax.Array, key_noise, noise: float):
        """The physics data of a new episode: every robot under its vertex,
        standing as on flat ground at the highest terrain under its feet
        (:func:`quadteam.terrain.spawn_lift`), the payload resting level on the
        highest support, the joints moved by a uniform draw in +-``noise``
        (``key_noise`` None: none), the controllers holding the standing pose."""
        idx = self.index
        qpos = self._qpos0
        # Each robot stands as on flat ground where its highest foot is
        # (quadteam.play's reset does the same).
        lift = self._spawn_lifts[level, variant]  # [A]
        qpos = qpos.at[idx.root_qpos[:, 2]].add(lift)
        payload_z = self.config.scene.payload_rest_height + jp.max(lift) + 0.005
        qpos = qpos.at[idx.payload_qpos[2]].set(payload_z)
        if key_noise is not None:
            jitter = jax.random.uniform(
                key_noise, idx.joint_qpos.shape, minval=-noise, maxval=noise
            )
            qpos = qpos.at[idx.joint_qpos].add(jitter)
        standing = jp.tile(self._standing, self.config.scene.num_agents)
        ctrl = jp.zeros(self.mj_model.nu).at[idx.actuators.ravel()].set(standing)
        data0 = self._data0
        if self.backend == "mjx-warp":
            # Warp's contact buffers are the batch's, not each environment's, so
            # vmap leaves them unbatched and jit would hand back _data0's own
            # arrays, which a donating caller (the training iteration) deletes.
            data0 = jax.tree.map(jp.copy, data0)
        return data0.replace(qpos=qpos, ctrl=ctrl)

    def _push(self, data, info: dict):
        """Every ``push.every_s`` seconds: a horizontal velocity kick of the
        configured speed on the payload and on each robot's base, each in its
        own random direction (written into ``qvel``, so both backends see it)."""
        push, idx = self.config.push, self.index
        rng, key = jax.random.split(info["rng"])
        due = (info["step"] > 0) & (info["step"] % self._push_steps == 0)
        angle = jax.random.uniform(key, (self.config.scene.num_agents + 1,), maxval=2 * jp.pi)
        kick = jp.stack([jp.cos(angle), jp.sin(angle)], axis=-1) * due  # [A + 1, 2]
        qvel = data.qvel.at[idx.payload_qvel[:2]].add(push.payload_speed * kick[0])
        qvel = qvel.at[idx.root_qvel[:, :2]].add(push.robot_speed * kick[1:])
        return data.replace(qvel=qvel), {**info, "rng": rng}

    # --- checkpoints --------------------------------------------------------

    def state_to_checkpoint(self, state: State) -> dict:
        """The part of a (batched) state a checkpoint must hold to continue exactly.

        Of ``mjx.Data`` only what the next ``mjx.step`` reads before
        recomputing the rest: positions, velocities, controls, the solver's
        warm start and time.  A few kilobytes per environment instead of the
        whole constraint workspace.
        """
        d = state.data
        data = {k: getattr(d, k) for k in physics.CARRIED if getattr(d, k).size}
        return {
            "data": data,
            **{k: getattr(state, k) for k in ("obs", "reward", "done")},
            "metrics": state.metrics,
            "info": state.info,
        }

    def state_from_checkpoint(self, tree: dict) -> State:
        """Inverse of :meth:`state_to_checkpoint` (batched or not)."""
        carried = tree["data"]  # empty fields (act, for a model without it) left out
        batch_shape = carried["qpos"].shape[:-1]

        def fill(**fields):
            return self._data0.replace(**fields)

        for _ in batch_shape:
            fill = jax.vmap(fill)
        # Built under jit, like a step's output: eager broadcasts of the
        # device-committed template are committed arrays, and jit keys its
        # cache on that, so the first step after a restore would compile the
        # step a second time (a minute or more under MJX on a CPU).
        rest = {k: tree[k] for k in ("obs", "reward", "done", "metrics", "info")}
        data, rest = jax.jit(lambda c, r: (fill(**c), r))(carried, rest)
        return State(data, rest["obs"], rest["reward"], rest["done"], rest["metrics"], rest["info"])
