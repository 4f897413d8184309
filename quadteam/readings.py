"""What the environment reads from the physics, whichever backend ran it.

:func:`read` turns a backend's state (``qpos``, ``qvel`` and the sensor
readings, the same names on ``mjx.Data`` and :class:`quadteam.physics.
PhysicsData`) into :class:`Readings`: trunk and payload poses and twists,
joints, feet and actuator forces, plus the terrain heights under them.
Targets, rewards and observations read only this: a real robot's senses
(joint encoders, IMU, foot positions and contacts, motor currents) plus the
payload's pose and twist.  Pure functions of JAX or NumPy arrays
(:mod:`quadteam.arrays`): the deployed team (:mod:`quadteam.play`) reads a
MuJoCo ``MjData`` through the same code.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from quadteam import scene, spatial
from quadteam.arrays import Array, namespace

# A foot closer than this to the terrain (m) counts as touching it: loaded
# feet sink about 1 mm into the contact, swinging feet clear it by centimetres.
FOOT_CONTACT_MARGIN = 0.005


class Readings(NamedTuple):
    """One environment's physics as the targets, rewards and observations see it."""

    agent_pos: Array  # [A, 3] trunk position
    agent_rot: Array  # [A, 3, 3] trunk orientation
    agent_euler: Array  # [A, 3] roll pitch yaw
    agent_tilt: Array  # [A]
    agent_vel: Array  # [A, 3] world linear velocity
    agent_angvel: Array  # [A, 3] trunk-frame angular velocity
    joint_pos: Array  # [A, 12]
    joint_vel: Array  # [A, 12]
    agent_terrain: Array  # [A] terrain height under each trunk
    payload_pos: Array  # [3]
    payload_quat: Array  # [4]
    payload_euler: Array  # [3]
    payload_vel: Array  # [3] world
    payload_angvel: Array  # [3] world
    payload_terrain: Array  # [] terrain height under the payload centre
    foot_pos: Array  # [A, 4, 3] world
    foot_vel: Array  # [A, 4, 3] world
    foot_terrain: Array  # [A, 4] terrain height under each foot
    foot_contact: Array  # [A, 4] 1 where a foot touches the terrain
    joint_torque: Array  # [A, 12] actuator forces (N m)


HeightAt = Callable[[Array, Array], Array]  # (heights, xy [..., 2]) -> [...]


def read(
    index: scene.SceneIndex, data, heights: Array, height_at: HeightAt, fresh: bool = False
) -> Readings:
    """Readings of one environment's physics state ``data`` on terrain ``heights``.

    With ``fresh`` (a state just placed by a reset, whose sensors still hold
    the ended episode's last step) the contacts are the standing pose's, every
    foot on the ground, and foot velocities and actuator forces are zero; the
    foot positions are then stale and nothing at reset reads them.
    """
    qpos, qvel = data.qpos, data.qvel
    jp = namespace(qpos, qvel, heights)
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


def termination_events(kin: Readings, termination, payload_rest_height: float) -> dict:
    """The early-termination events of one step, each 0.0 or 1.0.

    ``fall``: a trunk below ``termination.min_trunk_height`` above its
    terrain, or tilted more than ``max_trunk_tilt``; ``payload_drop``: the
    payload's centre ``max_payload_drop`` below its rest height;
    ``payload_tilt``: the payload tilted more than ``max_payload_tilt``
    (:class:`quadteam.config.TerminationConfig`).
    """
    jp = namespace(kin.agent_pos, kin.payload_pos)
    term = termination
    trunk_height = kin.agent_pos[:, 2] - kin.agent_terrain
    fall = jp.any(trunk_height < term.min_trunk_height) | jp.any(
        kin.agent_tilt > term.max_trunk_tilt
    )
    drop = kin.payload_pos[2] - kin.payload_terrain < payload_rest_height - term.max_payload_drop
    tipped = spatial.tilt(kin.payload_quat) > term.max_payload_tilt
    return {
        "fall": fall.astype(jp.float32),
        "payload_drop": drop.astype(jp.float32),
        "payload_tilt": tipped.astype(jp.float32),
    }
