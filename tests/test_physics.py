"""The physics seam: MJX and MuJoCo C behind one environment contract.

From the same reset and the same 50 control steps of a swinging gait, the
two backends' observations, reward terms and events must agree within the
tolerances below, on flat ground (a plane) and on rough levels (zScale 0,
0.05 and 0.10).  They are two simulators (float32 MJX, float64 MuJoCo C with
float32 state between control steps), so contacts drift apart a little: the
tolerances are what 50 steps of this gait keep, with about a factor of two
of margin over what was measured when they were set.
"""

import dataclasses

import jax
import jax.numpy as jp
import numpy as np
import pytest
from conftest import Compiled

import quadteam
from quadteam import observations, physics

PHASES = np.linspace(0.0, 2 * np.pi, 48).reshape(4, 12)
STEPS = 50

# Largest |MJX - MuJoCo C| of each observation field over the 50 steps (SI units).
OBS_TOLERANCE = {
    "h": 0.01, "theta": 0.1, "q": 0.15, "qd": 8.0, "v": 0.15, "omega": 1.5,
    "p_R": 0.03, "h_tgt": 0.005, "v_tgt": 0.08, "e_v": 0.1, "e_w": 0.6, "s_vr": 0.03,
}  # fmt: skip
PAYLOAD_TOLERANCE = {"p": 0.02, "theta": 0.01, "v": 0.4, "omega": 0.3}
FLAT = {"obs": OBS_TOLERANCE, "payload": PAYLOAD_TOLERANCE, "reward": {}}
# On rough levels each robot starts at the standing height over the highest
# terrain under its feet (quadteam.terrain.spawn_lift): its downhill feet
# hang and drop, the payload rests on the highest support and tips onto the
# others, and the two simulators resolve that start apart.  Measured on MJX's
# JAX implementation over 50 steps at zScale 0-0.10 (lab log 46): the robots'
# position under the payload p_R 0.097 m, their velocity error e_v 0.130 m/s,
# s_vr 0.038; the payload's position 0.030 m, tilt 0.024 rad, speed 0.68 m/s;
# r_v 0.0029 and slip 0.035 a step.  When every trunk stood over its own
# terrain (feet up to 37 mm inside the hills at zScale 0.5) each was within
# the flat tolerances; these are about twice the new values.
ROUGH = {
    "obs": {**OBS_TOLERANCE, "p_R": 0.2, "e_v": 0.26, "s_vr": 0.075},
    "payload": {**PAYLOAD_TOLERANCE, "p": 0.06, "theta": 0.05, "v": 1.4},
    "reward": {"reward/linear_velocity": 0.006, "reward/slip": 0.07},
}
# Weighted reward terms, per step; slip sums over the feet in contact, whose
# flags flip where a foot hovers at the contact margin, so it gets more room.
REWARD_TOLERANCE = 0.002
SLIP_TOLERANCE = 0.03


def _gait(t):
    return 0.3 * np.sin(2 * np.pi * t / 50 + PHASES)


def _trace(compiled, levels):
    state = compiled.reset(jax.random.split(jax.random.PRNGKey(0), len(levels)), levels)
    out = []
    for t in range(STEPS):
        action = jp.asarray(np.broadcast_to(_gait(t), (len(levels), 4, 12)), jp.float32)
        state = compiled.step(state, action)
        out.append(jax.device_get((state.obs, state.metrics)))
    return out


@pytest.fixture(scope="module")
def flat_pair(flat_mjx):
    return [flat_mjx, Compiled(quadteam.make_env("straight", backend="mujoco"))]


def _assert_agree(a, b, tolerance=FLAT):
    obs_a = np.array([o for o, _ in a])  # [T, B, A, 196]
    obs_b = np.array([o for o, _ in b])
    agent = slice(0, observations.AGENT_SIZE)  # each row's own block
    for name, sl in observations.AGENT_SLICES.items():
        if name == "contact":
            agree = np.mean(obs_a[..., agent][..., sl] == obs_b[..., agent][..., sl])
            assert agree > 0.95, f"foot contact flags agree on {agree:.1%}"
            continue
        diff = np.abs(obs_a[..., agent][..., sl] - obs_b[..., agent][..., sl]).max()
        assert diff < tolerance["obs"][name], f"{name}: {diff:.4f}"
    for name in observations.PAYLOAD_SLICES:
        p = observations.payload_index(4, name)
        diff = np.abs(obs_a[..., p] - obs_b[..., p]).max()
        assert diff < tolerance["payload"][name], f"payload {name}: {diff:.4f}"
    for key in a[0][1]:
        va = np.array([m[key] for _, m in a])
        vb = np.array([m[key] for _, m in b])
        if key.startswith("event/"):
            np.testing.assert_array_equal(va, vb, err_msg=key)
        elif key.startswith("reward/"):
            tol = SLIP_TOLERANCE if key == "reward/slip" else REWARD_TOLERANCE
            tol = tolerance["reward"].get(key, tol)
            assert np.abs(va - vb).max() < tol, f"{key}: {np.abs(va - vb).max():.5f}"
    # Not vacuous: the gait moves the team and the two traces are not identical.
    assert np.abs(obs_a[..., 16:28]).max() > 1.0  # joint velocities of the swing
    assert np.abs(obs_a - obs_b).max() > 0


def test_backends_agree_on_flat_ground(flat_pair):
    mjx_env, c_env = flat_pair
    levels = jp.zeros(2, jp.int32)
    _assert_agree(_trace(mjx_env, levels), _trace(c_env, levels))


def test_backends_agree_on_rough_levels(rough_mjx, rough_c):
    levels = jp.arange(3)
    _assert_agree(_trace(rough_mjx, levels), _trace(rough_c, levels), ROUGH)


def test_backends_agree_under_domain_randomization(randomized_mjx, randomized_c, flat_c):
    """Every randomized quantity at once, each environment its own draw: the
    same draws (the same reset keys) mean the same world on both backends."""
    levels = jp.zeros(2, jp.int32)
    a, b = _trace(randomized_mjx, levels), _trace(randomized_c, levels)
    _assert_agree(a, b)
    # Not vacuous: the randomized worlds step apart from the nominal one.
    nominal = _trace(flat_c, levels)  # the same scene, nominal
    assert np.abs(np.array([o for o, _ in b]) - np.array([o for o, _ in nominal])).max() > 0.1


@pytest.fixture(scope="module")
def flat_warp():
    """The straight scenario on MJX's Warp implementation (warp-lang, CPU here)."""
    pytest.importorskip("warp", reason="backend mjx-warp needs warp-lang (the warp extra)")
    return Compiled(quadteam.make_env("straight", backend="mjx-warp"))


@pytest.mark.slow
def test_mjx_warp_agrees_with_mujoco_c_on_flat_ground(flat_warp, flat_c):
    """MJX through Warp meets the same tolerances against MuJoCo C as MJX's JAX
    implementation does (measured on the CPU: h 0.0004 m, q 0.023 rad)."""
    levels = jp.zeros(2, jp.int32)
    _assert_agree(_trace(flat_warp, levels), _trace(flat_c, levels))
    assert flat_warp.env.backend == "mjx-warp"


@pytest.mark.slow
def test_warp_stays_silent_on_the_solver_limits_we_chose(flat_warp, capfd):
    """Warp's warning mask leaves out only the Newton and line-search limits
    (PERF.md's 4 and 5 iterations, reached nearly every step), so its kernels
    stop printing them while every other overflow still prints."""
    from mujoco.mjx.third_party.mujoco_warp import OverflowType

    from quadteam.physics import WARP_SILENT_OVERFLOWS

    assert WARP_SILENT_OVERFLOWS == OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS
    mask = flat_warp.env.physics.mjx_model.opt._impl.warn_overflow
    assert mask == int(OverflowType.ALL) & ~WARP_SILENT_OVERFLOWS
    assert mask & OverflowType.HFIELD and mask & OverflowType.NARROWPHASE
    _trace(flat_warp, jp.zeros(2, jp.int32))
    assert "iterations limit reached" not in capfd.readouterr().out


@pytest.mark.slow
def test_mjx_warp_trains_two_iterations(flat_warp):
    """The training iteration compiles and runs on Warp, and its donated state
    leaves the environment's own data whole (Warp's batch-wide contact
    buffers were once handed back as the environment's, then deleted)."""
    from quadteam.networks import NetworkConfig
    from quadteam.ppo.train import TrainConfig, make_train

    cfg = TrainConfig(num_envs=4, unroll_length=3, num_minibatches=2, num_iterations=2,
                      network=NetworkConfig(hidden=(16, 16)))  # fmt: skip
    trainer = make_train(flat_warp.env, cfg)
    state = trainer.init(jax.random.PRNGKey(0))
    for _ in range(2):
        state, metrics = trainer.iteration(state)
    assert np.isfinite(float(metrics["loss/total"]))
    assert int(state.iteration) == 2
    # The physics-limit row resets op by op (vmap, no jit), which hands out
    # the very arrays of the environment's own data where Warp leaves them
    # unbatched, then donates them; the environment must still start episodes.
    from quadteam.benchmark import measure_physics

    assert measure_physics(flat_warp.env, batch=2, steps=1, repeats=1)["backend"] == "mjx-warp"
    fresh = jax.jit(jax.vmap(flat_warp.env.reset))(jax.random.split(jax.random.PRNGKey(1), 2))
    assert np.all(np.isfinite(np.asarray(fresh.obs)))


@pytest.mark.slow
def test_mjx_warp_agrees_with_mujoco_c_on_rough_levels(rough_c):
    """Each environment on its own terrain under Warp, which holds one
    ``hfield_data`` for the whole batch: every terrain is a tile of an atlas
    heightfield, and each world moves the atlas so that its tile lies under
    its team.  (Swapping ``hfield_data`` per environment, as the JAX
    implementation is given it, left environments 1-2 standing on
    environment 0's ground: 0.06 m off.)"""
    pytest.importorskip("warp", reason="backend mjx-warp needs warp-lang (the warp extra)")
    rough_warp = Compiled(quadteam.make_env("terrain", zscale_max=0.1, backend="mjx-warp"))
    assert rough_warp.env.backend == "mjx-warp"
    m = rough_warp.env.physics._mj_model  # 3 levels x 2 variants: an atlas of 3 x 2 tiles
    assert (m.nhfield, m.hfield_nrow[0], m.hfield_ncol[0]) == (1, 2 * 121, 3 * 161)
    levels = jp.arange(3)
    _assert_agree(_trace(rough_warp, levels), _trace(rough_c, levels), ROUGH)


@pytest.mark.slow
def test_mjx_warp_agrees_with_mujoco_c_on_randomized_rough_levels(rough_c):
    """Domain randomization on Warp's atlases (a terrain robust run on one
    GPU): each world's own masses, gains and frictions, the ground friction
    it drew copied to every atlas, meet MuJoCo C's world from the same reset
    keys within the rough-level tolerances (``ROUGH``)."""
    pytest.importorskip("warp", reason="backend mjx-warp needs warp-lang (the warp extra)")
    from conftest import RANDOMIZED

    kw = dict(zscale_max=0.1, **RANDOMIZED)
    warp_env = Compiled(quadteam.make_env("terrain", backend="mjx-warp", **kw))
    c_env = Compiled(quadteam.make_env("terrain", backend="mujoco", **kw))
    levels = jp.arange(3)
    a, b = _trace(warp_env, levels), _trace(c_env, levels)
    _assert_agree(a, b, ROUGH)
    # Not vacuous: the randomized worlds step apart from the nominal ones.
    nominal = _trace(rough_c, levels)
    assert np.abs(np.array([o for o, _ in b]) - np.array([o for o, _ in nominal])).max() > 0.1


def test_backend_choice():
    assert physics.resolve_backend("mjx") == "mjx"
    assert physics.resolve_backend("mujoco") == "mujoco"
    # This suite runs on a CPU: auto picks MuJoCo C there.
    assert jax.default_backend() != "cpu" or physics.resolve_backend("auto") == "mujoco"
    with pytest.raises(ValueError, match="backend='bullet' is unknown"):
        physics.resolve_backend("bullet")
    with pytest.raises(ValueError, match="backend="):
        quadteam.make_env("straight", backend="bullet")


@pytest.mark.parametrize(
    "platform, devices, warp, flat, chosen, why",
    [
        ("cpu", 1, True, True, "mujoco", "MuJoCo C"),
        ("gpu", 1, True, True, "mjx-warp", "Warp implementation"),  # the faster (PERF.md)
        ("gpu", 1, True, False, "mjx-warp", "Warp implementation"),  # from its atlases
        ("gpu", 1, False, True, "mjx", "not installed"),
        ("gpu", 2, True, True, "mjx", "2 devices"),  # its buffers hold one device's batch
        ("tpu", 1, True, True, "mjx", "not tpu"),
    ],
)
def test_auto_on_each_platform(monkeypatch, platform, devices, warp, flat, chosen, why):
    monkeypatch.setattr(physics.jax, "default_backend", lambda: platform)
    monkeypatch.setattr(physics.jax, "device_count", lambda: devices)
    monkeypatch.setattr(physics, "warp_installed", lambda: warp)
    assert physics.resolve_backend("auto", flat=flat) == chosen
    assert physics.resolve_backend("mjx", flat=flat) == "mjx"  # a name given is kept
    assert why in physics.auto_reason(chosen, flat)


def test_the_env_config_names_the_physics_auto_chose():
    """config.json is written from env.config: it says which physics ran."""
    env = quadteam.make_env("straight")  # auto, on this suite's CPU
    assert env.backend == "mujoco" and env.config.backend == "mujoco"
    assert env.config.flat and not quadteam.make_env("terrain").config.flat
    # A run (auto) and its resume (config.json: the choice) share one environment.
    auto_cfg = quadteam.load_scenario("straight", episode_length=7)
    resolved = dataclasses.replace(auto_cfg, backend="mujoco")
    from quadteam.env import shared_env

    assert shared_env(auto_cfg) is shared_env(resolved)


def test_an_mjx_model_is_refused_by_name_on_mujoco_c(rough_c):
    with pytest.raises(ValueError, match="backend='mjx'"):
        rough_c.env.model_at(jp.int32(0), jp.int32(0))


def test_a_wrong_action_shape_is_named(rough_c):
    state = rough_c.reset_one(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"action has shape \(4, 1\); expected \(4, 12\)"):
        rough_c.env.step(state, jp.zeros((4, 1)))


def test_unbatched_and_batched_steps_agree(rough_c):
    """Without vmap the callback gets no batch axis; the physics is the same."""
    keys = jax.random.split(jax.random.PRNGKey(4), 2)
    batch = rough_c.reset(keys, jp.arange(2))
    action = jp.asarray(np.broadcast_to(_gait(0), (2, 4, 12)), jp.float32)
    stepped = rough_c.step(batch, action)
    one = rough_c.step_one(jax.tree.map(lambda x: x[1], batch), action[1])
    np.testing.assert_allclose(one.data.qpos, stepped.data.qpos[1], atol=1e-6)
    np.testing.assert_allclose(one.obs, stepped.obs[1], atol=1e-5)


def test_mujoco_c_instability_is_a_nan_event(rough_c):
    """MuJoCo C resets unstable data itself (a bad-qacc warning), which would
    look like a teleport: the backend reports it as non-finite instead."""
    batch = rough_c.reset(jax.random.split(jax.random.PRNGKey(1), 3), jp.arange(3))
    qvel = batch.data.qvel.at[2, :].set(1e12)  # no solver survives this
    state = rough_c.step(batch.replace(data=batch.data.replace(qvel=qvel)), jp.zeros((3, 4, 12)))
    np.testing.assert_array_equal(state.metrics["event/nan"], [0.0, 0.0, 1.0])
    assert bool(jp.all(jp.isfinite(state.obs))) and bool(jp.all(jp.isfinite(state.data.qpos)))
    # A second instability on the same thread's scratch data is seen too
    # (MuJoCo's reset leaves the warning's count at 1, not one more).
    qvel = state.data.qvel.at[2, :].set(1e12)
    again = rough_c.step(state.replace(data=state.data.replace(qvel=qvel)), jp.zeros((3, 4, 12)))
    np.testing.assert_array_equal(again.metrics["event/nan"], [0.0, 0.0, 1.0])


def test_mujoco_c_uses_every_core_and_counts_its_time(rough_c):
    p = rough_c.env.physics
    assert p.threads == physics.cpu_threads()
    before = dict(p.timing)
    batch = rough_c.reset(jax.random.split(jax.random.PRNGKey(2), 5), jp.zeros(5, jp.int32))
    rough_c.step(batch, jp.zeros((5, 4, 12)))
    assert p.timing["env_steps"] - before["env_steps"] == 5
    assert p.timing["seconds"] > before["seconds"]


def test_mujoco_c_holds_the_terrain_bank_once_and_steps_each_env_on_its_own_terrain():
    """MuJoCo C keeps one model per thread and loads each environment's
    heightfield from the bank: a batch mixing levels and variants steps
    exactly as a model made for each terrain alone would."""
    import copy

    import mujoco

    env = quadteam.make_env("terrain", zscale_max=0.1, backend="mujoco",
                            **{"terrain.variants": 6})  # fmt: skip
    p = env.physics
    assert len({id(m) for m in p._thread_models}) == p.threads  # not one per terrain
    assert p._bank.shape[:2] == (3, 6)
    n = 12
    level = np.arange(n) % 3
    variant = (np.arange(n) * 5) % 6
    keys = jax.random.split(jax.random.PRNGKey(3), n)
    state = jax.jit(jax.vmap(env.reset))(keys, jp.asarray(level, jp.int32))
    d = jax.device_get(state.data)
    fields = ("qpos", "qvel", "act", "ctrl", "qacc_warmstart")
    qpos, qvel, act, ctrl, warm = (np.asarray(getattr(d, k), np.float64) for k in fields)
    got = p._host_step(qpos, qvel, act, ctrl, warm, np.asarray(d.time), level, variant)[0]
    for i in range(n):
        m = copy.deepcopy(env.mj_model)
        m.hfield_data[:] = env._hfield_data[level[i], variant[i]]
        data = mujoco.MjData(m)
        data.qpos[:], data.qvel[:], data.ctrl[:] = qpos[i], qvel[i], ctrl[i]
        data.qacc_warmstart[:] = warm[i]
        mujoco.mj_step(m, data, p.n_substeps)
        np.testing.assert_allclose(got[i], data.qpos, atol=1e-6, err_msg=f"env {i}")
    # Terrains differ where it matters: the same start on two variants of level 2.
    assert np.abs(env._hfield_data[2, 0] - env._hfield_data[2, 1]).max() > 0.01
