"""Terrain: FBM generation, zScale levels, and the JAX height lookup."""

import jax
import jax.numpy as jp
import mujoco
import numpy as np
import pytest

from quadteam import curriculum, scene, terrain

SHAPE = (41, 61)
RES = 0.1


def test_same_seed_same_terrain_and_other_seed_other_terrain():
    cfg = terrain.TerrainConfig(zscale_max=0.2, seed=3)
    a = terrain.level_buffers(cfg, SHAPE, RES)
    b = terrain.level_buffers(cfg, SHAPE, RES)
    c = terrain.level_buffers(terrain.TerrainConfig(zscale_max=0.2, seed=4), SHAPE, RES)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a[1:] - c[1:]).max() > 0.01


def test_levels_are_flat_then_grow_with_zscale():
    cfg = terrain.TerrainConfig(zscale_max=0.5, variants=3)
    buffers = terrain.level_buffers(cfg, SHAPE, RES)
    assert buffers.shape == (11, 3, *SHAPE)
    np.testing.assert_allclose(cfg.zscales, 0.05 * np.arange(11), atol=1e-12)
    assert np.all(buffers[0] == 0.0)  # level 0 is flat
    # zScale is the peak-to-valley height: 0.05 m per level.
    spans = buffers.max(axis=(2, 3)) - buffers.min(axis=(2, 3))
    np.testing.assert_allclose(spans, np.repeat(cfg.zscales[:, None], 3, 1), atol=1e-6)
    stds = buffers.std(axis=(2, 3)).mean(axis=1)
    assert np.all(np.diff(stds) > 0)


def test_fbm_has_hills_not_white_noise():
    # Neighbouring grid points 0.1 m apart differ by far less than the span:
    # the base frequency 0.2 /m makes hills ~5 m across.
    h = terrain.level_buffers(terrain.TerrainConfig(zscale_max=0.5), SHAPE, RES)[-1, 0]
    assert np.abs(np.diff(h, axis=1)).mean() < 0.05 * 0.5


def test_height_at_grid_points_and_between():
    heights = jp.array([[0.0, 1.0], [2.0, 4.0]])  # rows along y
    origin, res = (10.0, 20.0), 0.5
    pts = jp.array([[10.0, 20.0], [10.5, 20.0], [10.0, 20.5], [10.5, 20.5]])
    np.testing.assert_allclose(terrain.height_at(heights, pts, origin, res), [0, 1, 2, 4])
    # Below the diagonal (fy < fx): triangle (0,0) (1,0) (1,1), z = fx*1 + fy*(4-1).
    # At fx = 0.75, fy = 0.25: 0.75 + 0.75 = 1.5.
    below = terrain.height_at(heights, jp.array([10.375, 20.125]), origin, res)
    np.testing.assert_allclose(below, 1.5, rtol=1e-6)
    # Above it: triangle (0,0) (1,1) (0,1), z = fx*(4-2) + fy*2.  fx .25, fy .75: 2.0.
    above = terrain.height_at(heights, jp.array([10.125, 20.375]), origin, res)
    np.testing.assert_allclose(above, 2.0, rtol=1e-6)


def test_height_at_matches_mujoco_heightfield_surface():
    """Cast vertical rays at MuJoCo's own heightfield and compare hit heights."""
    cfg = scene.SceneConfig(terrain_size=(6.0, 4.0), terrain_center=(0.5, -0.5))
    model, index = scene.build_model(cfg)
    tcfg = terrain.TerrainConfig(zscale_max=0.5, frequency=0.8, seed=7)
    heights = terrain.level_buffers(tcfg, cfg.grid_shape, cfg.terrain_resolution)[-1, 0]
    model.hfield_data[:] = heights.ravel() / cfg.terrain_max_height
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)

    rng = np.random.default_rng(0)
    xy = rng.uniform([-2.4, -2.4], [3.4, 1.4], size=(200, 2))
    origin = (cfg.terrain_center[0] - 3.0, cfg.terrain_center[1] - 2.0)
    ours = np.asarray(terrain.height_at(jp.asarray(heights), jp.asarray(xy), origin, 0.1))
    geomgroup = np.zeros(6, np.uint8)
    geomgroup[0] = 1  # the terrain is in group 0; robots and payload are in 1 and 3
    hits = []
    for x, y in xy:
        geomid = np.zeros(1, np.int32)
        dist = mujoco.mj_ray(model, data, [x, y, 5.0], [0, 0, -1], geomgroup, 1, -1, geomid)
        assert geomid[0] == index.terrain_geom
        hits.append(5.0 - dist)
    np.testing.assert_allclose(ours, hits, atol=1e-5)


@pytest.mark.parametrize("side, layout", [(5, (1, (3, 2))), (2, (2, (2, 2)))])
def test_each_tile_of_the_warp_atlases_lies_where_the_single_terrain_does(
    monkeypatch, side, layout
):
    """MuJoCo Warp's terrain (quadteam/physics.py): every (level, variant) is a
    tile of an atlas heightfield (several where the bank is larger than one
    may be: ``MAX_ATLAS_SIDE``), and a world moves its atlas's geom to its
    tile's position, the others parked below.  There the ground under any
    point must be that terrain's as the single heightfield of MuJoCo C has
    it, here cast by rays on MuJoCo C."""
    from quadteam import physics

    monkeypatch.setattr(physics, "MAX_ATLAS_SIDE", side)
    cfg = scene.SceneConfig(terrain_size=(3.0, 2.0), terrain_center=(0.5, -0.5))
    levels, variants = 2, 3
    rng = np.random.default_rng(0)
    bank = rng.uniform(0.0, 0.5, (levels, variants, np.prod(cfg.grid_shape)))
    atlases, tiles = physics.atlas_layout(levels * variants)
    assert (atlases, tiles) == layout
    model, index = scene.build_model(cfg, tiles=tiles, atlases=atlases)
    physics._fill_atlas(model, bank, atlases)
    single, _ = scene.build_model(cfg)
    geoms = [model.geom("terrain").id] + [model.geom(f"terrain_{k}").id for k in range(1, atlases)]
    geomgroup = np.zeros(6, np.uint8)
    geomgroup[0] = 1  # the terrain only
    xy = rng.uniform([-0.9, -1.4], [1.9, 0.4], size=(40, 2))  # inside the terrain

    def ground(m, want):
        data = mujoco.MjData(m)
        mujoco.mj_forward(m, data)
        geomid = np.zeros(1, np.int32)
        out = [5.0 - mujoco.mj_ray(m, data, [x, y, 5.0], [0, 0, -1], geomgroup, 1, -1, geomid)
               for x, y in xy]  # fmt: skip
        assert geomid[0] == want
        return np.array(out)

    base = single.geom_pos[index.terrain_geom]
    per = tiles[0] * tiles[1]
    for t in range(levels * variants):
        for k, g in enumerate(geoms):  # the world position, less the geom's body's
            dx, dy = scene.tile_offset(cfg, tiles, t % per)
            where = base - [dx, dy, 0.0] if k == t // per else base - [0, 0, scene.PARKED_DEPTH]
            model.geom_pos[g] = where - model.body_pos[model.geom_bodyid[g]]
        single.hfield_data[:] = bank.reshape(levels * variants, -1)[t]
        want = ground(single, index.terrain_geom)
        np.testing.assert_allclose(ground(model, geoms[t // per]), want, atol=1e-5, err_msg=t)
        assert np.ptp(want) > 0.1  # not vacuous: rough ground
    with pytest.raises(ValueError, match=f"needs {atlases} heightfield"):
        physics._fill_atlas(single, bank, atlases)


def test_height_at_is_jittable_and_batched():
    heights = jp.asarray(np.random.default_rng(1).uniform(size=(5, 7)), jp.float32)
    pts = jp.asarray(np.random.default_rng(2).uniform(0, 0.4, size=(3, 4, 2)), jp.float32)
    eager = terrain.height_at(heights, pts, (0.0, 0.0), 0.1)
    jitted = jax.jit(terrain.height_at, static_argnums=(2, 3))(heights, pts, (0.0, 0.0), 0.1)
    assert eager.shape == (3, 4)
    np.testing.assert_allclose(eager, jitted, rtol=1e-6)


@pytest.mark.parametrize(
    "field, value",
    [("zscale_step", 0.0), ("octaves", 0), ("gain", 1.5), ("variants", 0), ("initial_level", 5)],
)
def test_bad_terrain_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        terrain.TerrainConfig(zscale_max=0.1, **{field: value})


def test_adaptive_level_promotes_and_demotes():
    level = jp.array([0, 3, 3, 3, 10])
    distance = jp.array([4.0, 4.0, 3.0, 1.0, 4.0])
    commanded = jp.full(5, 4.0)
    # >= 80 % promotes (capped at the top level 10), < 50 % demotes, else stays.
    out = curriculum.adaptive_level(level, distance, commanded, 11, 0.8, 0.5)
    np.testing.assert_array_equal(out, [1, 4, 3, 2, 10])


def test_the_fixed_rule_climbs_one_level_per_period_and_stops_at_the_top():
    c = curriculum.Curriculum("fixed", num_levels=4, initial_level=1)
    assert c.is_scheduled(200) and not c.is_scheduled(0)
    assert not curriculum.Curriculum("adaptive", num_levels=4).is_scheduled(200)
    assert not curriculum.Curriculum("fixed", num_levels=1).is_scheduled(200)
    levels = [int(c.scheduled_level(jp.asarray(i), 200)) for i in (0, 199, 200, 400, 5000)]
    assert levels == [1, 1, 2, 3, 3]


def test_level_after_follows_the_rule():
    level, asked = jp.array([2, 2]), jp.array([3, 3])
    dist, cmd = jp.array([4.0, 0.1]), jp.array([4.0, 4.0])
    fixed = curriculum.Curriculum("fixed", num_levels=5)
    np.testing.assert_array_equal(fixed.level_after(level, asked, dist, cmd), [3, 3])
    adaptive = curriculum.Curriculum("adaptive", num_levels=5)
    np.testing.assert_array_equal(adaptive.level_after(level, asked, dist, cmd), [3, 1])


def test_every_robot_starts_on_the_hills_with_no_foot_inside_them():
    """Spawned at the terrain under its trunk, at zScale 0.5 every robot had a
    foot 5-37 mm inside the hills (32 starts), and MuJoCo C held such a foot
    between the heightfield prisms' side faces: most falls on MuJoCo C (lab
    log 46).  Now each robot stands as on flat ground where its highest foot
    is: no foot inside the terrain, and each robot's lowest foot on it."""
    import quadteam

    env = quadteam.make_env("terrain", backend="mujoco", reset_joint_noise=0.0)
    n = 32
    keys = jax.random.split(jax.random.PRNGKey(3), n)
    state = jax.jit(jax.vmap(env.reset))(keys, jp.full(n, env.num_levels - 1, jp.int32))
    m, idx = env.mj_model, env.index
    d = mujoco.MjData(m)
    clearance = []
    for i in range(n):
        d.qpos[:] = np.asarray(state.data.qpos[i])
        mujoco.mj_kinematics(m, d)
        feet = d.geom_xpos[idx.foot_geoms]  # [A, 4, 3]
        heights = env.heights_at(state.info["level"][i], state.info["variant"][i])
        ground = np.asarray(env.terrain_height(heights, jp.asarray(feet[..., :2])))
        clearance.append(feet[..., 2] - scene.FOOT_RADIUS - ground)
    clearance = np.array(clearance)  # [n, A, 4] metres
    assert clearance.min() > -0.001, clearance.min()  # was -0.037
    assert clearance.min(axis=2).max() < 0.01  # every robot stands on a foot
    assert np.median(clearance) > 0.002  # downhill feet hang: the hills are there
