"""The team scene: masses, contacts, restitution, and standing under MuJoCo C."""

import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from quadteam import scene

CFG = scene.SceneConfig()


@pytest.fixture(scope="module")
def built():
    return scene.build_model(CFG)


def _collides(model, g1, g2):
    a = model.geom_contype[g1] & model.geom_conaffinity[g2]
    b = model.geom_contype[g2] & model.geom_conaffinity[g1]
    return bool(a or b)


def test_robot_matches_table_ii(built):
    model, index = built
    for trunk in index.trunk_body:
        subtree = model.body_subtreemass[trunk]
        support = model.body_mass[model.body(f"{model.body(trunk).name[:3]}support").id]
        assert support == pytest.approx(1.96)  # Section IV-A: 1.96 kg support
        assert subtree - support == pytest.approx(30.0)  # Table II: 30 kg
    assert model.body_mass[index.payload_body] == pytest.approx(8.0)
    payload = model.geom("payload")
    np.testing.assert_allclose(2 * payload.size, [4.0, 4.0, 0.2])
    thigh = model.body("a0_LF_shank").pos  # knee below the hip by the thigh
    assert np.linalg.norm(thigh) == pytest.approx(0.25)
    assert model.opt.timestep == 0.0025


def test_agents_stand_under_their_vertices(built):
    model, index = built
    qpos = scene.standing_qpos(model, index, CFG)
    np.testing.assert_allclose(
        qpos[index.root_qpos[:, :2]], scene.vertex_offsets(4, CFG.payload_size, CFG.vertex_inset)
    )
    assert model.nu == 48 and index.actuators.shape == (4, 12)


def test_contacts_are_filtered_to_what_matters(built):
    model, index = built
    terrain, payload = index.terrain_geom, model.geom("payload").id
    assert not _collides(model, terrain, payload)  # the payload never touches the terrain
    for i in range(4):
        feet = index.foot_geoms[i]
        trunk = model.geom(f"a{i}_trunk_collision").id
        supports = [model.geom(f"a{i}_support_{ax}").id for ax in "xy"]
        assert all(_collides(model, terrain, f) for f in feet)
        assert not any(_collides(model, payload, f) for f in feet)
        assert _collides(model, terrain, trunk) and _collides(model, payload, trunk)
        assert all(_collides(model, payload, s) for s in supports)
        assert not any(_collides(model, terrain, s) for s in supports)
    # Leg links and the trunk's visual box collide with nothing.
    for g in range(model.ngeom):
        name = model.geom(g).name
        if name.endswith("trunk_visual") or model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
            if "support" not in name and "trunk_collision" not in name:
                assert model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0, name


def test_contact_parameters_follow_section_iv_a(built):
    model, index = built
    k_t, b_t = scene.restitution_solref(0.2, CFG.contact_frequency)
    k_p, b_p = scene.restitution_solref(0.5, CFG.contact_frequency)
    np.testing.assert_allclose(model.geom_solref[index.terrain_geom], [k_t, b_t])
    np.testing.assert_allclose(model.geom_solref[index.foot_geoms[0, 0]], [k_t, b_t])
    np.testing.assert_allclose(model.geom_solref[model.geom("payload").id], [k_p, b_p])
    np.testing.assert_allclose(model.geom_solref[model.geom("a2_support_x").id], [k_p, b_p])
    for g in [index.terrain_geom, model.geom("payload").id, index.foot_geoms[3, 1]]:
        assert model.geom_friction[g][0] == pytest.approx(0.7)


def _drop_model(restitution):
    k, b = scene.restitution_solref(restitution, CFG.contact_frequency)
    return mujoco.MjModel.from_xml_string(f"""
    <mujoco><option timestep="0.0025" iterations="4" ls_iterations="8"/>
      <asset><hfield name="t" nrow="11" ncol="11" size="1 1 1 0.1"/></asset>
      <worldbody><geom type="hfield" hfield="t" solref="{k} {b}"/>
        <body pos="0 0 0.33"><freejoint/>
          <geom type="sphere" size="0.03" mass="1" solref="{k} {b}"/></body>
      </worldbody></mujoco>""")


def _bounce(vz):
    vz = np.asarray(vz)
    i = int(np.argmin(vz))  # impact: the fastest fall
    return vz[i:].max() / -vz[i]


@jax.jit
def _drop_mjx(mx, d):
    """300 MJX steps, the model an argument: both restitutions share one compile."""

    def physics_step(d, _):
        d = mjx.step(mx, d)
        return d, d.qvel[2]

    return jax.lax.scan(physics_step, d, None, length=300)


@pytest.mark.slow
@pytest.mark.parametrize("restitution", [0.2, 0.5])
def test_restitution_of_a_dropped_sphere_under_mujoco_c_and_mjx(restitution):
    model = _drop_model(restitution)
    data = mujoco.MjData(model)
    vz_c = []
    for _ in range(300):
        mujoco.mj_step(model, data)
        vz_c.append(data.qvel[2])
    mx = mjx.put_model(model)
    _, vz_mjx = _drop_mjx(mx, mjx.make_data(mx))
    assert _bounce(vz_c) == pytest.approx(restitution, abs=0.05)
    assert _bounce(vz_mjx) == pytest.approx(restitution, abs=0.05)
    assert _bounce(vz_mjx) == pytest.approx(_bounce(vz_c), abs=0.01)


def test_team_stands_400_control_steps_under_mujoco_c(built):
    model, index = built
    data = mujoco.MjData(model)
    data.qpos[:] = scene.standing_qpos(model, index, CFG)
    data.ctrl[index.actuators.ravel()] = np.tile(scene.STANDING_POSE, 4)
    mujoco.mj_forward(model, data)
    z0 = data.qpos[index.payload_qpos[2]]
    heights, trunks = [], []
    for _ in range(400 * CFG.n_substeps):
        mujoco.mj_step(model, data)
        heights.append(data.qpos[index.payload_qpos[2]])
        trunks.append(data.qpos[index.root_qpos[:, 2]])
    assert np.max(np.abs(np.array(heights) - z0)) < 0.03  # within 3 cm
    assert np.min(trunks) > 0.45  # nobody sinks, nobody falls
    assert np.linalg.norm(data.qpos[index.payload_qpos[:2]]) < 0.01  # payload stays put


@pytest.mark.parametrize(
    "field, value",
    [
        ("num_agents", 0),
        ("payload_mass", -1.0),
        ("restitution_payload", 1.5),
        ("control_dt", 0.003),
        ("terrain_resolution", 0.0),
    ],
)
def test_bad_scene_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        scene.SceneConfig(**{field: value})


def test_other_team_sizes_build():
    model, index = scene.build_model(scene.SceneConfig(num_agents=3, payload_mass=5.0))
    assert model.nu == 36 and index.root_qpos.shape == (3, 7)


@pytest.mark.parametrize(
    "num_agents, size, want",
    [
        (4, (4.0, 4.0), [[1.5, 1.5], [-1.5, 1.5], [-1.5, -1.5], [1.5, -1.5]]),
        (4, (3.0, 2.0), [[1.0, 0.5], [-1.0, 0.5], [-1.0, -0.5], [1.0, -0.5]]),
        (2, (4.0, 4.0), [[1.5, 1.5], [-1.5, -1.5]]),
    ],
)
def test_vertices_sit_on_the_inset_rectangle(num_agents, size, want):
    got = scene.vertex_offsets(num_agents, (*size, 0.2), 0.5)
    np.testing.assert_allclose(got, want, atol=1e-12)


@pytest.mark.parametrize("num_agents", [3, 5, 6, 8])
def test_any_team_size_stands_under_the_payload_counter_clockwise(num_agents):
    cfg = scene.SceneConfig(num_agents=num_agents)
    v = cfg.vertices
    half = np.array(cfg.payload_size[:2]) / 2
    assert np.all(np.abs(v) + scene.SUPPORT_REACH + scene.LAYOUT_MARGIN <= half + 1e-9)
    angles = np.unwrap(np.arctan2(v[:, 1], v[:, 0]))
    assert np.all(np.diff(angles) > 0)  # counter-clockwise, one robot per direction
    if num_agents % 2 == 0:  # antipodal pairs: the supports' centroid is the payload's
        np.testing.assert_allclose(v.mean(axis=0), 0.0, atol=1e-12)


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"num_agents": 9}, r"num_agents=9 must lie in \[2, 8\]"),
        ({"num_agents": 1}, "num_agents=1 must lie"),
        ({"vertex_inset": 0.2}, "robot 0's support at .* does not sit 0.1 m inside"),
        ({"vertex_inset": 2.5}, "vertex_inset=2.5 is more than half"),
        ({"num_agents": 8, "payload_size": (3.0, 2.0, 0.2)}, "puts robots 0.50 m apart"),
    ],
)
def test_a_layout_off_the_payload_or_crowded_is_refused(fields, message):
    with pytest.raises(ValueError, match=message):
        scene.SceneConfig(**fields)
