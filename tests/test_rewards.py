"""The reward library: each Table III term against values worked by hand."""

import dataclasses
import tomllib

import jax
import jax.numpy as jp
import numpy as np
import pytest

from quadteam import rewards
from quadteam.config import SCENARIO_DIR, load_scenario


def test_vertex_track():
    # Errors 0 and 5 (a 3-4-5 triangle): exp(0) = 1, exp(-0.5 * 5).
    t = jp.array([[0.0, 0.0], [3.0, 4.0]])
    p = jp.zeros((2, 2))
    np.testing.assert_allclose(rewards.vertex_track(t, p, 0.5), [1.0, np.exp(-2.5)], rtol=1e-6)


def test_linear_velocity():
    out = rewards.linear_velocity(jp.array([[1.0, 0.0]]), jp.array([[0.0, 0.0]]), 2.0)
    np.testing.assert_allclose(out, [np.exp(-2.0)], rtol=1e-6)


def test_yaw_align_wraps_the_difference():
    # 3.1 and -3.1 rad are 2pi - 6.2 = 0.0832 rad apart, not 6.2.
    out = rewards.yaw_align(jp.array(3.1), jp.array([-3.1]), 1.0)
    np.testing.assert_allclose(out, [np.exp(-(2 * np.pi - 6.2))], rtol=1e-5)


def test_yaw_rate_and_angle_adjust_use_the_history_norm():
    history = jp.array([0.0, -0.2, -0.2, -0.2])
    # Commanded -0.2: error (0.2, 0, 0, 0), norm 0.2.
    np.testing.assert_allclose(rewards.yaw_rate(-0.2, history, 2.0), np.exp(-0.4), rtol=1e-6)
    # Yaw history (0.3, 0.4): norm 0.5.
    np.testing.assert_allclose(
        rewards.angle_adjust(jp.array([0.3, 0.4]), 1.0), np.exp(-0.5), rtol=1e-6
    )


def test_height():
    out = rewards.height(jp.array([0.5, 0.5]), jp.array([0.5, 0.4]), 10.0)
    np.testing.assert_allclose(out, [1.0, np.exp(-1.0)], rtol=1e-6)


def test_torque_sums_squares_over_the_team():
    tau = jp.array([[1.0, -2.0], [3.0, 0.0]])  # 1 + 4 + 9
    np.testing.assert_allclose(rewards.torque(tau), -14.0)


def test_foot_clearance():
    # One agent, two feet.  Foot 0 at 0.05 over terrain 0.0, moving (3, 4)
    # m/s in x-y (speed 5; z ignored): (0.1 - 0.05)^2 * 5 = 0.0125.
    # Foot 1 at the wanted 0.1 m above terrain 0.2: no cost, whatever its speed.
    foot_h = jp.array([[0.05, 0.3]])
    terr_h = jp.array([[0.0, 0.2]])
    vel = jp.array([[[3.0, 4.0, 7.0], [1.0, 0.0, 0.0]]])
    np.testing.assert_allclose(rewards.foot_clearance(foot_h, terr_h, vel), -0.0125, rtol=1e-6)


def test_slip_counts_only_feet_in_contact():
    vel = jp.array([[[3.0, 4.0, 0.0], [10.0, 0.0, 0.0]]])
    contact = jp.array([[1.0, 0.0]])
    np.testing.assert_allclose(rewards.slip(vel, contact), -5.0)


def test_irregular_pitch():
    np.testing.assert_allclose(rewards.irregular_pitch(jp.array([0.1, -0.2])), -0.05, rtol=1e-6)


def _inputs(rng, num_agents=4, history=12):
    def r(*shape):
        return jp.asarray(rng.normal(size=shape), jp.float32)

    return dict(
        vertex_target=r(num_agents, 2),
        agent_xy=r(num_agents, 2),
        velocity_target=r(num_agents, 2),
        agent_velocity=r(num_agents, 2),
        payload_yaw=r(),
        agent_yaw=r(num_agents),
        yaw_rate_target=r(),
        yaw_rate_history=r(history),
        yaw_error_history=r(history),
        height_target=r(num_agents),
        agent_height=r(num_agents),
        joint_torque=r(num_agents, 12),
        foot_height=r(num_agents, 4),
        foot_terrain_height=r(num_agents, 4),
        foot_velocity=r(num_agents, 4, 3),
        foot_contact=jp.asarray(rng.integers(0, 2, size=(num_agents, 4)), jp.float32),
        agent_pitch=r(num_agents),
    )


ALL_ON = rewards.Weights(**{n: 1.0 for n in rewards.TERM_NAMES})


def test_reward_terms_jit_equals_eager():
    inputs = rewards.RewardInputs(**_inputs(np.random.default_rng(0)))
    sharp = rewards.Sharpness()
    eager = rewards.reward_terms(inputs, ALL_ON, sharp)
    jitted = jax.jit(lambda x: rewards.reward_terms(x, ALL_ON, sharp))(inputs)
    assert set(eager) == set(rewards.TERM_NAMES)
    for name in eager:
        np.testing.assert_allclose(jitted[name], eager[name], rtol=1e-5, err_msg=name)


def test_registry_terms_are_the_library_functions():
    x = rewards.RewardInputs(**_inputs(np.random.default_rng(3)))
    s = rewards.Sharpness()
    terms = rewards.reward_terms(x, ALL_ON, s)
    want = {
        "vertex_track": rewards.team_mean(
            rewards.vertex_track(x.vertex_target, x.agent_xy, s.vertex_track)
        ),
        "yaw_align": rewards.team_mean(rewards.yaw_align(x.payload_yaw, x.agent_yaw, s.yaw_align)),
        "yaw_rate": rewards.yaw_rate(x.yaw_rate_target, x.yaw_rate_history, s.yaw_rate),
        "height": rewards.team_mean(rewards.height(x.height_target, x.agent_height, s.height)),
        "slip": rewards.slip(x.foot_velocity, x.foot_contact),
    }
    for name, value in want.items():
        np.testing.assert_allclose(terms[name], value, rtol=1e-6, err_msg=name)


def test_a_term_of_weight_zero_is_not_computed():
    x = rewards.RewardInputs(**_inputs(np.random.default_rng(4)))
    only = rewards.Weights(linear_velocity=0.15)
    jaxpr = str(jax.make_jaxpr(lambda x: rewards.reward_terms(x, only, rewards.Sharpness()))(x))
    full = str(jax.make_jaxpr(lambda x: rewards.reward_terms(x, ALL_ON, rewards.Sharpness()))(x))
    assert jaxpr.count("exp") == 1 and full.count("exp") == 6
    terms = rewards.reward_terms(x, only, rewards.Sharpness())
    assert float(terms["vertex_track"]) == 0.0 and float(terms["linear_velocity"]) > 0


def test_stacked_aggregation_is_one_exp_of_the_stacked_norm():
    x = rewards.RewardInputs(**_inputs(np.random.default_rng(5)))
    s = rewards.Sharpness()
    terms = rewards.reward_terms(x, ALL_ON, s, aggregation="stacked")
    err = np.linalg.norm(np.asarray(x.vertex_target - x.agent_xy), axis=-1)
    np.testing.assert_allclose(
        terms["vertex_track"], np.exp(-s.vertex_track * np.linalg.norm(err)), rtol=1e-5
    )
    # Team-level terms (one error for the team) read the same either way.
    mean = rewards.reward_terms(x, ALL_ON, s)
    np.testing.assert_allclose(terms["yaw_rate"], mean["yaw_rate"], rtol=1e-6)
    with pytest.raises(ValueError, match="aggregation='sum'"):
        rewards.reward_terms(x, ALL_ON, s, aggregation="sum")


def test_weights_and_sharpness_follow_the_registry():
    assert [f.name for f in dataclasses.fields(rewards.Weights)] == list(rewards.TERM_NAMES)
    assert [f.name for f in dataclasses.fields(rewards.Sharpness)] == list(rewards.EXP_TERMS)
    assert rewards.Sharpness().height == 10.0 and rewards.Weights().torque == 0.0


@pytest.mark.parametrize(
    "fn, argnames",
    [
        (rewards.vertex_track, ("vertex_target", "agent_xy")),
        (rewards.linear_velocity, ("velocity_target", "agent_velocity")),
        (rewards.height, ("height_target", "agent_height")),
    ],
)
def test_vmap_over_agents_equals_loop(fn, argnames):
    inputs = _inputs(np.random.default_rng(1))
    a, b = (inputs[n] for n in argnames)
    mapped = jax.vmap(lambda x, y: fn(x[None], y[None], 1.5)[0])(a, b)
    looped = jp.stack([fn(a[i : i + 1], b[i : i + 1], 1.5)[0] for i in range(a.shape[0])])
    np.testing.assert_allclose(mapped, looped, rtol=1e-6)
    np.testing.assert_allclose(mapped, fn(a, b, 1.5), rtol=1e-6)


# Appendix B, read as the rewards module's docstring says.
PAPER = {
    "straight": dict(vertex_track=0.05, linear_velocity=0.15, yaw_align=0.02,
                     angle_adjust=0.01, height=0.05, torque=5e-7),
    "curve": dict(vertex_track=0.04, linear_velocity=0.15, yaw_align=0.05, yaw_rate=0.045,
                  height=0.06, torque=5e-7),
}  # fmt: skip
PAPER["terrain"] = {**PAPER["straight"], "foot_clearance": 0.04, "slip": 0.005,
                    "irregular_pitch": 0.1}  # fmt: skip


def test_combine_is_the_weighted_sum():
    terms = {n: jp.array(float(i + 1)) for i, n in enumerate(rewards.TERM_NAMES)}
    # r_s: 0.05*1 + 0.15*2 + 0.02*3 + 0.01*5 + 0.05*6 + 5e-7*7 (vertex, lin, yaw align,
    # angle adjust, height, torque = terms 1, 2, 3, 5, 6, 7).
    expected = 0.05 + 0.30 + 0.06 + 0.05 + 0.30 + 3.5e-6
    np.testing.assert_allclose(
        rewards.combine(terms, rewards.Weights(**PAPER["straight"])), expected, rtol=1e-6
    )
    # r_c: 0.04*1 + 0.15*2 + 0.05*3 + 0.045*4 + 0.06*6 + 5e-7*7.
    np.testing.assert_allclose(
        rewards.combine(terms, rewards.Weights(**PAPER["curve"])),
        0.04 + 0.30 + 0.15 + 0.18 + 0.36 + 3.5e-6,
        rtol=1e-6,
    )


@pytest.mark.parametrize("scenario", sorted(PAPER))
def test_scenario_files_hold_the_paper_weights(scenario):
    assert load_scenario(scenario).weights == rewards.Weights(**PAPER[scenario])
    with (SCENARIO_DIR / f"{scenario}.toml").open("rb") as f:
        written = tomllib.load(f)["weights"]
    assert set(written) <= {f.name for f in dataclasses.fields(rewards.Weights)}
