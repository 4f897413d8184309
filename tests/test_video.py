"""Pictures of the team: the chase camera frames the robots, on a CPU.

Rendered with MuJoCo's offscreen renderer through EGL (Mesa on a CPU);
where no OpenGL backend exists the test is skipped, saying why.
"""

import numpy as np
import pytest

import quadteam
from quadteam.evaluate import render_frames, render_video


@pytest.fixture(scope="module")
def scene():
    import mujoco

    env = quadteam.make_env("straight")
    try:
        renderer = mujoco.Renderer(env.mj_model, height=135, width=240)
    except Exception as e:  # noqa: BLE001 - any GL failure means no renderer here
        pytest.skip(f"no OpenGL backend for MuJoCo's renderer: {str(e).splitlines()[0]}")
    yield env, renderer
    renderer.close()


def test_the_chase_camera_sees_the_team(scene):
    """The standing team against the same scene with every body moved 100 m
    away: the team covers a good part of the picture, not a few specks."""
    env, renderer = scene
    qpos = np.asarray(env._qpos0, dtype=np.float64)
    away = qpos.copy()
    idx = env.index
    for free in [*np.asarray(idx.root_qpos)[:, :3], np.asarray(idx.payload_qpos)[:3]]:
        away[free[0]] += 100.0  # x of each free joint (robots, payload)
    with_team, empty = render_frames(env.mj_model, renderer, np.stack([qpos, away]))
    changed = np.abs(with_team.astype(int) - empty.astype(int)).sum(axis=-1) > 30
    assert changed.mean() > 0.15, changed.mean()  # over 15 % of the pixels show the team
    assert with_team.std() > 10  # not one flat colour


def test_a_video_is_a_gif_named_after_its_stem(scene, tmp_path):
    env, _ = scene
    qpos = np.tile(np.asarray(env._qpos0), (8, 1))
    qpos[:, np.asarray(env.index.payload_qpos)[2]] += np.linspace(0.0, 0.5, 8)  # it moves
    out = render_video(env, qpos, tmp_path / "straight_m8_v0.75_j0.05_n1_s0", size=(160, 90))
    assert out is not None and out.endswith("_j0.05_n1_s0.gif")
    from PIL import Image

    with Image.open(out) as gif:
        assert gif.n_frames == 2  # 8 control steps at 25 frames a second: every fourth
