"""The terrain height scan (``observation = "scan"``) and the warm start that
widens a blind policy to read it.

The scan is checked on MuJoCo C against a NumPy computation of its own (the
grid turned by each robot's yaw, read from the trunk's quaternion); the
widened policy against its source, action for action; what cannot read the
scan is refused in one line.
"""

import dataclasses
import json
import math
from pathlib import Path

import jax
import jax.numpy as jp
import numpy as np
import pytest

import quadteam
from quadteam import observations, rundir, terrain
from quadteam.config import ScenarioConfig, load_scenario
from quadteam.evaluate import EvalConfig, eval_scenario
from quadteam.normalizer import RunningStats, normalize
from quadteam.observations import ScanConfig
from quadteam.ppo import runner
from quadteam.ppo.train import TrainConfig, make_train

PAPER_RUN = Path(__file__).resolve().parent.parent / "results" / "recipe-S0"
K = 12
TINY = TrainConfig(num_envs=2, unroll_length=2, num_minibatches=1)


@pytest.fixture(scope="module")
def rough_scan():
    """The terrain scenario on MuJoCo C at zScale 0.1, reading the scan."""
    return quadteam.make_env("terrain", zscale_max=0.1, backend="mujoco", observation="scan")


def test_the_scan_is_the_paper_row_with_k_heights_appended_zero_on_flat_ground(flat_c):
    assert ScanConfig().size == K and ScanConfig().points().shape == (K, 2)
    assert observations.observation_size(4, "scan") == 196 + K
    env = quadteam.make_env("straight", backend="mujoco", observation="scan")
    assert env.observation_size == 196 + K
    key = jax.random.PRNGKey(3)
    state = jax.jit(env.reset)(key)
    paper = flat_c.reset_one(key)
    assert state.obs.shape == (4, 196 + K)
    np.testing.assert_array_equal(state.obs[:, :196], paper.obs)  # the paper's row, as it was
    np.testing.assert_array_equal(state.obs[:, 196:], 0.0)
    step = jax.jit(env.step)(state, jp.zeros((4, 12)))
    np.testing.assert_array_equal(step.obs[:, 196:], 0.0)
    assert np.abs(np.asarray(step.obs[:, :196])).max() > 0


def _yaw_quat(yaw):
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def test_on_terrain_the_scan_is_the_grid_turned_by_each_robots_yaw(rough_scan):
    """Each robot turned and moved: the scan is the terrain at the grid turned
    by its yaw about its trunk, minus the terrain beneath it (NumPy's own)."""
    env = rough_scan
    state = jax.jit(env.reset)(jax.random.PRNGKey(1), level=2)  # zScale 0.1
    idx = env.index
    yaws = np.array([0.4, 2.0, -1.2, 3.0])
    qpos = np.array(state.data.qpos)
    qpos[idx.root_qpos[:, :2]] += np.array([[0.3, -0.2], [-0.5, 0.1], [0.2, 0.6], [1.0, -0.7]])
    qpos[idx.root_qpos[:, 3:]] = np.stack([_yaw_quat(y) for y in yaws])
    data = state.data.replace(qpos=jp.asarray(qpos))

    @jax.jit
    def observe(data, info):
        return env.readout.observation(env._read(data, info, fresh=True), info)

    scan = np.asarray(observe(data, state.info))[:, -K:]
    heights = np.asarray(env.heights_at(state.info["level"], state.info["variant"]))
    assert np.ptp(heights) > 0.05  # rough ground, so zeros would not pass

    def ground(xy):
        return terrain.height_at(heights, np.asarray(xy), env.terrain_origin,
                                 env.config.scene.terrain_resolution)  # fmt: skip

    want = np.zeros((4, K))
    for a, yaw in enumerate(yaws):
        trunk = qpos[idx.root_qpos[a, :2]]
        c, s = math.cos(yaw), math.sin(yaw)
        for k, (x, y) in enumerate((x, y) for x in ScanConfig().x for y in ScanConfig().y):
            point = trunk + np.array([c * x - s * y, s * x + c * y])
            want[a, k] = np.clip(ground(point) - ground(trunk), -1.0, 1.0)
    np.testing.assert_allclose(scan, want, atol=1e-5)
    assert np.abs(want).max() > 0.01


def test_the_scan_is_clipped_and_computes_alike_in_numpy():
    kin = type("Kin", (), {})()
    kin.agent_pos = np.array([[0.0, 0.0, 0.5], [1.0, 0.0, 0.5]])
    kin.agent_euler = np.zeros((2, 3))
    kin.agent_terrain = np.zeros(2)
    points = ScanConfig(x=(-0.5, 0.5), y=(0.0,)).points()

    def steep(xy):
        return 3.0 * xy[..., 0]  # 3 m up per metre ahead

    out = observations.scan_rows(kin, steep, points)
    np.testing.assert_allclose(out, [[-1.0, 1.0], [1.0, 1.0]])  # 1.5 m and more: clipped
    as_jax = observations.scan_rows(
        type("Kin", (), {k: jp.asarray(v) for k, v in vars(kin).items()})(), steep, points
    )
    np.testing.assert_allclose(as_jax, out)


def test_the_scan_has_the_payloads_position_noise_a_draw_per_robot():
    noisy = quadteam.make_env("straight", backend="mujoco", observation="scan",
                              **{"obs_noise.payload": 0.05})  # fmt: skip
    obs = np.asarray(jax.jit(noisy.reset)(jax.random.PRNGKey(2)).obs)[:, -K:]
    assert observations.scan_noise_scale(noisy.config.obs_noise) == 0.05
    assert np.all(np.abs(obs) <= 0.05 + 1e-6) and np.abs(obs).max() > 0.01
    assert not np.allclose(obs[0], obs[1])


@pytest.mark.parametrize(
    "tree, message",
    [
        ({"scan": {"x": []}}, r"scan.x=\(\) needs 1-16 increasing offsets within \+-2.0 m"),
        ({"scan": {"y": [0.2, -0.2]}}, r"scan.y=\(0.2, -0.2\) needs 1-16 increasing"),
        ({"scan": {"x": [3.0]}}, r"scan.x=\(3.0,\) needs"),
        ({"observation": "paper", "scan": {"x": [0.0]}},
         r"scan=ScanConfig\(.*\) sets a grid that observation=paper does not read"),
    ],
)  # fmt: skip
def test_a_bad_grid_is_one_line(tree, message):
    from quadteam.config import from_dict

    base = {"observation": "scan", **tree}
    with pytest.raises(ValueError, match=message):
        from_dict(ScenarioConfig, base)


def test_a_grid_of_its_own_sets_the_size():
    cfg = load_scenario("straight", observation="scan", **{"scan.x": (0.0, 0.5), "scan.y": (0.1,)})
    assert cfg.scan.size == 2
    assert quadteam.make_env(cfg).observation_size == 198


# --- the warm start across the widening -----------------------------------


def _raw(tree):
    """A checkpoint's raw form of a tree: namedtuples as dicts, sequences as lists."""
    if hasattr(tree, "_fields"):
        return {f: _raw(getattr(tree, f)) for f in tree._fields}
    if isinstance(tree, dict):
        return {k: _raw(v) for k, v in tree.items()}
    if isinstance(tree, list | tuple):
        return [_raw(v) for v in tree]
    return np.asarray(tree)


def _source(layout: str):
    """A paper-observation policy of ``layout`` (random weights and statistics),
    as a WarmStart carrying its critic and Adam's moments."""
    cfg = dataclasses.replace(TINY, layout=layout, network=dataclasses.replace(
        TINY.network, hidden=(16, 16)))  # fmt: skip
    env = quadteam.make_env("straight", backend="mujoco")
    trainer = make_train(env, cfg)
    params = jax.jit(trainer.nets.init)(jax.random.PRNGKey(5))
    opt = trainer.init_opt(params)
    opt = jax.tree.map(lambda x: x + 0.5 if x.dtype == jp.float32 else x, opt)  # moments of its own
    rng = np.random.default_rng(0)
    shape = trainer.nets.stats_shape
    arrays = {"policy/" + jax.tree_util.keystr(p): np.asarray(v)
              for p, v in jax.tree_util.tree_leaves_with_path(params["policy"])}  # fmt: skip
    arrays.update({"normalizer/mean": rng.normal(size=shape).astype(np.float32),
                   "normalizer/var": rng.uniform(0.5, 2, size=shape).astype(np.float32),
                   "normalizer/count": np.float32(1e6), "iteration": np.int32(7)})  # fmt: skip
    critic = {"params": {"value": _raw(params["value"])}, "opt_state": _raw(opt)}
    config = {"scenario": dataclasses.asdict(env.config), "train": dataclasses.asdict(cfg)}
    warm = runner.WarmStart(PAPER_RUN / "policy.npz", arrays, "0" * 64, {}, config,
                            critic=critic, critic_from="its checkpoint")  # fmt: skip
    return warm, cfg, trainer, params


def _acts(nets, params, stats, obs):
    return nets.policy(params, normalize(stats, obs))[0], nets.value(params, normalize(stats, obs))


@pytest.mark.parametrize("layout", ["decentralized", "shared", "pooled"])
def test_a_widened_policy_acts_as_its_source_whatever_the_scan_reads(layout):
    warm, cfg, paper_trainer, params = _source(layout)
    env = quadteam.make_env("straight", backend="mujoco", observation="scan")
    trainer = make_train(env, cfg)
    widened = warm.for_env(env)
    assert widened.widened == K and "the scan's 12 inputs added with zero weights" in (
        widened.describe()
    )
    widened.check(env, cfg, trainer)  # the paper -> scan change is no mismatch now
    with pytest.raises(runner.WarmStartMismatch, match="does not fit this network"):
        warm.check(env, cfg, trainer)  # unwidened, it does not fit
    state = widened.apply(trainer.init(jax.random.PRNGKey(0)))
    np.testing.assert_array_equal(state.normalizer.mean[..., 196:], 0.0)
    # A plane: the scan's variance floor (its terrain seen nowhere but 0).
    np.testing.assert_allclose(
        state.normalizer.var[..., 196:], observations.SCAN_MIN_VAR, rtol=1e-6
    )
    assert float(state.normalizer.count) == 1e6
    obs = jax.random.normal(jax.random.PRNGKey(1), (3, 4, 196)) * 2
    scan = jax.random.uniform(jax.random.PRNGKey(2), (3, 4, K), minval=-1, maxval=1)
    src = RunningStats(*(jp.asarray(warm.arrays[f"normalizer/{k}"]) for k in
                         ("count", "mean", "var")))  # fmt: skip
    want_a, want_v = _acts(paper_trainer.nets, params, src, obs)
    got_a, got_v = _acts(trainer.nets, state.params, state.normalizer,
                         jp.concatenate([obs, scan], -1))  # fmt: skip
    np.testing.assert_allclose(got_a, want_a, atol=1e-6)
    np.testing.assert_allclose(got_v, want_v, atol=1e-5)  # the carried critic too
    assert np.abs(np.asarray(want_a)).max() > 1e-3
    # Adam's moments of the new rows start at 0; the others are the source's.
    mu = state.opt_state.inner_state[0].mu["policy"]["mlp"]["params"]["Dense_0"]["kernel"]
    mu = np.asarray(mu)  # rows: the observation, then (shared) the robot's one-hot
    np.testing.assert_array_equal(mu[..., 196 : 196 + K, :], 0.0)
    np.testing.assert_array_equal(np.delete(mu, np.s_[196 : 196 + K], axis=-2), 0.5)


def test_the_committed_blind_policy_widens_and_any_other_change_is_refused():
    warm = runner.WarmStart.of(PAPER_RUN)
    scenario, cfg = rundir.load_config(PAPER_RUN)
    cfg = dataclasses.replace(cfg, num_envs=2, unroll_length=2, num_minibatches=1)
    scan_env = quadteam.make_env(dataclasses.replace(scenario, observation="scan"))
    widened = warm.for_env(scan_env)
    assert widened.widened == K and widened.sha256 == warm.sha256  # the file's own hash
    widened.check(scan_env, cfg, make_train(scan_env, cfg))
    kernel = widened.arrays["policy/['mlp']['params']['Dense_0']['kernel']"]
    assert kernel.shape == (4, 196 + K, 128) and not np.any(kernel[:, 196:])
    # A local view is no paper row to widen, nor is a scan narrowed back.
    local = dataclasses.replace(warm, source_config={"scenario": {"observation": "local"}})
    assert local.for_env(scan_env) is local
    with pytest.raises(runner.WarmStartMismatch, match="other network widths, layout, team "
                                                       "size or observations"):  # fmt: skip
        local.check(scan_env, cfg, make_train(scan_env, cfg))
    # A scan policy of another grid of as many points reads other ground.
    grid = {"x": [-0.2, 0.1, 0.4, 0.7], "y": [-0.25, 0.0, 0.25]}
    other = dataclasses.replace(widened, widened=0, source_config={
        "scenario": {"observation": "scan", "scan": grid}})  # fmt: skip
    with pytest.raises(runner.WarmStartMismatch, match=r"its run has scan=\{'x': \[-0.2"):
        other.check(scan_env, cfg, make_train(scan_env, cfg))
    same = dataclasses.replace(other, source_config={"scenario": {
        "observation": "scan", "scan": dataclasses.asdict(ScanConfig())}})  # fmt: skip
    same.check(scan_env, cfg, make_train(scan_env, cfg))  # tuples and lists alike
    paper_env = quadteam.make_env(scenario)
    assert widened.for_env(paper_env) is widened
    with pytest.raises(runner.WarmStartMismatch, match="does not fit this network"):
        widened.check(paper_env, cfg, make_train(paper_env, cfg))


def test_a_blind_policy_does_not_load_into_a_scan_network_and_evaluate_keeps_the_runs_view(
    tmp_path,
):
    scenario, cfg = rundir.load_config(PAPER_RUN)
    scan_env = quadteam.make_env(dataclasses.replace(scenario, observation="scan"))
    nets = make_train(scan_env, dataclasses.replace(cfg, num_envs=2, unroll_length=2,
                                                    num_minibatches=1)).nets  # fmt: skip
    template = jax.eval_shape(nets.init, jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"does not fit this network: policy/\['mlp'\]"):
        rundir.load_policy(PAPER_RUN, template)
    # evaluate runs a policy on its run's own observation, in any world.
    assert eval_scenario(PAPER_RUN, EvalConfig(scenario="terrain")).observation == "paper"
    run = tmp_path / "scan-run"
    run.mkdir()
    trained = load_scenario("straight", observation="scan", **{"scan.x": (0.0, 0.4)})
    rundir.save_config(run, trained, cfg)
    other = eval_scenario(run, EvalConfig(scenario="terrain"))
    assert other.observation == "scan" and other.scan.x == (0.0, 0.4)
    assert json.loads((run / "config.json").read_text())["scenario"]["scan"]["x"] == [0.0, 0.4]


def test_one_network_for_the_team_cannot_read_robot_zeros_scan_alone():
    with pytest.raises(ValueError, match="layout=centralized reads one observation row for the "
                                         "whole team, and under observation=scan"):  # fmt: skip
        runner.check_layout_reads("scan", "centralized")
    runner.check_layout_reads("scan", "decentralized")
    from quadteam.brax_compat import SingleAgentView

    with pytest.raises(ValueError, match="it needs the paper observation, not scan"):
        SingleAgentView(quadteam.make_env("straight", backend="mujoco", observation="scan"))


def test_a_scan_team_exports_and_plays_its_scan(rough_scan, tmp_path):
    """The committed blind policy widened (as a warm start makes it) and
    exported on rough ground: team.json places the scan at the row's end,
    play's NumPy world reads it as the environment does, and the ONNX robot
    acts on a scan row as the blind policy on its paper row."""
    import onnxruntime as ort

    from quadteam.env import mujoco_data_like
    from quadteam.play import World, _load
    from train import export as export_cli

    run = tmp_path / "run"
    run.mkdir()
    _, cfg = rundir.load_config(PAPER_RUN)
    rundir.save_config(run, rough_scan.config, cfg)
    widened = runner.WarmStart.of(PAPER_RUN).for_env(rough_scan)
    np.savez(run / "policy.npz", **widened.arrays)
    team = export_cli.main([str(run), "--out", str(tmp_path / "onnx")])
    scan = team["observation"]["blocks"][-1]
    assert (scan["name"], scan["offset"], scan["size"], scan["unit"]) == ("scan", 196, K, "m")
    assert team["observation"]["size"] == 196 + K and len(team["observation"]["scan_points"]) == K
    _load(tmp_path / "onnx", None)  # play's team and world agree on the size
    world = World(tmp_path / "onnx")
    assert world.scan == ScanConfig()
    top = rough_scan.config.terrain.num_levels - 1  # the exported world's terrain
    state = jax.jit(rough_scan.reset)(jax.random.PRNGKey(4), level=top)
    obs, _ = world.observe(mujoco_data_like(rough_scan, state), int(state.info["variant"]),
                           np.asarray(state.info["command"]), fresh=True)  # fmt: skip
    np.testing.assert_allclose(obs, state.obs, atol=2e-5)
    assert np.abs(obs[:, -K:]).max() > 0.01  # rough ground under the scan
    robot = ort.InferenceSession(str(tmp_path / "onnx" / "robot_1.onnx"),
                                 providers=["CPUExecutionProvider"])  # fmt: skip
    blind = export_cli.main([str(PAPER_RUN), "--out", str(tmp_path / "blind")])
    paper = ort.InferenceSession(str(tmp_path / "blind" / blind["files"][1]),
                                 providers=["CPUExecutionProvider"])  # fmt: skip
    row = obs[1:2].astype(np.float32)
    blind_action = paper.run(["action"], {"obs": row[:, :196]})[0]
    np.testing.assert_allclose(robot.run(["action"], {"obs": row})[0], blind_action, atol=1e-6)


@pytest.mark.slow
def test_mjx_reads_the_same_scan(rough_scan, rough_mjx):
    """The scan is JAX of the readings: read from MJX's physics (the suite's
    compiled terrain team, its reset as test_physics calls it, so nothing new
    is compiled for MJX) it is MuJoCo C's scan of the same starts."""
    keys, levels = jax.random.split(jax.random.PRNGKey(0), 3), jp.arange(3)
    got = rough_mjx.reset(keys, levels)
    want = jax.jit(jax.vmap(rough_scan.reset))(keys, levels)
    np.testing.assert_allclose(got.obs, want.obs[..., :-K], atol=1e-5)  # the paper part
    points = rough_scan.config.scan.points()
    env = rough_mjx.env
    for i in range(3):
        one = jax.tree.map(lambda x, i=i: x[i], got)
        kin = env._read(one.data, one.info)
        scan = observations.scan_rows(kin, lambda xy, o=one: env.terrain_under(o.info, xy), points)
        np.testing.assert_allclose(scan, want.obs[i, :, -K:], atol=1e-5)
    assert np.abs(np.asarray(want.obs[2, :, -K:])).max() > 0.01  # level 2 is no plane


def test_the_scans_statistics_for_a_widened_start_are_its_spread_over_the_terrain():
    """On a plane tilted by g along x, the rise at grid point d seen at a uniform
    yaw is g (cos(yaw) d_x - sin(yaw) d_y): variance g^2 |d|^2 / 2.  A level
    plane gives the floor."""
    res, g = 0.1, 0.2
    x = np.arange(80) * res
    tilted = np.broadcast_to(g * x, (60, 80))[None].astype(np.float32)  # [V=1, nrow, ncol]
    points = ScanConfig().points()
    var = observations.scan_variance(tilted, (0.0, 0.0), res, points, samples=20000)
    want = g**2 * (points**2).sum(-1) / 2
    np.testing.assert_allclose(var, np.maximum(want, observations.SCAN_MIN_VAR), rtol=0.05)
    level = observations.scan_variance(np.zeros_like(tilted), (0.0, 0.0), res, points)
    np.testing.assert_allclose(level, observations.SCAN_MIN_VAR, rtol=1e-6)
