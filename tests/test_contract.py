"""The environment contract the trainer relies on, checked against both envs."""

import jax
import jax.numpy as jp
import numpy as np
import pytest
from toy_env import PointTeam

import quadteam
from quadteam import contract, physics
from quadteam.env import EVENTS, METRIC_AGGREGATION, METRIC_NAMES


def test_team_env_and_the_toy_team_keep_the_trainers_contract():
    env = quadteam.make_env("straight", backend="mujoco")
    toy = PointTeam()
    for e in (env, toy):
        assert isinstance(e, contract.TrainableEnv), type(e)
        assert set(e.metric_aggregation.values()) <= set(contract.AGGREGATIONS)
    assert env.episode_length == 400 and env.num_levels == 1 and env.curriculum is not None
    assert set(env.metric_aggregation) == set(METRIC_NAMES)
    assert {METRIC_AGGREGATION[f"event/{n}"] for n in EVENTS} == {"sum"}
    # The progress the adaptive curriculum reads is logged, not dropped by its name.
    assert METRIC_AGGREGATION["episode/distance"] == "done_mean"
    assert METRIC_AGGREGATION["terrain/level"] == "mean"
    assert isinstance(env.physics, contract.Physics)
    mjx_physics = physics.make_physics("mjx", env.mj_model, None, 4)
    assert isinstance(mjx_physics, contract.Physics) and mjx_physics.name == "mjx"


def test_metrics_are_aggregated_as_declared_and_an_undeclared_one_is_refused():
    done = jp.array([[0.0, 1.0], [1.0, 0.0]])  # [T, B]: two episodes ended
    metrics = {"reward/a": jp.array([[1.0, 2.0], [3.0, 4.0]]),
               "event/fall": jp.array([[0.0, 1.0], [0.0, 0.0]]),
               "episode/distance": jp.array([[9.0, 4.0], [2.0, 9.0]])}  # fmt: skip
    how = {"reward/a": "mean", "event/fall": "sum", "episode/distance": "done_mean"}
    out = jax.jit(lambda m, d: contract.aggregate(m, d, how))(metrics, done)
    np.testing.assert_allclose([out["reward/a"], out["event/fall"], out["episode/distance"]],
                               [2.5, 1.0, 3.0])  # fmt: skip
    with pytest.raises(ValueError, match=r"undeclared \['event/extra'\]"):
        contract.aggregate({**metrics, "event/extra": done}, done, how)
    with pytest.raises(ValueError, match=r"declared but not reported \['episode/distance'\]"):
        contract.aggregate({k: v for k, v in metrics.items() if k != "episode/distance"}, done, how)
    with pytest.raises(ValueError, match="unknown aggregation 'median'"):
        contract.aggregate(metrics, done, {**how, "reward/a": "median"})
