"""Tracking-target adjustment (paper Section III-A, Appendix A): pure functions.

Every function takes arrays and returns arrays, of JAX or of NumPy
(:mod:`quadteam.arrays`); ``A`` is the agent axis, ``H`` a history length.
Positions are world-frame x-y (the traverse plane) unless a name says
otherwise.
"""

from __future__ import annotations

from quadteam.arrays import Array, namespace


def rot_z(yaw: Array) -> Array:
    """Rotation matrix about z, ``[..., 2, 2]`` for ``yaw`` of shape ``[...]``."""
    jp = namespace(yaw)
    c, s = jp.cos(yaw), jp.sin(yaw)
    return jp.stack([jp.stack([c, -s], -1), jp.stack([s, c], -1)], -2)


def wrap_angle(angle: Array) -> Array:
    """Angle wrapped to [-pi, pi)."""
    jp = namespace(angle)
    return (angle + jp.pi) % (2 * jp.pi) - jp.pi


def vertex_targets(payload_xy: Array, payload_yaw: Array, vertex_offsets: Array) -> Array:
    """Eq. 2: P_vertex = P_payload + R_z [p_v1 .. p_vN].

    Args:
      payload_xy: ``[2]`` payload centre.
      payload_yaw: ``[]`` payload yaw.
      vertex_offsets: ``[A, 2]`` vertices p_vi in the payload frame.

    Returns:
      ``[A, 2]`` world positions each agent should track.
    """
    return payload_xy + vertex_offsets @ rot_z(payload_yaw).T


def velocity_targets(
    payload_yaw: Array,
    command_velocity: Array,
    command_yaw_rate: Array,
    vertex_offsets: Array,
) -> Array:
    """Appendix A (Fig. 9): each agent's target velocity v_tgt = v_p + v_r.

    v_p is the payload's commanded linear velocity turned into the world
    frame; v_r = omega x r is the speed of the agent's vertex, at offset
    ``r = R_z p_vi`` from the centre, when the payload turns at the commanded
    yaw rate omega: ``omega * (-r_y, r_x)``.

    Args:
      payload_yaw: ``[]``.
      command_velocity: ``[2]`` commanded payload velocity in the payload frame.
      command_yaw_rate: ``[]`` commanded payload yaw rate (rad/s).
      vertex_offsets: ``[A, 2]``.

    Returns:
      ``[A, 2]`` world-frame target velocities.
    """
    jp = namespace(payload_yaw, command_velocity, command_yaw_rate, vertex_offsets)
    rot = rot_z(payload_yaw)
    r = vertex_offsets @ rot.T
    v_r = command_yaw_rate * jp.stack([-r[:, 1], r[:, 0]], axis=-1)
    return rot @ command_velocity + v_r


def height_targets(
    agent_xy: Array,
    payload_xy: Array,
    terrain_height: Array,
    h0: float,
    k_h: float,
    critical_radius: float | Array,
    h_min: float,
    h_max: float,
) -> Array:
    """Eq. 3, height adjustment about the critical line.

    ``h_hat = h_tr + clip(h0 + k_h (r_c - p_diff), h_min, h_max)``: an agent at
    the critical line (``p_diff = r_c``) keeps its initial height ``h0``;
    elsewhere its target moves by ``k_h`` per metre off the line, clipped to
    the stable range [h_min, h_max] above the terrain.

    Args:
      agent_xy: ``[A, 2]`` agents' CoM in the traverse plane.
      payload_xy: ``[2]`` payload centre.
      terrain_height: ``[A]`` h_tr, terrain height beneath each agent.
      h0, k_h, critical_radius, h_min, h_max: Eq. 3's constants (metres, and
        metres per metre for ``k_h``); ``critical_radius`` may be ``[A]``, one
        per agent (each agent's circle through its own vertex).

    Returns:
      ``[A]`` target trunk heights (world z).
    """
    jp = namespace(agent_xy, payload_xy, terrain_height, critical_radius)
    p_diff = jp.linalg.norm(agent_xy - payload_xy, axis=-1)
    delta_h = jp.clip(h0 + k_h * (critical_radius - p_diff), h_min, h_max)
    return terrain_height + delta_h


def push_history(history: Array, value: Array) -> Array:
    """Drops the oldest entry of ``[H]`` and appends ``value`` (newest last)."""
    jp = namespace(history, value)
    return jp.concatenate([history[1:], jp.reshape(value, (1,))])


def team_targets(kin, command: Array, vertices: Array, critical_radii: Array, cfg) -> dict:
    """The three tracking targets of one step from the physics' readings.

    Args:
      kin: :class:`quadteam.readings.Readings` of the step.
      command: ``[3]`` (forward, lateral, yaw rate) in the payload frame.
      vertices: ``[A, 2]`` each robot's vertex p_vi in the payload frame.
      critical_radii: ``[A]`` each robot's critical line (Eq. 3).
      cfg: the constants of Eq. 3 (:class:`quadteam.config.TargetsConfig`:
        ``h0, k_h, h_min, h_max``).

    Returns:
      ``{"vertex": [A, 2], "velocity": [A, 2], "height": [A]}``: Eq. 2's
      vertices, Appendix A's velocities (world frame) and Eq. 3's heights.
    """
    payload_xy, payload_yaw = kin.payload_pos[:2], kin.payload_euler[2]
    return {
        "vertex": vertex_targets(payload_xy, payload_yaw, vertices),
        "velocity": velocity_targets(payload_yaw, command[:2], command[2], vertices),
        "height": height_targets(
            kin.agent_pos[:, :2], payload_xy, kin.agent_terrain,
            cfg.h0, cfg.k_h, critical_radii, cfg.h_min, cfg.h_max,
        ),
    }  # fmt: skip
