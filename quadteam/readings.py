"""What the environment reads from the physics, whichever backend ran it.

:func:`read` turns a backend's state (``qpos``, ``qvel`` and the sensor
readings, the same names on ``mjx.Data`` and :class:`quadteam.physics.
PhysicsData`) into :class:`Readings`: trunk and payload poses and twists,
joints, feet and actuator forces, plus the terrain heights under them.
Targets, rewards and observations read only this: a real robot's senses
(joint encoders, IMU, foot positions and contacts, motor currents) plus the
payload's pose and twist.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jp
from flax import struct

from quadteam import scene, spatial

# A foot closer than this to the terrain (m) counts as touching it: loaded
# feet sink about 1 mm into the contact, swinging feet clear it by centimetres.
FOOT_CONTACT_MARGIN = 0.005


@struct.dataclass
class Readings:
    """One environment's physics as the targets, rewards and observations see it."""

    agent_pos: jax.Array  # [A, 3] trunk position
    agent_rot: jax.Array  # [A, 3, 3] trunk orientation
    agent_euler: jax.Array  # [A, 3] roll pitch yaw
    agent_tilt: jax.Array  # [A]
    agent_vel: jax.Array  # [A, 3] world linear velocity
    agent_angvel: jax.Array  # [A, 3] trunk-frame angular velocity
    joint_pos: jax.Array  # [A, 12]
    joint_vel: jax.Array  # [A, 12]
    agent_terrain: jax.Array  # [A] terrain height under each trunk
    payload_pos: jax.Array  # [3]
    payload_quat: jax.Array  # [4]
    payload_euler: jax.Array  # [3]
    payload_vel: jax.Array  # [3] world
    payload_angvel: jax.Array  # [3] world
    payload_terrain: jax.Array  # [] terrain height under the payload centre
    foot_pos: jax.Array  # [A, 4, 3] world
    foot_vel: jax.Array  # [A, 4, 3] world
    foot_terrain: jax.Array  # [A, 4] terrain height under each foot
    foot_contact: jax.Array  # [A, 4] 1 where a foot touches the terrain
    joint_torque: jax.Array  # [A, 12] actuator forces (N m)


HeightAt = Callable[[jax.Array, jax.Array], jax.Array]  # (heights, xy [..., 2]) -> [...]


def read(
    index: scene.SceneIndex, data, heights: jax.Array, height_at: HeightAt, fresh: bool = False
) -> Readings:
    """Readings of one environment's physics state ``data`` on terrain ``heights``.

    With ``fresh`` (a state just placed by a reset, whose sensors still hold
    the ended episode's last step) the contacts are the standing pose's, every
    foot on the ground, and foot velocities and actuator forces are zero; the
    foot positions are then stale and nothing at reset reads them.
    """
    qpos, qvel = data.qpos, data.qvel
    root = qpos[index.root_qpos]  # [A, 7]
    agent_quat = root[:, 3:]
    rot = spatial.quat_to_mat(agent_quat)
    payload = qpos[index.payload_qpos]
    payload_rot = spatial.quat_to_mat(payload[3:])
    payload_qvel = qvel[index.payload_qvel]
    root_vel = qvel[index.root_qvel]  # [A, 6]: world linear, local angular
    sensors = data.sensordata
    foot_pos = sensors[index.foot_pos_sensor]  # [A, 4, 3]
    foot_vel = sensors[index.foot_vel_sensor]
    torque = sensors[index.actuator_force_sensor]  # [A, 12]
    foot_terrain = height_at(heights, foot_pos[..., :2])
    gap = foot_pos[..., 2] - foot_terrain - scene.FOOT_RADIUS
    contact = (gap < FOOT_CONTACT_MARGIN).astype(jp.float32)
    if fresh:  # the team stands on all its feet by construction
        contact, foot_vel, torque = jp.ones_like(contact), jp.zeros_like(foot_vel), 0.0 * torque
    return Readings(
        agent_pos=root[:, :3],
        agent_rot=rot,
        agent_euler=spatial.quat_to_euler(agent_quat),
        agent_tilt=spatial.tilt(agent_quat),
        agent_vel=root_vel[:, :3],
        agent_angvel=root_vel[:, 3:],
        joint_pos=qpos[index.joint_qpos],
        joint_vel=qvel[index.joint_qvel],
        agent_terrain=height_at(heights, root[:, :2]),
        payload_pos=payload[:3],
        payload_quat=payload[3:],
        payload_euler=spatial.quat_to_euler(payload[3:]),
        payload_vel=payload_qvel[:3],
        payload_angvel=spatial.to_world(payload_rot, payload_qvel[3:]),
        payload_terrain=height_at(heights, payload[:2]),
        foot_pos=foot_pos,
        foot_vel=foot_vel,
        foot_terrain=foot_terrain,
        foot_contact=contact,
        joint_torque=torque,
    )
