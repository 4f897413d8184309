"""ONNX export: the exported robots act as the JAX policy does.

On 1000 observations a robot recorded from a rollout of a committed
headline policy, each robot's ONNX file (run by onnxruntime) gives the JAX
policy's mean action within 1e-5, and its joint targets are the PD's; and
the exported world, read by :mod:`quadteam.play` with NumPy alone, computes
the same 1000 observations from the same physics states.
"""

from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jp
import numpy as np
import pytest

from quadteam.evaluate import EvalConfig, eval_env
from quadteam.export import export
from quadteam.networks import make_networks
from quadteam.normalizer import preprocessor
from quadteam.ppo import runner
from train import export as export_cli

RUN = Path(__file__).resolve().parent.parent / "results" / "recipe-S0"  # RESULTS.md row 0


@pytest.fixture(scope="module")
def recorded():
    """1000 observations per robot (50 environments x 20 steps of the mean policy),
    the JAX policy's mean actions for them and the physics states they were read from."""
    _, train_cfg = runner.load_config(RUN)
    env = eval_env(RUN, EvalConfig(backend="mujoco"))
    nets = make_networks(env, train_cfg)
    params, stats = runner.load_policy(RUN, nets.init(jax.random.PRNGKey(0)))
    prep = preprocessor(jax.tree.map(jp.asarray, stats), train_cfg.normalize_observations)
    mean_action = jax.jit(lambda obs: nets.policy(params, prep(obs))[0])
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), 50))
    step = jax.jit(jax.vmap(env.step))
    obs, physics = [], []
    for _ in range(20):
        obs.append(np.asarray(state.obs))
        fields = ("qpos", "qvel", "sensordata")
        physics.append({k: np.asarray(getattr(state.data, k)) for k in fields})
        state = step(state, mean_action(state.obs))
    obs = np.concatenate(obs)  # [1000, A, 196]
    return obs, np.asarray(mean_action(jp.asarray(obs))), env, physics


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("onnx")
    return export_cli.main([str(RUN), "--out", str(out)]), out


def test_onnx_robots_equal_the_jax_policy(recorded, exported):
    import onnxruntime as ort

    obs, want, env, _ = recorded
    team, tmp_path = exported
    assert team["files"] == [f"robot_{i}.onnx" for i in range(4)]
    for i, name in enumerate(team["files"]):
        assert (tmp_path / name).stat().st_size <= 2e6  # <= 2 MB a robot
        session = ort.InferenceSession(str(tmp_path / name), providers=["CPUExecutionProvider"])
        action, target = session.run(None, {"obs": obs[:, i].astype(np.float32)})
        assert action.shape == (1000, 12)
        assert np.abs(action - want[:, i]).max() <= 1e-5, np.abs(action - want[:, i]).max()
        standing = np.asarray(env._standing)[i] if np.ndim(env._standing) > 1 else env._standing
        np.testing.assert_allclose(
            target, np.asarray(standing) + env.config.action_scale * action, atol=1e-6
        )
    assert team["observation"]["size"] == 196 and len(team["action"]["joints"]) == 12
    assert team["control_dt_s"] == pytest.approx(0.01)


def test_the_exported_world_observes_as_the_environment_does(recorded, exported):
    """quadteam.play's world (MuJoCo C rebuilt from world.json; readings,
    targets and observation on NumPy arrays) reads the recorded physics
    states as the JAX environment did: every one of the 1000 x 4 x 196 numbers."""
    from quadteam.play import World

    obs, _, env, physics = recorded
    world = World(exported[1])
    assert world.model.nq == env.mj_model.nq and world.flat == env.flat
    command = np.array([env.config.command.forward_speed[0], 0.0, env.config.command.yaw_rate[0]])
    got = []
    for t, p in enumerate(physics):
        for e in range(p["qpos"].shape[0]):
            d = SimpleNamespace(**{k: v[e].astype(np.float64) for k, v in p.items()})
            got.append(world.observe(d, 0, command, fresh=t == 0)[0])
    got = np.stack(got)
    assert isinstance(got, np.ndarray) and got.shape == obs.shape
    # The environment computes in float32, play in float64.
    np.testing.assert_allclose(got, obs, rtol=1e-5, atol=2e-5)


def test_export_refuses_what_is_no_run(tmp_path):
    with pytest.raises(SystemExit, match="not a run directory"):
        export_cli.main([str(tmp_path)])
    (tmp_path / "config.json").write_text((RUN / "config.json").read_text())
    (tmp_path / "policy.npz").write_bytes(b"")
    with pytest.raises(ValueError, match="not a readable policy file"):
        export(tmp_path)
    # A config.json without its train table (the fault sweep's
    # export_config_wrongfields was a KeyError traceback): one line naming it.
    (tmp_path / "config.json").write_text('{"scenario": {}}')
    with pytest.raises(SystemExit, match="config.json is not a usable run config"):
        export_cli.main([str(tmp_path)])
