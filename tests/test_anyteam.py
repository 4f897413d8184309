"""One policy for any team size: the local observation and the pooled layout.

A tiny run trains four robots (MuJoCo C, two iterations) with
``observation = "local"`` and ``layout = "pooled"``; the same policy file
then drives teams of three and six, evaluated and exported, with no shape
error.  What would tie a policy to one N is refused in one line.
"""

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jp
import numpy as np
import pytest

import quadteam
from quadteam import observations, scene, targets
from quadteam.env import mujoco_data_like
from quadteam.evaluate import EvalConfig, eval_env
from quadteam.networks import LAYOUT_REGISTRY, NetworkConfig, TeamNetworks
from quadteam.sweep import SweepConfig
from train import evaluate as evaluate_cli
from train import sweep as sweep_cli
from train import train as train_cli

ROOT = Path(__file__).resolve().parent.parent
PAPER_RUN = ROOT / "results" / "recipe-S0"
TINY = [
    "--config", "anyteam", "--num_envs", "4", "--unroll_length", "5", "--num_minibatches", "2",
    "--num_iterations", "2", "--hidden", "16,16", "--no-progress", "--final-eval", "0",
    "--std_anneal_to", "0", "--checkpoint_every", "2",
]  # fmt: skip


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("anyteam") / "run"
    train_cli.main([*TINY, "--run-dir", str(run_dir)])
    return run_dir


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6, 8])
def test_the_local_observation_has_one_size_for_every_team(n):
    env = quadteam.make_env("straight", backend="mujoco", num_agents=n, observation="local")
    assert env.observation_size == observations.LOCAL_SIZE == 72
    paper = quadteam.make_env("straight", backend="mujoco", num_agents=n)
    assert paper.observation_size == n * 46 + 12


def test_a_robot_sees_its_vertex_payload_and_neighbours_from_its_own_trunk():
    """At the start every robot stands on its vertex, facing the payload's
    heading: what it sees of the payload and its neighbours is the layout's
    geometry, seen from its own trunk."""
    env = quadteam.make_env("straight", backend="mujoco", num_agents=6, observation="local")
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    obs, s = np.asarray(state.obs), observations.LOCAL_SLICES
    vertices = env.config.scene.vertices  # [6, 2], counter-clockwise
    np.testing.assert_allclose(obs[:, s["vertex"]], 0.0, atol=1e-3)
    np.testing.assert_allclose(obs[:, s["payload_p"]][:, :2], -vertices, atol=1e-3)
    np.testing.assert_allclose(obs[:, s["prev_p"]], np.roll(vertices, 1, 0) - vertices, atol=1e-3)
    np.testing.assert_allclose(obs[:, s["next_p"]], np.roll(vertices, -1, 0) - vertices, atol=1e-3)
    np.testing.assert_allclose(obs[:, s["payload_theta"]], 0.0, atol=1e-2)
    # The robot's own block is the paper's, row for row.
    paper = quadteam.make_env("straight", backend="mujoco", num_agents=6)
    own = np.asarray(jax.jit(paper.reset)(jax.random.PRNGKey(0)).obs)[:, :46]
    np.testing.assert_allclose(obs[:, :46], own, atol=1e-6)


def test_local_rows_turn_with_the_robot():
    """A robot turned by 90 deg sees the payload 90 deg round in its frame."""
    env = quadteam.make_env("straight", backend="mujoco", observation="local")
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))

    @jax.jit  # one program, not a few hundred small ones
    def inputs(state):
        kin = env._read(state.data, state.info, fresh=True)
        tgt = env.readout.targets(kin, state.info)
        return kin, tgt, observations.blocks(kin, state.info["command"], tgt, env._standing)[0]

    kin, tgt, blocks = inputs(state)
    turned = kin._replace(agent_euler=kin.agent_euler.at[0, 2].add(np.pi / 2))
    rows = observations.local_rows(blocks, turned, tgt)
    s = observations.LOCAL_SLICES
    before = np.asarray(state.obs[0, s["payload_p"]][:2])
    np.testing.assert_allclose(rows[0, s["payload_p"]][:2], [before[1], -before[0]], atol=1e-5)
    wrapped = float(targets.wrap_angle(jp.asarray(-np.pi / 2)))
    assert float(rows[0, s["payload_theta"]][2]) == pytest.approx(wrapped, abs=1e-4)
    # NumPy and JAX give the same rows (the deployed team computes them with NumPy).
    as_np = type(kin)(*(np.asarray(x) for x in turned))
    np.testing.assert_allclose(
        observations.local_rows(
            np.asarray(blocks), as_np, {k: np.asarray(v) for k, v in tgt.items()}
        ),  # fmt: skip
        rows,
        atol=1e-5,
    )


def test_local_sensor_noise_perturbs_each_row_by_its_own_draw():
    env = quadteam.make_env("straight", backend="mujoco", observation="local",
                            **{"obs_noise.payload": 0.05, "obs_noise.base_vel": 0.1})  # fmt: skip
    clean = quadteam.make_env("straight", backend="mujoco", observation="local")
    key = jax.random.PRNGKey(2)
    delta = np.asarray(jax.jit(env.reset)(key).obs - jax.jit(clean.reset)(key).obs)
    scale = observations.local_noise_scales(env.config.obs_noise)
    assert np.all(np.abs(delta) <= scale + 1e-6) and np.abs(delta).max() > 0.01
    s = observations.LOCAL_SLICES
    np.testing.assert_allclose(scale[s["payload_p"]], 0.05)
    np.testing.assert_allclose(scale[s["next_v"]], 0.1)
    np.testing.assert_allclose(scale[s["next_yaw"]], 0.0)  # base_euler is 0 here
    assert not np.allclose(delta[0], delta[1])  # each robot its own sensors


def test_the_pooled_layout_is_one_parameter_set_for_every_team():
    cfg = NetworkConfig(hidden=(16, 16))
    nets = {n: TeamNetworks("pooled", n, 72, 12, cfg) for n in (3, 4, 6)}
    params = nets[4].init(jax.random.PRNGKey(0))
    for n in (3, 6):
        other = jax.eval_shape(nets[n].init, jax.random.PRNGKey(0))
        assert jax.tree.map(lambda x: x.shape, other) == jax.tree.map(lambda x: x.shape, params)
        assert nets[n].stats_shape == (72,)
    assert LAYOUT_REGISTRY["pooled"].any_team and not LAYOUT_REGISTRY["shared"].any_team
    # The critic sees the team as a set: permuting the robots permutes the values.
    obs = jax.random.normal(jax.random.PRNGKey(1), (5, 6, 72))
    perm = np.array([3, 0, 5, 1, 2, 4])
    values = nets[6].value(params, obs)
    np.testing.assert_allclose(nets[6].value(params, obs[:, perm]), values[:, perm], rtol=1e-5,
                               atol=1e-6)  # fmt: skip
    # ... and it does read the team: another robot's observation changes my value.
    changed = obs.at[:, 5].add(1.0)
    assert not np.allclose(nets[6].value(params, changed)[:, 0], values[:, 0])
    mean, _ = nets[6].policy(params, obs)
    np.testing.assert_allclose(nets[6].policy(params, obs[:, perm])[0], mean[:, perm], atol=1e-6)


def test_a_policy_trained_with_four_robots_carries_with_three_and_six(run, capsys):
    """A sweep over team sizes under a smaller payload, each team carrying
    2 kg a robot (the paper's 8 kg for four): one policy file."""
    config = json.loads((run / "config.json").read_text())
    assert config["scenario"]["observation"] == "local" and config["train"]["layout"] == "pooled"
    with np.load(run / "policy.npz") as f:
        assert f["normalizer/mean"].shape == (72,)
    rows = sweep_cli.main([str(run), "--num-agents", "3", "6", "--mass-per-robot", "2",
                           "--payload-size", "3", "3", "--episodes", "1",
                           "--out", str(run / "teams")])  # fmt: skip
    assert [(r["num_agents"], r["payload_mass"]) for r in rows] == [(3, 6.0), (6, 12.0)]
    assert "[2/2] 6 robots, 12 kg" in capsys.readouterr().out
    six = json.loads((run / "teams" / "eval" / rows[1]["trajectory"]).with_suffix(".json")
                     .read_text())  # fmt: skip
    assert six["num_agents"] == 6 and six["trained_num_agents"] == 4
    assert six["payload_size"] == [3.0, 3.0] and "_a6_P3x3_" in six["trajectory"]
    assert {"a team of 6, trained with 4",
            "a 3 x 3 m payload, trained with 4 x 4 m"} <= set(six["outside_training"])  # fmt: skip
    assert (run / "teams" / "eval" / rows[0]["trajectory"]).is_file()
    assert eval_env(run, EvalConfig(num_agents=3)).config.scene.payload_size == (4.0, 4.0, 0.2)


def test_a_sweep_over_team_sizes_is_checked_before_it_starts(run):
    with pytest.raises(ValueError, match="give num_agents for every cell"):
        SweepConfig(mass_per_robot=2.0)
    with pytest.raises(ValueError, match="give num_agents for every cell and no masses"):
        SweepConfig(masses=(8.0,), mass_per_robot=2.0, num_agents=(3,))
    assert SweepConfig().masses == (8.0,)
    with pytest.raises(ValueError, match="masses needs at least one value"):
        SweepConfig(masses=())
    with pytest.raises(ValueError, match="rollout.num_agents is the grid's to set"):
        SweepConfig(rollout=EvalConfig(num_agents=3))
    with pytest.raises(SystemExit, match="--mass-per-robot and --payload-mass each set"):
        sweep_cli.main([str(run), "--masses", "5", "--num-agents", "3", "--mass-per-robot", "2"])


def test_the_exported_team_reads_the_local_observation(run, tmp_path):
    import onnxruntime as ort

    from quadteam.play import World
    from train import export as export_cli

    team = export_cli.main([str(run), "--out", str(tmp_path)])
    assert team["observation"]["mode"] == "local" and team["observation"]["size"] == 72
    env = eval_env(run, EvalConfig(backend="mujoco"))
    state = jax.jit(env.reset)(jax.random.PRNGKey(4))
    world = World(tmp_path)
    data = mujoco_data_like(env, state)
    obs, _ = world.observe(data, 0, np.asarray(state.info["command"]), fresh=True)
    np.testing.assert_allclose(obs, state.obs, atol=1e-4)
    # Every robot's file is the one policy: the same action for the same view.
    acts = [
        ort.InferenceSession(str(tmp_path / f), providers=["CPUExecutionProvider"]).run(
            ["action"], {"obs": obs[2:3].astype(np.float32)})[0]
        for f in team["files"]
    ]  # fmt: skip
    assert len(acts) == 4 and acts[0].shape == (1, 12) and np.all(np.isfinite(acts[0]))
    for a in acts[1:]:
        np.testing.assert_array_equal(a, acts[0])


@pytest.mark.parametrize(
    "argv, message",
    [
        ([str(PAPER_RUN), "--num-agents", "6"],
         r"num_agents=6: .*recipe-S0 trained a team of 4 on the paper observation with the "
         r"decentralized layout, which fix its size"),
        ([str(PAPER_RUN), "--num-agents", "9"], r"num_agents=9 must lie in \[2, 8\]"),
        ([str(PAPER_RUN), "--payload-size", "0", "2"], r"payload_size=\(0.0, 2.0\) needs a posit"),
    ],
    ids=["paper policy at 6", "nine robots", "flat payload"],
)  # fmt: skip
def test_what_ties_a_policy_to_its_team_is_one_line(argv, message, tmp_path):
    with pytest.raises(SystemExit, match=f"error: {message}"):
        evaluate_cli.main([*argv, "--episodes", "1", "--no-video", "--out", str(tmp_path)])
    assert not any(tmp_path.iterdir())


def test_a_payload_too_small_for_the_team_is_one_line(run, tmp_path):
    message = r"error: scene.num_agents=8 on a 2.0 x 2.0 m payload .*puts robots 0.50 m apart"
    with pytest.raises(SystemExit, match=message):
        evaluate_cli.main([str(run), "--num-agents", "8", "--payload-size", "2", "2",
                           "--episodes", "1", "--no-video", "--out", str(tmp_path)])  # fmt: skip
    assert scene.MIN_ROBOT_SPACING == 0.8


def test_a_sweep_refuses_a_team_it_cannot_drive_before_its_first_cell(tmp_path):
    with pytest.raises(SystemExit, match="error: num_agents=6: .*fix its size"):
        sweep_cli.main([str(PAPER_RUN), "--num-agents", "4", "6", "--episodes", "1",
                        "--out", str(tmp_path)])  # fmt: skip
    assert not (tmp_path / "eval").exists() or not any((tmp_path / "eval").iterdir())


def test_a_policy_for_any_team_fine_tunes_at_another_size(run):
    """--init-from keeps the team's size fixed for every layout but the one
    whose policy does not count the robots."""
    from quadteam.ppo import runner
    from quadteam.ppo.train import make_train

    scenario, cfg = runner.load_config(run)
    warm = runner.WarmStart.of(run)
    six = quadteam.make_env(dataclasses.replace(
        scenario, scene=dataclasses.replace(scenario.scene, num_agents=6)))  # fmt: skip
    warm.check(six, cfg, make_train(six, cfg))  # no refusal: shapes and meaning fit
    paper = dataclasses.replace(scenario, observation="paper")
    paper_env = quadteam.make_env(paper)
    with pytest.raises(runner.WarmStartMismatch):
        warm.check(paper_env, cfg, make_train(paper_env, cfg))


def test_one_network_for_the_team_cannot_read_one_robots_view(tmp_path):
    with pytest.raises(SystemExit, match="layout=centralized reads one observation row for the "
                                         "whole team"):  # fmt: skip
        train_cli.main([*TINY, "--layout", "centralized", "--run-dir", str(tmp_path / "c")])
    assert not (tmp_path / "c" / "config.json").exists()
    from quadteam.brax_compat import SingleAgentView

    with pytest.raises(ValueError, match="brax's PPO reads observation row 0 for the team"):
        SingleAgentView(quadteam.make_env("straight", backend="mujoco", observation="local"))
