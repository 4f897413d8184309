"""Domain randomization: each environment's own draws, one meaning on both backends.

The MJX-against-MuJoCo C trace with every quantity randomized is in
test_physics (it shares that module's tolerances); here: the draws, the
model entries they set (the same under both backends' writers), and each
quantity's physical effect on MuJoCo C.
"""

import copy
import dataclasses

import jax
import jax.numpy as jp
import mujoco
import mujoco.mjx
import numpy as np
import pytest
from conftest import RANDOMIZED, Compiled

import quadteam
from quadteam import randomize
from quadteam.config import ScenarioConfig, from_dict
from quadteam.randomize import QUANTITIES, RandomizeConfig

EVERY = {k.removeprefix("randomize."): v for k, v in RANDOMIZED.items()}


def _env(backend="mujoco", **ranges):
    return quadteam.make_env(
        "straight", backend=backend, **{f"randomize.{k}": v for k, v in ranges.items()}
    )


@pytest.fixture(scope="module")
def every_c(randomized_c):
    return randomized_c


def test_every_quantity_has_a_test_range():
    assert set(EVERY) == set(QUANTITIES) == {f.name for f in dataclasses.fields(RandomizeConfig)}


def test_off_by_default_and_in_no_paper_scenario():
    for name in ("straight", "curve", "terrain"):
        env = quadteam.make_env(name, backend="mujoco")
        assert env.randomizer is None
        assert "randomize" not in jax.eval_shape(env.reset, jax.random.PRNGKey(0)).info


def test_each_environment_draws_its_own_world_within_the_ranges(every_c):
    state = every_c.reset(jax.random.split(jax.random.PRNGKey(0), 8))
    draws = jax.device_get(state.info["randomize"])
    assert set(draws) == set(EVERY)
    env = every_c.env
    shapes = {"env": (8,), "robot": (8, env.num_agents), "body": (8, env.randomizer.num_bodies)}
    for name, (lo, hi) in EVERY.items():
        d = draws[name]
        assert d.shape == shapes[QUANTITIES[name][3]], name
        assert lo <= d.min() and d.max() <= hi, name
        assert np.unique(d.reshape(8, -1)[:, 0]).size == 8, f"{name}: environments share a draw"


def test_a_new_episode_draws_again(every_c):
    env = every_c.env
    state = every_c.reset_one(jax.random.PRNGKey(3))
    first = float(state.info["randomize"]["payload_mass_range"])
    # Ending the episode by hand: the auto-reset draws the next episode's world.
    ended = state.replace(done=jp.ones(()))
    fresh = jax.jit(env._auto_reset)(ended)
    assert float(fresh.info["randomize"]["payload_mass_range"]) != first


def test_both_backends_write_the_same_model_entries(every_c):
    """One meaning by construction: the MJX writer and the MuJoCo C writer set
    the same entries to the same values, and only those."""
    env = every_c.env
    r = env.randomizer
    state = every_c.reset_one(jax.random.PRNGKey(1))
    values = np.asarray(r.values(state.info["randomize"]))
    assert values.shape == (r.size,)
    m = copy.deepcopy(env.mj_model)
    r.apply_mujoco(m, values)
    mx = r.apply_mjx(mujoco.mjx.put_model(env.mj_model), jp.asarray(values))
    changed = 0
    for field, idx in r.fields:
        c_vals = np.asarray(getattr(m, field))
        x_vals = np.asarray(getattr(mx, field))
        np.testing.assert_allclose(x_vals, c_vals, rtol=1e-6, atol=1e-6, err_msg=field)
        nominal = np.asarray(getattr(env.mj_model, field))
        untouched = np.setdiff1d(np.arange(nominal.size), idx)
        np.testing.assert_array_equal(c_vals.ravel()[untouched], nominal.ravel()[untouched])
        changed += np.sum(c_vals.ravel()[idx] != nominal.ravel()[idx])
    assert changed > 0.9 * r.size  # the draws moved (nearly) every entry
    # The nominal model itself is never written.
    assert env.mj_model.body_mass[env.index.payload_body] == env.config.scene.payload_mass


def test_the_drawn_values_are_the_named_quantities(every_c):
    env = every_c.env
    r, idx = env.randomizer, env.index
    draws = jax.device_get(every_c.reset_one(jax.random.PRNGKey(2)).info["randomize"])
    m = copy.deepcopy(env.mj_model)
    r.apply_mujoco(m, np.asarray(r.values(draws)))
    nom = env.mj_model
    p = idx.payload_body
    assert m.body_mass[p] == pytest.approx(draws["payload_mass_range"], rel=1e-6)
    np.testing.assert_allclose(
        m.body_inertia[p],
        nom.body_inertia[p] * draws["payload_mass_range"] / nom.body_mass[p],
        rtol=1e-5,
    )
    assert m.body_ipos[p, 0] == pytest.approx(draws["payload_com_offset"], abs=1e-6)
    assert m.geom_friction[idx.terrain_geom, 0] == pytest.approx(draws["ground_friction"])
    np.testing.assert_allclose(m.geom_friction[idx.foot_geoms.ravel(), 0], draws["ground_friction"])
    assert m.geom_friction[m.geom("payload").id, 0] == pytest.approx(draws["payload_friction"])
    acts = idx.actuators  # [A, 12]
    for a in range(env.num_agents):
        k = draws["stiffness_scale"][a]
        np.testing.assert_allclose(m.actuator_gainprm[acts[a], 0], 80 * k, rtol=1e-5)
        np.testing.assert_allclose(m.actuator_biasprm[acts[a], 1], -80 * k, rtol=1e-5)
        np.testing.assert_allclose(
            m.actuator_biasprm[acts[a], 2], -2 * draws["damping_scale"][a], rtol=1e-5
        )
        np.testing.assert_allclose(
            m.actuator_forcerange[acts[a]],
            np.tile([-80.0, 80.0], (12, 1)) * draws["torque_scale"][a],
            rtol=1e-5,
        )
    trunk = idx.trunk_body[0]
    robot_bodies = [i for i in range(nom.nbody) if nom.body(i).name.startswith("a")]
    ratio = m.body_mass[robot_bodies] / nom.body_mass[robot_bodies]
    np.testing.assert_allclose(ratio, draws["link_mass_scale"], rtol=1e-5)
    assert m.body_mass[trunk] != nom.body_mass[trunk]


# Draws that give the scene's own model: the physical tests below set every
# draw of the shared randomized environment by hand (one compiled step).
NOMINAL = {
    "payload_mass_range": 8.0, "payload_com_offset": 0.0, "ground_friction": 0.7,
    "payload_friction": 0.7, "link_mass_scale": 1.0, "stiffness_scale": 1.0,
    "damping_scale": 1.0, "torque_scale": 1.0,
}  # fmt: skip


def _stand(c, steps, kick=None, action=0.0, **values):
    """Steps compiled env ``c`` (MuJoCo C) at a fixed action from the standing
    start; ``values``: the world (nominal where not named), for the randomized
    env; ``kick`` sets every robot base's x velocity first.  Returns the states."""
    env = c.env
    state = c.reset_one(jax.random.PRNGKey(0))
    if env.randomizer is not None:
        like = state.info["randomize"]
        world = {q: jp.full(like[q].shape, values.get(q, NOMINAL[q]), jp.float32) for q in like}
        state = state.replace(info={**state.info, "randomize": world})
    if kick is not None:
        qvel = state.data.qvel.at[env.index.root_qvel[:, 0]].set(kick)
        state = state.replace(data=state.data.replace(qvel=qvel))
    states = []
    for _ in range(steps):
        state = c.step_one(state, jp.full((env.num_agents, 12), action))
        states.append(state)
    return states


def _trunk_heights(c, states) -> np.ndarray:
    return np.asarray(states[-1].data.qpos)[c.env.index.root_qpos[:, 2]]


@pytest.mark.parametrize(
    "values, scene",
    [({}, {}), ({"payload_mass_range": 30.0}, {"scene.payload_mass": 30.0}),
     ({"ground_friction": 1.0, "payload_friction": 1.0}, {"friction": 1.0})],
    ids=["nominal", "payload_mass", "friction"],
)  # fmt: skip
def test_a_fixed_draw_is_the_scene_built_with_that_value(every_c, values, scene):
    """A draw means what the scene's own parameter means: the randomized
    environment at these draws steps like the scene compiled with them (a
    kicked team, so that friction matters); nominal draws give the nominal scene."""
    built_c = Compiled(quadteam.make_env("straight", backend="mujoco", **scene))
    drawn = _stand(every_c, 40, kick=0.5, **values)[-1]
    built = _stand(built_c, 40, kick=0.5)[-1]
    np.testing.assert_allclose(np.asarray(drawn.data.qpos), np.asarray(built.data.qpos), atol=1e-5)
    if values:  # not vacuous: the value moves the team
        nominal = _stand(every_c, 40, kick=0.5)[-1]
        assert np.abs(np.asarray(built.data.qpos) - np.asarray(nominal.data.qpos)).max() > 1e-3


def test_a_heavier_payload_and_softer_joints_press_the_team_down(every_c):
    light = _trunk_heights(every_c, _stand(every_c, 60, payload_mass_range=5.0)).mean()
    heavy = _trunk_heights(every_c, _stand(every_c, 60, payload_mass_range=30.0)).mean()
    soft = _trunk_heights(
        every_c, _stand(every_c, 60, payload_mass_range=30.0, stiffness_scale=0.5)
    ).mean()
    assert heavy < light - 0.001, (light, heavy)  # 2 mm measured: 80 N m/rad joints
    assert soft < heavy - 0.001, (heavy, soft)


def test_a_weak_motor_is_held_to_its_scaled_torque_limit(every_c):
    """A step command of 0.25 rad on every joint: the nominal motors exceed
    8 N m, those at a tenth of the 80 N m limit stay within it and move less."""
    idx = every_c.env.index

    def run(scale):
        states = _stand(every_c, 5, action=0.5, torque_scale=scale)
        force = np.array([np.asarray(s.data.sensordata)[idx.actuator_force_sensor] for s in states])
        q0 = np.asarray(every_c.reset_one(jax.random.PRNGKey(0)).data.qpos)[idx.joint_qpos]
        moved = np.abs(np.asarray(states[-1].data.qpos)[idx.joint_qpos] - q0).mean()
        return float(np.abs(force).max()), float(moved)

    peak_weak, moved_weak = run(0.1)
    peak_strong, moved_strong = run(1.0)
    assert peak_strong > 12.0  # 18.6 N m measured
    assert peak_weak <= 8.0 + 1e-3
    assert moved_weak < 0.8 * moved_strong  # 0.114 against 0.163 rad measured


def test_low_ground_friction_lets_kicked_robots_slide_farther(every_c):
    env = every_c.env
    start_x = np.asarray(env.config.scene.vertices)[:, 0]

    def slide(friction):
        state = _stand(every_c, 30, kick=0.8, ground_friction=friction)[-1]
        return float(np.mean(np.asarray(state.data.qpos)[env.index.root_qpos[:, 0]] - start_x))

    assert slide(0.05) > slide(1.5) + 0.02


def test_a_shifted_payload_centre_of_mass_loads_the_robots_on_that_side(every_c):
    ahead = np.asarray(every_c.env.config.scene.vertices)[:, 0] > 0

    def front_minus_back(offset):
        """Mean trunk height of the robots ahead of the payload's centre
        minus those behind it, after standing under a 30 kg payload."""
        states = _stand(every_c, 60, payload_mass_range=30.0, payload_com_offset=offset)
        z = _trunk_heights(every_c, states)
        return float(z[ahead].mean() - z[~ahead].mean())

    assert front_minus_back(0.8) < -0.0005  # the front robots carry more and sink
    assert front_minus_back(-0.8) > 0.0005
    assert abs(front_minus_back(0.0)) < 1e-5


def test_bad_ranges_name_the_field():
    with pytest.raises(ValueError, match="randomize.payload_mass"):
        _env(payload_mass_range=(30.0, 5.0))
    with pytest.raises(ValueError, match="randomize.ground_friction"):
        _env(ground_friction=(-0.1, 1.0))
    with pytest.raises(ValueError, match="randomize.gravity"):
        quadteam.make_env("straight", **{"randomize.gravity": (1.0, 2.0)})
    with pytest.raises(ValueError, match=r"unknown field\(s\) randomize.gravity"):  # a TOML table
        from_dict(ScenarioConfig, {"randomize": {"gravity": [1.0, 2.0]}})
    assert randomize.RandomizeConfig().on is False
