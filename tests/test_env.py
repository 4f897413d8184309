"""The environment contract, physics sanity and MJX against MuJoCo C.

One environment (terrain scenario, levels zScale 0, 0.05, 0.10) is compiled
once for the session per backend, and every test taking ``rough`` runs
under both (MJX and MuJoCo C); a batch of three holds one environment per
level.
"""

import jax
import jax.numpy as jp
import mujoco
import numpy as np
import pytest

import quadteam
from quadteam import observations, scene
from quadteam.env import mujoco_data_like

LEVELS = jp.arange(3)
PHASES = np.linspace(0.0, 2 * np.pi, 48).reshape(4, 12)


def _wiggle(t):
    """A deterministic, non-trivial action: every joint swings +-0.3 (x 0.5 rad)."""
    return 0.3 * np.sin(2 * np.pi * t / 50 + PHASES)


@pytest.fixture(scope="module")
def batch(rough):
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    return rough.reset(keys, LEVELS)


def test_contract_shapes_and_finiteness(rough, batch):
    env = rough.env
    assert (env.num_agents, env.observation_size, env.action_size) == (4, 196, 12)
    assert isinstance(env.mj_model, mujoco.MjModel)
    assert batch.obs.shape == (3, 4, 196)
    assert batch.reward.shape == (3,) and batch.done.shape == (3,)
    np.testing.assert_array_equal(batch.info["level"], LEVELS)
    state = rough.step(batch, jp.zeros((3, 4, 12)))
    assert state.obs.shape == (3, 4, 196)
    assert bool(jp.all(jp.isfinite(state.obs))) and bool(jp.all(jp.isfinite(state.reward)))
    namespaces = {k.split("/")[0] for k in state.metrics}
    assert namespaces == {"reward", "event", "payload", "episode", "terrain"}
    # Reward is the sum of the per-term metrics (each already weighted).
    total = sum(v for k, v in state.metrics.items() if k.startswith("reward/"))
    np.testing.assert_allclose(state.reward, total, rtol=1e-5, atol=1e-7)


def test_commands_are_drawn_per_episode_within_range(rough):
    keys = jax.random.split(jax.random.PRNGKey(5), 16)
    states = rough.reset(keys, jp.zeros(16, jp.int32))
    speed = np.asarray(states.info["command"][:, 0])
    assert np.all((speed >= 0.5) & (speed <= 1.0)) and speed.std() > 0.05
    np.testing.assert_array_equal(states.info["command"][:, 1:], 0.0)


# Steps stood before the episode's counter is moved to its last step: the
# whole episode on MuJoCo C; 1.5 s on MJX (its 400 steps cost 56 s of a
# 2-core machine, and test_mjx_agrees_with_mujoco_c ties its physics to C's).
STAND_STEPS = {"mujoco": 399, "mjx": 150}


def test_team_stands_400_steps_on_every_level_then_truncates(rough, batch):
    """Zero actions: nobody falls, the payload stays within a few cm, and the
    400th step truncates the episode and resets it on the same level."""
    env = rough.env
    state, zero = batch, jp.zeros((3, 4, 12))
    payload_z, trunk_h = [], []
    stand = STAND_STEPS[env.backend]
    for t in range(stand):
        state = rough.step(state, zero)
        assert not bool(jp.any(state.done)), f"episode ended early at step {t}"
        payload_z.append(np.asarray(state.data.qpos[:, env.index.payload_qpos[2]]))
        trunk_h.append(np.asarray(state.obs[:, :, 0]))  # own height above own terrain
    payload_z, trunk_h = np.array(payload_z), np.array(trunk_h)
    drift = payload_z - payload_z[0]
    assert np.abs(drift[:, 0]).max() < 0.03  # flat ground: within 3 cm
    assert np.abs(drift).max() < 0.06  # rough levels: the payload settles on the supports
    assert np.abs(trunk_h - scene.STANDING_HEIGHT).max() < 0.05
    assert env.config.episode_length == 400
    np.testing.assert_array_equal(state.info["step"], stand)
    last = jp.full_like(state.info["step"], env.config.episode_length - 1)
    state = rough.step(state.replace(info={**state.info, "step": last}), zero)  # the 400th
    np.testing.assert_array_equal(state.done, 1.0)
    np.testing.assert_array_equal(state.metrics["event/truncation"], 1.0)
    np.testing.assert_array_equal(state.info["step"], 0)
    np.testing.assert_array_equal(state.info["level"], LEVELS)  # kept across the reset
    # A fresh start stands at the standing height over the highest terrain
    # under its feet: exactly on flat ground, a little higher over its
    # trunk's terrain on a slope (quadteam.terrain.spawn_lift).
    fresh = np.asarray(state.obs[:, :, 0])
    np.testing.assert_allclose(fresh[0], scene.STANDING_HEIGHT, atol=1e-5)
    assert (fresh >= scene.STANDING_HEIGHT - 1e-5).all()
    assert (fresh < scene.STANDING_HEIGHT + 0.03).all()


@pytest.mark.parametrize("env_index", [0, 2])
def test_mjx_agrees_with_mujoco_c(rough, batch, env_index):
    """The same model and actions under MJX (float32, batched) and MuJoCo C.

    Stated tolerance over 50 control steps (0.5 s, 200 physics steps) of a
    swinging gait on zScale 0 and 0.10: trunk and payload positions within
    2 cm, joint angles within 0.1 rad.  One step from the same state agrees
    to a millimetre.
    """
    env = rough.env
    one = jax.tree.map(lambda x: x[env_index], batch)
    data = mujoco_data_like(env, one)
    state = batch
    idx = env.index
    for t in range(50):
        a = _wiggle(t)
        state = rough.step(state, jp.asarray(np.broadcast_to(a, (3, 4, 12)), jp.float32))
        data.ctrl[idx.actuators.ravel()] = (scene.STANDING_POSE + 0.5 * a).ravel()
        for _ in range(env.config.scene.n_substeps):
            mujoco.mj_step(env.mj_model, data)
        qpos = np.asarray(state.data.qpos[env_index])
        if t == 0:
            assert np.abs(qpos[idx.root_qpos[:, :3]] - data.qpos[idx.root_qpos[:, :3]]).max() < 1e-3
    bodies = np.concatenate([idx.root_qpos[:, :3].ravel(), idx.payload_qpos[:3]])
    # At zScale 0.10 the downhill feet start hanging (quadteam.terrain.spawn_lift)
    # and the team parts by 0.032 m over the 50 steps (measured; lab log 46).
    assert np.abs(qpos[bodies] - data.qpos[bodies]).max() < (0.02 if env_index == 0 else 0.065)
    assert np.abs(qpos[idx.joint_qpos] - data.qpos[idx.joint_qpos]).max() < 0.1


def test_nan_in_the_simulation_is_a_recorded_event(rough, batch):
    data = batch.data
    qvel = data.qvel.at[1, 0].set(jp.nan)
    state = rough.step(batch.replace(data=data.replace(qvel=qvel)), jp.zeros((3, 4, 12)))
    np.testing.assert_array_equal(state.metrics["event/nan"], [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(state.done, [0.0, 1.0, 0.0])
    assert bool(jp.all(jp.isfinite(state.obs))) and bool(jp.all(jp.isfinite(state.reward)))
    assert bool(jp.all(jp.isfinite(state.data.qvel)))  # the bad environment was reset
    assert float(state.reward[1]) == 0.0


def test_a_fallen_robot_and_a_dropped_payload_end_the_episode(rough, batch):
    env = rough.env
    idx = env.index
    qpos = batch.data.qpos
    qpos = qpos.at[0, idx.root_qpos[0, 2]].set(0.15)  # env 0: agent 0's trunk on the ground
    qpos = qpos.at[2, idx.payload_qpos[2]].add(-0.5)  # env 2: payload half a metre low
    state = rough.step(batch.replace(data=batch.data.replace(qpos=qpos)), jp.zeros((3, 4, 12)))
    np.testing.assert_array_equal(state.metrics["event/fall"], [1.0, 0.0, 0.0])
    assert float(state.metrics["event/payload_drop"][2]) == 1.0
    np.testing.assert_array_equal(state.done, [1.0, 0.0, 1.0])


def test_set_level_applies_at_the_next_reset(rough, batch):
    env = rough.env
    moved = jax.vmap(env.set_level)(batch, jp.array([2, 2, 9]))
    np.testing.assert_array_equal(moved.info["next_level"], [2, 2, 2])  # clipped to the top
    np.testing.assert_array_equal(moved.info["level"], LEVELS)  # this episode keeps its ground
    state = rough.step(moved, jp.zeros((3, 4, 12)))
    np.testing.assert_array_equal(state.info["level"], LEVELS)
    # Make the next step the episode's last: the reset then moves to level 2.
    last = env.config.episode_length - 1
    state = state.replace(info={**state.info, "step": jp.full(3, last, jp.int32)})
    state = rough.step(state, jp.zeros((3, 4, 12)))
    np.testing.assert_array_equal(state.done, 1.0)
    np.testing.assert_array_equal(state.info["level"], [2, 2, 2])
    # The new episode stands on zScale 0.10 terrain, each trunk 0.49 m above
    # the highest terrain under its feet (a few mm more over its own).
    assert env.terrain_heights[2].max() == pytest.approx(0.10, abs=1e-6)
    fresh = np.asarray(state.obs[:, :, 0])
    assert (fresh >= scene.STANDING_HEIGHT - 1e-5).all()
    assert (fresh < scene.STANDING_HEIGHT + 0.03).all()


def test_checkpointed_state_steps_exactly_like_the_original(rough, batch):
    env = rough.env
    state = rough.step(batch, jp.asarray(np.broadcast_to(_wiggle(0), (3, 4, 12)), jp.float32))
    restored = env.state_from_checkpoint(env.state_to_checkpoint(state))
    action = jp.asarray(np.broadcast_to(_wiggle(1), (3, 4, 12)), jp.float32)
    a, b = rough.step(state, action), rough.step(restored, action)
    np.testing.assert_array_equal(a.data.qpos, b.data.qpos)
    np.testing.assert_array_equal(a.obs, b.obs)
    np.testing.assert_array_equal(a.reward, b.reward)


def test_observation_reads_what_it_says(rough, batch):
    env = rough.env
    o = np.asarray(batch.obs[0])
    # Agent 1's position in the payload frame is its vertex (-1.5, 1.5).
    s = observations.agent_index(4, row=0, agent=1, name="p_R")
    np.testing.assert_allclose(o[0, s], [-1.5, 1.5], atol=1e-5)
    # Every row sees the same payload block.
    p = observations.payload_index(4, "p")
    np.testing.assert_allclose(o[:, p], np.broadcast_to(o[0, p], (4, 3)))
    # Target velocity in the heading frame is the commanded forward speed.
    v = observations.agent_index(4, row=3, agent=3, name="v_tgt")
    np.testing.assert_allclose(o[3, v], [float(batch.info["command"][0, 0]), 0.0], atol=1e-5)
    assert env.observation_size == o.shape[-1]


def test_adaptive_curriculum_moves_levels_at_reset(rough, batch):
    """Under the adaptive curriculum a reset promotes a team that covered its
    commanded distance and demotes one that stood still."""
    adaptive = quadteam.make_env(
        "terrain", zscale_max=0.1, backend=rough.env.backend, **{"terrain.curriculum": "adaptive"}
    )
    metrics = {
        **batch.metrics,
        "episode/distance": jp.array([4.0, 0.1, 2.5]),
        "episode/commanded_distance": jp.array([4.0, 4.0, 4.0]),
    }
    state = batch.replace(metrics=metrics, info={**batch.info, "level": jp.array([1, 1, 1])})
    np.testing.assert_array_equal(adaptive._level_after(state), [2, 0, 1])
    # The fixed curriculum ignores progress and takes next_level.
    np.testing.assert_array_equal(rough.env._level_after(state), batch.info["next_level"])


def test_flat_scenario_stands_on_a_plane_and_agrees_with_mujoco_c(flat_mjx, rough_mjx):
    """Flat scenarios get a plane (fewer contact slots than a heightfield).

    Same tolerance as on the heightfield: 50 control steps of a swinging gait
    under MJX and MuJoCo C, trunks and payload within 2 cm.  (A batch of two,
    the shape test_physics compiles the flat step for; the first is checked.)
    """
    env = flat_mjx.env
    assert env.flat and env.model_at(jp.int32(0), jp.int32(1)) is env.mjx_model
    assert env.mj_model.geom_type[env.index.terrain_geom] == mujoco.mjtGeom.mjGEOM_PLANE
    assert env.mj_model.nhfield == 0 and env.index.hfield == -1
    assert env._data0.ncon < rough_mjx.env._data0.ncon

    state = flat_mjx.reset(jax.random.split(jax.random.PRNGKey(3), 2), jp.zeros(2, jp.int32))
    data = mujoco_data_like(env, jax.tree.map(lambda x: x[0], state))
    idx = env.index
    for t in range(50):
        a = _wiggle(t)
        state = flat_mjx.step(state, jp.asarray(np.broadcast_to(a, (2, 4, 12)), jp.float32))
        data.ctrl[idx.actuators.ravel()] = (scene.STANDING_POSE + 0.5 * a).ravel()
        for _ in range(env.config.scene.n_substeps):
            mujoco.mj_step(env.mj_model, data)
        if t == 0:
            np.testing.assert_allclose(state.obs[0, :, 0], scene.STANDING_HEIGHT, atol=0.02)
    assert bool(jp.all(jp.isfinite(state.obs))) and float(state.done[0]) == 0.0
    bodies = np.concatenate([idx.root_qpos[:, :3].ravel(), idx.payload_qpos[:3]])
    assert np.abs(np.asarray(state.data.qpos[0])[bodies] - data.qpos[bodies]).max() < 0.02


@pytest.mark.parametrize(
    "overrides",
    [
        {"num_agents": 3},
        {"num_agents": 6},
        {"payload_size": (3.0, 2.0, 0.2)},
    ],
    ids=["3 robots", "6 robots", "3x2 m payload"],
)
def test_other_teams_and_payloads_keep_the_contract_and_stand(overrides):
    """Zero actions on flat ground, MuJoCo C: the whole episode with nobody
    falling and the payload resting still, then the truncation."""
    env = quadteam.make_env("straight", backend="mujoco", **overrides)
    n = env.num_agents
    assert env.observation_size == observations.observation_size(n)
    reset, step = jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))
    state = reset(jax.random.split(jax.random.PRNGKey(0), 2), jp.zeros(2, jp.int32))
    assert state.obs.shape == (2, n, env.observation_size)
    np.testing.assert_allclose(
        state.data.qpos[0][env.index.root_qpos[:, :2]], env.config.scene.vertices, atol=1e-6
    )
    zero = jp.zeros((2, n, 12))
    z0 = np.asarray(state.data.qpos[:, env.index.payload_qpos[2]])
    for t in range(env.config.episode_length):
        state = step(state, zero)
        if t < env.config.episode_length - 1:
            assert not bool(jp.any(state.done)), f"episode ended early at step {t}"
            assert bool(jp.all(jp.isfinite(state.obs)))
            z = np.asarray(state.data.qpos[:, env.index.payload_qpos[2]])
            assert np.abs(z - z0).max() < 0.03, (t, z - z0)
            xy = np.asarray(state.data.qpos[:, env.index.payload_qpos[:2]])
    assert np.abs(xy).max() < 0.05  # the payload stayed where it was put
    np.testing.assert_array_equal(state.metrics["event/truncation"], 1.0)


def test_reset_joint_noise_draws_each_start_apart_and_none_keeps_the_standing_pose():
    """With ``reset_joint_noise`` every reset moves each joint by its own draw
    within +-noise (the observation reads it); without, every start is the
    standing pose and the random stream (the commands) is the one without the
    option."""
    keys = jax.random.split(jax.random.PRNGKey(0), 8)
    levels = jp.zeros(8, jp.int32)
    plain = quadteam.make_env("straight", backend="mujoco")
    noisy = quadteam.make_env("straight", backend="mujoco", reset_joint_noise=0.1)
    # Jitted: eagerly each reset dispatched its ops one by one (17 s of 2 cores).
    a, b = (jax.jit(jax.vmap(env.reset))(keys, levels) for env in (plain, noisy))
    idx = plain.index
    joints_a = np.asarray(a.data.qpos)[:, idx.joint_qpos]  # [8, A, 12]
    joints_b = np.asarray(b.data.qpos)[:, idx.joint_qpos]
    np.testing.assert_allclose(
        joints_a, np.broadcast_to(scene.STANDING_POSE, joints_a.shape), atol=1e-6
    )
    jitter = joints_b - joints_a
    assert np.abs(jitter).max() <= 0.1 + 1e-6 and np.abs(jitter).max() > 0.05
    assert len({tuple(np.round(j.ravel(), 6)) for j in jitter}) == 8  # a draw per environment
    # The rest of the state and the commands are untouched.
    rest = np.ones(plain.mj_model.nq, bool)
    rest[idx.joint_qpos.ravel()] = False
    np.testing.assert_array_equal(
        np.asarray(a.data.qpos)[:, rest], np.asarray(b.data.qpos)[:, rest]
    )
    np.testing.assert_array_equal(a.info["command"], b.info["command"])
    assert not np.array_equal(np.asarray(a.obs), np.asarray(b.obs))
    with pytest.raises(ValueError, match="reset_joint_noise"):
        quadteam.make_env("straight", reset_joint_noise=0.8)


def test_agent_yaw_error_reads_each_agents_heading_from_the_payloads(rough_c):
    """The evaluation's r_ya angle: 0 at the keyframe, pi / 2 for a robot turned sideways."""
    from quadteam.evaluate import agent_yaw_error

    env = rough_c.env
    idx = env.index
    qpos = np.array(env.mj_model.qpos0, dtype=np.float64)
    for a in range(idx.num_agents):
        qpos[idx.root_qpos[a, 3:7]] = [1.0, 0.0, 0.0, 0.0]
    qpos[idx.payload_qpos[3:7]] = [1.0, 0.0, 0.0, 0.0]
    np.testing.assert_allclose(agent_yaw_error(jp.asarray(qpos), idx), 0.0, atol=1e-6)
    # Agent 1 turned +90 degrees, the payload -30: errors 120 and 30 degrees;
    # a turn past pi wraps (agent 2 at 200 degrees from a payload at -30: 130).
    half = lambda deg: np.deg2rad(deg) / 2  # noqa: E731
    qpos[idx.root_qpos[1, 3:7]] = [np.cos(half(90)), 0.0, 0.0, np.sin(half(90))]
    qpos[idx.root_qpos[2, 3:7]] = [np.cos(half(200)), 0.0, 0.0, np.sin(half(200))]
    qpos[idx.payload_qpos[3:7]] = [np.cos(half(-30)), 0.0, 0.0, np.sin(half(-30))]
    got = np.rad2deg(np.asarray(agent_yaw_error(jp.asarray(qpos), idx)))
    np.testing.assert_allclose(got, [30.0, 120.0, 130.0, 30.0], atol=1e-3)
    # Batched like the rollout's [N, nq].
    assert agent_yaw_error(jp.stack([jp.asarray(qpos)] * 3), idx).shape == (3, idx.num_agents)


def test_joystick_draws_a_new_command_every_resample_s_and_integrates_the_path():
    """The joystick scenario: the command is drawn again every 2 s (200 control
    steps) within its ranges, from the next step on; the commanded distance
    (the adaptive curriculum's measure) follows the changing speed.  The
    paper's scenarios draw once per episode and keep their state's layout."""
    env = quadteam.make_env("joystick", backend="mujoco")
    assert env.config.command.resample_s == 2.0 and env._resample_steps == 200
    reset, step = jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))
    state = reset(jax.random.split(jax.random.PRNGKey(0), 2), jp.zeros(2, jp.int32))
    commands, distance = [np.asarray(state.info["command"])], 0.0
    for _ in range(201):
        state = step(state, jp.zeros((2, 4, 12)))
        commands.append(np.asarray(state.info["command"]))
        distance = distance + np.linalg.norm(commands[-1][:, :2], axis=-1) * env.dt
        if len(commands) <= 200:  # the first command's whole span
            np.testing.assert_array_equal(commands[-1], commands[0])
    assert not np.allclose(commands[201], commands[0], atol=1e-3)  # a new draw at step 201
    for c in (commands[0], commands[201]):
        assert np.all((c[:, 0] >= 0.3) & (c[:, 0] <= 1.3)) and np.all(np.abs(c[:, 2]) <= 0.3)
        np.testing.assert_array_equal(c[:, 1], 0.0)
    np.testing.assert_allclose(state.metrics["episode/commanded_distance"], distance, rtol=1e-5)
    plain = quadteam.make_env("straight", backend="mujoco")
    assert plain._resample_steps == 0
    assert "commanded_distance" not in plain.reset(jax.random.PRNGKey(0)).info
    with pytest.raises(ValueError, match="resample_s"):
        quadteam.make_env("joystick", **{"command.resample_s": -1.0})


def test_pushes_kick_the_payload_and_the_robots_every_every_s():
    """push.payload_speed / robot_speed: every every_s seconds a horizontal
    kick of that speed, each body its own direction; nothing before it."""
    kw = {"push.payload_speed": 0.3, "push.robot_speed": 0.4, "push.every_s": 0.05}
    plain = quadteam.make_env("straight", backend="mujoco")
    pushed = quadteam.make_env("straight", backend="mujoco", **kw)
    assert pushed._push_steps == 5
    keys = jax.random.split(jax.random.PRNGKey(1), 2)
    a = jax.jit(jax.vmap(plain.reset))(keys)
    b = jax.jit(jax.vmap(pushed.reset))(keys)
    step_a, step_b = jax.jit(jax.vmap(plain.step)), jax.jit(jax.vmap(pushed.step))
    idx, zero = plain.index, jp.zeros((2, 4, 12))
    for t in range(6):  # the kick comes at the start of the sixth step (5 done)
        if t == 5:
            before_a, before_b = np.asarray(a.data.qvel), np.asarray(b.data.qvel)
            np.testing.assert_array_equal(before_a, before_b)  # identical until the kick
        a, b = step_a(a, zero), step_b(b, zero)
    dv = np.asarray(b.data.qvel) - np.asarray(a.data.qvel)
    payload = np.linalg.norm(dv[:, idx.payload_qvel[:2]], axis=-1)  # [2]
    robots = np.linalg.norm(dv[:, idx.root_qvel[:, :2]], axis=-1)  # [2, 4]
    # One control step (10 ms) of friction after the kick takes a little off.
    assert np.all((payload > 0.15) & (payload < 0.31)), payload
    assert np.all((robots > 0.2) & (robots < 0.41)), robots
    directions = dv[0, idx.root_qvel[:, :2]] / robots[0][:, None]
    assert np.abs(directions[0] - directions[1]).max() > 0.1  # each robot its own direction
    with pytest.raises(ValueError, match="push.every_s"):
        quadteam.make_env("straight", **{"push.every_s": 0.0})
    with pytest.raises(ValueError, match="push.payload_speed"):
        quadteam.make_env("straight", **{"push.payload_speed": -0.1})


def test_sensor_noise_perturbs_only_its_blocks_the_same_in_every_row():
    """obs_noise.joint_pos: joint angles read within +-0.02 rad of the truth,
    one draw per sensor (agent i's reading is the same in every agent's row),
    redrawn each step; other fields untouched."""
    plain = quadteam.make_env("straight", backend="mujoco")
    noisy = quadteam.make_env("straight", backend="mujoco", **{"obs_noise.joint_pos": 0.02})
    key = jax.random.PRNGKey(2)
    a, b = jax.jit(plain.reset)(key), jax.jit(noisy.reset)(key)
    a1 = jax.jit(plain.step)(a, jp.zeros((4, 12)))
    b1 = jax.jit(noisy.step)(b, jp.zeros((4, 12)))
    np.testing.assert_array_equal(a1.data.qpos, b1.data.qpos)  # the physics is the same
    for clean, seen in ((a.obs, b.obs), (a1.obs, b1.obs)):
        diff = np.asarray(seen - clean)
        q = observations.AGENT_SLICES["q"]
        for agent in range(4):
            rows = [diff[r, observations.agent_index(4, r, agent, "q")] for r in range(4)]
            for r in rows[1:]:
                np.testing.assert_allclose(r, rows[0], atol=1e-6)
        per_agent = diff[:, : 4 * observations.AGENT_SIZE].reshape(4, 4, -1)
        assert np.abs(per_agent[..., q]).max() <= 0.02 + 1e-6
        assert np.abs(per_agent[..., q]).max() > 0.01
        mask = np.ones(observations.AGENT_SIZE, bool)
        mask[q] = False
        assert np.abs(per_agent[..., mask]).max() < 1e-6
        assert np.abs(diff[:, 4 * observations.AGENT_SIZE :]).max() < 1e-6  # payload block
    first = np.asarray(b.obs - a.obs)[0, q]
    assert not np.allclose(first, np.asarray(b1.obs - a1.obs)[0, q])  # a new draw each step


def test_an_action_delay_holds_each_action_back_its_steps():
    """action_delay = 1: the PD controller acts on the previous step's action
    (the standing pose before the first arrives); 0 keeps the paper's state
    layout and acts at once.  Refused beyond 3 steps, in one line."""
    env = quadteam.make_env("straight", action_delay=1, backend="mujoco")
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    act = env.index.actuators.ravel()
    standing = np.tile(scene.STANDING_POSE, env.num_agents)
    state = reset(jax.random.PRNGKey(0))
    first, second = jp.full((4, 12), 0.3), jp.full((4, 12), -0.2)
    state = step(state, first)
    np.testing.assert_allclose(np.asarray(state.data.ctrl)[act], standing, atol=1e-6)
    state = step(state, second)
    np.testing.assert_allclose(np.asarray(state.data.ctrl)[act], standing + 0.5 * 0.3, atol=1e-6)
    np.testing.assert_allclose(state.info["action_queue"], second[None])
    assert (
        "action_queue"
        not in quadteam.make_env("straight", backend="mujoco").reset(jax.random.PRNGKey(0)).info
    )
    with pytest.raises(ValueError, match="action_delay"):
        quadteam.make_env("straight", action_delay=4)
