"""Tracking targets (Eq. 2, Appendix A, Eq. 3) against values worked by hand."""

import jax
import jax.numpy as jp
import numpy as np

from quadteam import scene, targets

OFFSETS = jp.asarray(scene.vertex_offsets(4, (4.0, 4.0, 0.2), 0.5))


def test_vertex_offsets_are_the_four_corners_inset():
    # The corners of the 4 x 4 m payload, 0.5 m inside: (+-1.5, +-1.5).
    np.testing.assert_allclose(
        OFFSETS, [[1.5, 1.5], [-1.5, 1.5], [-1.5, -1.5], [1.5, -1.5]], atol=1e-6
    )


def test_vertex_targets_turn_with_the_payload():
    # Payload at (1, 2) turned +90 deg: offset (1.5, 1.5) -> (-1.5, 1.5).
    out = targets.vertex_targets(jp.array([1.0, 2.0]), jp.array(np.pi / 2), OFFSETS)
    np.testing.assert_allclose(out[0], [1 - 1.5, 2 + 1.5], atol=1e-6)
    np.testing.assert_allclose(out[2], [1 + 1.5, 2 - 1.5], atol=1e-6)


def test_velocity_targets_add_rotation_speed():
    # Straight: every agent gets the payload's velocity, turned by the yaw.
    v = targets.velocity_targets(jp.array(np.pi / 2), jp.array([1.0, 0.0]), 0.0, OFFSETS)
    np.testing.assert_allclose(v, np.tile([0.0, 1.0], (4, 1)), atol=1e-6)
    # Turning at w = -0.2 rad/s, yaw 0: v_r = w (-r_y, r_x).  Front-left
    # agent at r = (1.5, 1.5): v_r = -0.2 (-1.5, 1.5) = (0.3, -0.3); plus (0.5, 0).
    v = targets.velocity_targets(jp.array(0.0), jp.array([0.5, 0.0]), -0.2, OFFSETS)
    np.testing.assert_allclose(v[0], [0.8, -0.3], atol=1e-6)
    # Front-right (1.5, -1.5): v_r = -0.2 (1.5, 1.5) = (-0.3, -0.3).
    np.testing.assert_allclose(v[3], [0.2, -0.3], atol=1e-6)


def test_height_targets_follow_eq3_and_clip():
    payload = jp.zeros(2)
    r_c = 2.0
    # Agents at distance 2 (on the line), 1.5 (inside), 3.0 and 0 (far off).
    xy = jp.array([[2.0, 0.0], [0.0, 1.5], [3.0, 0.0], [0.0, 0.0]])
    h_tr = jp.array([0.1, 0.0, 0.0, 0.0])
    out = targets.height_targets(xy, payload, h_tr, 0.49, 0.1, r_c, 0.40, 0.60)
    # On the line: h0 above terrain, 0.1 + 0.49.  Inside by 0.5: 0.49 + 0.05.
    # Outside by 1: 0.49 - 0.1 = 0.39 -> clipped to h_min 0.40.
    # At the centre: 0.49 + 0.2 = 0.69 -> clipped to h_max 0.60.
    np.testing.assert_allclose(out, [0.59, 0.54, 0.40, 0.60], atol=1e-6)


def test_history_keeps_the_newest_last():
    h = targets.push_history(jp.arange(4.0), jp.array(9.0))
    np.testing.assert_array_equal(h, [1.0, 2.0, 3.0, 9.0])


def test_wrap_angle():
    np.testing.assert_allclose(
        targets.wrap_angle(jp.array([3 * np.pi / 2, -3 * np.pi / 2, 0.1])),
        [-np.pi / 2, np.pi / 2, 0.1],
        atol=1e-6,
    )


def test_targets_jit_equals_eager():
    args = (jp.array(0.3), jp.array([0.7, 0.1]), jp.array(-0.2), OFFSETS)
    np.testing.assert_allclose(
        jax.jit(targets.velocity_targets)(*args), targets.velocity_targets(*args), rtol=1e-6
    )
