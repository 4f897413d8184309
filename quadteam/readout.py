"""What a control step computes from the physics readings, on one environment.

:class:`Readout` holds the scenario's constants (the payload's vertices and
critical radii, the standing pose, the sensor noise's scales) and maps a
step's :class:`quadteam.readings.Readings` to the tracking targets (vertex
tracking, height adjustment, the critical line: :mod:`quadteam.targets`),
the Table III reward terms (:mod:`quadteam.rewards`), the termination events
and the observation (:mod:`quadteam.observations`; under ``scan`` it also
looks the terrain up, through the world's ``terrain_under``).  Pure functions of their
arguments: :class:`quadteam.env.TeamEnv` calls them from reset and step.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import jax.numpy as jp

from quadteam import observations, readings, rewards, targets
from quadteam.config import ScenarioConfig


class Readout:
    """The readings -> targets, reward terms, events and observation of ``config``."""

    def __init__(
        self, config: ScenarioConfig, standing: jax.Array,
        terrain_under: Callable[[dict, jax.Array], jax.Array] | None = None,
    ):  # fmt: skip
        sc = config.scene
        self.config = config
        self.standing = standing
        # (info, xy [..., 2]) -> the episode's terrain height there: the scan's lookups.
        self.terrain_under = terrain_under
        self.scan_points = config.scan.points()
        self.vertices = jp.asarray(sc.vertices)
        self.critical_radii = jp.asarray(sc.critical_radii)
        self.obs_noise_scale = observations.noise_scales(config.obs_noise)
        self.local_noise_scale = jp.asarray(observations.local_noise_scales(config.obs_noise))

    def targets(self, kin: readings.Readings, info: dict) -> dict[str, jax.Array]:
        """Each robot's tracking targets under the episode's command."""
        return targets.team_targets(
            kin, info["command"], self.vertices, self.critical_radii, self.config.targets
        )

    def reward_terms(self, kin: readings.Readings, info: dict, tgt: dict):
        """The weighted reward terms of the step (:func:`quadteam.rewards.reward_terms`)."""
        inputs = rewards.RewardInputs.of_step(
            kin, tgt, info["command"][2], info["yaw_rate_history"], info["yaw_error_history"]
        )
        cfg = self.config
        return rewards.reward_terms(inputs, cfg.weights, cfg.sharpness, cfg.reward_aggregation)

    def events(self, kin: readings.Readings) -> dict[str, jax.Array]:
        """Early-termination events, each 0.0 or 1.0."""
        cfg = self.config
        return readings.termination_events(kin, cfg.termination, cfg.scene.payload_rest_height)

    def observation(self, kin: readings.Readings, info: dict, tgt: dict | None = None) -> jax.Array:
        """Every robot's observation row (the paper's, the local one, or the
        paper's with its scan), with the scenario's sensor noise when it has any."""
        tgt = self.targets(kin, info) if tgt is None else tgt
        frame = info["heading"] if self.config.observation_frame == "command" else None
        blocks, payload = observations.blocks(kin, info["command"], tgt, self.standing, frame)
        noisy = self.config.obs_noise.on
        if noisy:
            key_a, key_p = jax.random.split(jax.random.fold_in(info["rng"], info["step"]))
            draw = functools.partial(jax.random.uniform, minval=-1.0, maxval=1.0)
        if self.config.observation == "local":
            rows = observations.local_rows(blocks, kin, tgt, frame)
            if noisy:  # each robot its own sensors: a draw per row
                rows = rows + self.local_noise_scale * draw(key_a, rows.shape)
            return rows
        if noisy:  # one draw per sensor, the same in every agent's row
            agent_scale, payload_scale = self.obs_noise_scale
            blocks = blocks + agent_scale * draw(key_a, blocks.shape)
            payload = payload + payload_scale * draw(key_p, payload.shape)
        rows = observations.assemble(blocks, payload)
        if self.config.observation != "scan":
            return rows
        scan = observations.scan_rows(
            kin, lambda xy: self.terrain_under(info, xy), self.scan_points
        )
        if noisy:  # each robot its own scanner: a draw per row, from a key of
            # its own (the paper's draws stay as they were)
            scale = observations.scan_noise_scale(self.config.obs_noise)
            scan = scan + scale * draw(jax.random.fold_in(key_a, 1), scan.shape)
        return jp.concatenate([rows, scan], axis=-1)
