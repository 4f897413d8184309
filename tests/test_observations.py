"""The 196-number observation layout."""

import jax.numpy as jp
import numpy as np
import pytest

from quadteam import observations as obs


def test_four_agents_give_196():
    assert obs.AGENT_SIZE == 46 and obs.PAYLOAD_SIZE == 12
    assert obs.observation_size(4) == 196


def _fields(num_agents):
    # Every number tells where it came from: agent * 100 + field index in the block.
    out = {}
    for name, n in obs.AGENT_LAYOUT:
        start = obs.AGENT_SLICES[name].start
        vals = [[a * 100 + start + k for k in range(n)] for a in range(num_agents)]
        out[name] = jp.asarray(vals, jp.float32) if n > 1 else jp.asarray(vals, jp.float32)[:, 0]
    return out


def test_rows_are_ego_first_then_cyclic_then_payload():
    blocks = obs.agent_block(**_fields(4))
    assert blocks.shape == (4, 46)
    payload = obs.payload_block(
        p=jp.array([1.0, 2, 3]), theta=jp.zeros(3), v=jp.zeros(3), omega=jp.array([0, 0, 9.0])
    )
    full = obs.assemble(blocks, payload)
    assert full.shape == (4, 196)
    # Row 2 starts with agent 2's block, then agents 3, 0, 1.
    np.testing.assert_array_equal(full[2, :46], blocks[2])
    np.testing.assert_array_equal(full[2, 46:92], blocks[3])
    np.testing.assert_array_equal(full[2, 92:138], blocks[0])
    # Row 0 is the canonical team order.
    np.testing.assert_array_equal(full[0, :184], blocks.reshape(-1))
    # agent_index finds a field wherever it sits.
    s = obs.agent_index(4, row=2, agent=0, name="contact")
    np.testing.assert_array_equal(full[2, s], [34, 35, 36, 37])
    np.testing.assert_array_equal(full[:, obs.payload_index(4, "omega")][:, 2], 9.0)


def test_a_field_of_the_wrong_width_is_refused():
    fields = _fields(4)
    fields["p_R"] = jp.zeros((4, 3))
    with pytest.raises(ValueError, match="p_R"):
        obs.agent_block(**fields)


# --- The command frame (observation_frame = "command") ----------------------


def _world_fields(rng):
    """A random agent block [4, 46] and payload block [12]."""
    return rng.normal(size=(4, obs.AGENT_SIZE)), rng.normal(size=obs.PAYLOAD_SIZE)


@pytest.mark.parametrize("lib", [np, jp])
def test_the_command_frame_turns_the_world_fields_and_nothing_else(lib):
    agent, payload = _world_fields(np.random.default_rng(0))
    agent, payload = lib.asarray(agent), lib.asarray(payload)
    a0, p0 = obs.in_frame(agent, payload, lib.asarray(0.0))
    np.testing.assert_array_equal(a0, agent)  # a heading of 0: the same numbers
    np.testing.assert_array_equal(p0, payload)
    phi = 0.7
    a, p = obs.in_frame(agent, payload, lib.asarray(phi))
    yaw = obs.AGENT_SLICES["theta"].start + 2
    want_yaw = (np.asarray(agent)[:, yaw] - phi + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(np.asarray(a)[:, yaw], want_yaw, atol=1e-6)
    others = np.delete(np.arange(obs.AGENT_SIZE), yaw)
    np.testing.assert_array_equal(np.asarray(a)[:, others], np.asarray(agent)[:, others])
    back = np.array([[np.cos(phi), np.sin(phi)], [-np.sin(phi), np.cos(phi)]])
    for name in ("p", "v", "omega"):
        s = obs.PAYLOAD_SLICES[name]
        x, x0 = np.asarray(p)[s], np.asarray(payload)[s]
        np.testing.assert_allclose(x[:2], back @ x0[:2], atol=1e-6)
        assert x[2] == x0[2]
    s = obs.PAYLOAD_SLICES["theta"]
    np.testing.assert_array_equal(np.asarray(p)[s][:2], np.asarray(payload)[s][:2])
    # The very numbers at a heading of 0, a yaw of +pi and a -0.0 included.
    edge_agent, edge_payload = np.array(agent), np.array(payload)
    edge_agent[:, yaw] = np.pi
    edge_payload[obs.PAYLOAD_SLICES["v"].start] = -0.0
    a0, p0 = obs.in_frame(lib.asarray(edge_agent), lib.asarray(edge_payload), lib.asarray(0.0))
    assert np.asarray(a0).tobytes() == np.asarray(lib.asarray(edge_agent)).tobytes()
    assert np.asarray(p0).tobytes() == np.asarray(lib.asarray(edge_payload)).tobytes()


def test_the_local_row_turns_the_payloads_angular_velocity_too():
    """Of what the local row adds, only the payload's angular velocity is a
    world-frame field: the command frame turns its x-y and nothing else."""
    from types import SimpleNamespace

    rng = np.random.default_rng(1)
    per_agent = {k: rng.normal(size=(4, 3)) for k in ("agent_pos", "agent_euler", "agent_vel")}
    payload = ("payload_pos", "payload_vel", "payload_euler", "payload_angvel")
    kin = SimpleNamespace(**per_agent, **{k: rng.normal(size=3) for k in payload})
    blocks = rng.normal(size=(4, obs.AGENT_SIZE))
    tgt = {"vertex": rng.normal(size=(4, 2))}
    world = obs.local_rows(blocks, kin, tgt)
    phi = -0.4
    turned = obs.local_rows(blocks, kin, tgt, np.asarray(phi))
    s = obs.LOCAL_SLICES["payload_omega"]
    w = kin.payload_angvel
    want = [np.cos(phi) * w[0] + np.sin(phi) * w[1], -np.sin(phi) * w[0] + np.cos(phi) * w[1], w[2]]
    np.testing.assert_allclose(turned[:, s], np.broadcast_to(want, (4, 3)), atol=1e-12)
    rest = np.delete(np.arange(obs.LOCAL_SIZE), np.arange(s.start, s.stop))
    np.testing.assert_array_equal(turned[:, rest], world[:, rest])
    assert obs.local_rows(blocks, kin, tgt, np.asarray(0.0)).tobytes() == world.tobytes()


@pytest.fixture(scope="module")
def turning(tmp_path_factory):
    """The curve (-0.2 rad/s) on MuJoCo C read in the command frame: 60 steps of
    four environments under random actions, with play's world for it."""
    import jax

    import quadteam
    from quadteam.export import write_world

    env = quadteam.make_env("curve", backend="mujoco", observation_frame="command")
    reset, step = jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))
    state = reset(jax.random.split(jax.random.PRNGKey(0), 4))
    key, states = jax.random.PRNGKey(1), []
    for _ in range(60):
        key, k = jax.random.split(key)
        action = 0.3 * jax.random.normal(k, (4, env.num_agents, env.action_size))
        state = step(state, action)
        states.append(state)
    out = tmp_path_factory.mktemp("world")
    write_world(env.config, out)
    return env, states, out


def test_the_command_frame_reads_the_heading_error(turning):
    """In the command frame the payload's yaw is r_aa's heading error and its
    velocity is read against the commanded heading."""
    from quadteam import targets
    from quadteam.play import commanded_heading

    env, states, _ = turning
    state = states[-1]
    heading = np.asarray(state.info["heading"])
    # The frame has turned, as play reckons it after as many steps (no reset here).
    assert (np.asarray(state.info["step"]) == 60).all()
    want = commanded_heading(60, np.array([0.5, 0.0, -0.2]), env.dt)
    assert want == pytest.approx(-0.12) and np.allclose(heading, want, atol=1e-5)
    row = np.asarray(state.obs)[:, 0]  # robot 0's row in each environment
    theta = row[:, obs.payload_index(4, "theta")]
    np.testing.assert_allclose(theta[:, 2], np.asarray(state.info["yaw_error_history"])[:, -1],
                               atol=1e-5)  # fmt: skip
    import jax

    kin = jax.vmap(env._read)(state.data, state.info)  # the world-frame readings
    for agent in range(4):
        got = row[:, obs.agent_index(4, row=0, agent=agent, name="theta")]
        want = np.asarray(kin.agent_euler)[:, agent]
        np.testing.assert_allclose(got[:, :2], want[:, :2], atol=1e-6)  # roll, pitch as they are
        np.testing.assert_allclose(got[:, 2], targets.wrap_angle(want[:, 2] - heading), atol=1e-5)
    v = row[:, obs.payload_index(4, "v")]
    c, s_ = np.cos(heading), np.sin(heading)
    world_v = np.asarray(kin.payload_vel)
    np.testing.assert_allclose(v[:, 0], c * world_v[:, 0] + s_ * world_v[:, 1], atol=1e-5)
    np.testing.assert_allclose(v[:, 1], -s_ * world_v[:, 0] + c * world_v[:, 1], atol=1e-5)


def test_play_reads_the_command_frame_as_the_environment_does(turning):
    """quadteam.play's world, told the commanded heading, computes the
    environment's observations from the same physics states."""
    from types import SimpleNamespace

    from quadteam.play import World

    env, states, out = turning
    world = World(out)
    assert world.observation_frame == "command"
    command = np.array([0.5, 0.0, -0.2])
    for state in states[29:31]:
        for e in range(4):
            if int(state.info["step"][e]) == 0:  # reset this step
                continue
            d = SimpleNamespace(**{k: np.asarray(getattr(state.data, k))[e].astype(np.float64)
                                   for k in ("qpos", "qvel", "sensordata")})  # fmt: skip
            got = world.observe(d, 0, command, heading=float(state.info["heading"][e]))[0]
            np.testing.assert_allclose(got, np.asarray(state.obs)[e], rtol=1e-5, atol=2e-5)


def test_evaluate_reads_a_run_in_its_own_frame_in_any_scenario(tmp_path):
    """A run trained in the command frame is evaluated in it, in its own
    scenario and in another one (train.evaluate --scenario ...)."""
    from quadteam import rundir
    from quadteam.config import load_scenario
    from quadteam.evaluate import EvalConfig, eval_scenario
    from quadteam.train_config import TrainConfig

    run = tmp_path / "turning-run"
    run.mkdir()
    rundir.save_config(run, load_scenario("curve", observation_frame="command"), TrainConfig())
    for scenario in (None, "curve", "joystick", "straight"):
        got = eval_scenario(run, EvalConfig(scenario=scenario))
        assert got.observation_frame == "command", scenario


def test_a_policy_that_turned_keeps_its_frame_and_a_straight_one_may_change_it():
    """--init-from: the frames agree only while the command does not turn, so a
    curve policy of the world frame is refused in a command-frame run, and the
    straight recipe's policy starts one (the curve recipe's start)."""
    import dataclasses
    from pathlib import Path

    import quadteam
    from quadteam import rundir
    from quadteam.ppo import runner
    from quadteam.ppo.train import make_train

    results = Path(__file__).resolve().parent.parent / "results"
    for source, refused in (("recipe-curve-S0", True), ("recipe-S0", False)):
        warm = runner.WarmStart.of(results / source)
        scenario, cfg = rundir.load_config(results / source)
        assert scenario.observation_frame == "world"
        cfg = dataclasses.replace(cfg, num_envs=2, unroll_length=2, num_minibatches=1)
        env = quadteam.make_env(dataclasses.replace(scenario, observation_frame="command"))
        trainer = make_train(env, cfg)
        if refused:
            with pytest.raises(runner.WarmStartMismatch, match="observation_frame=world"):
                warm.check(env, cfg, trainer)
        else:
            warm.check(env, cfg, trainer)
        warm.check(quadteam.make_env(scenario), cfg, trainer)  # its own frame: accepted
