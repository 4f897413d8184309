"""Evaluations run in the run's own world, changed only where they say.

No rollout: the environment an evaluation builds is compared with the run's
recorded config.json.
"""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from quadteam.evaluate import EvalConfig, eval_env, outside_training
from quadteam.ppo import runner

ROOT = Path(__file__).resolve().parent.parent
TERRAIN_RUN = ROOT / "results" / "terrain-finetuned-long-resumed"


@pytest.fixture
def terrain_run(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(TERRAIN_RUN / "config.json", run / "config.json")
    return run


def test_the_world_comes_from_the_runs_config_not_the_scenario_file(terrain_run):
    tree = json.loads((terrain_run / "config.json").read_text())
    tree["scenario"]["termination"]["max_payload_tilt"] = 0.45  # not the scenario file's 0.6
    tree["scenario"]["terrain"]["frequency"] = 0.3
    (terrain_run / "config.json").write_text(json.dumps(tree))
    env = eval_env(terrain_run, EvalConfig(payload_mass=20.0, forward_speed=0.5))
    assert env.config.termination.max_payload_tilt == 0.45
    assert env.config.terrain.frequency == 0.3
    # ... and only what the evaluation names changes.
    assert env.config.scene.payload_mass == 20.0
    assert env.config.command.forward_speed == (0.5, 0.5)
    assert env.config.terrain.curriculum == "fixed"


def test_another_terrain_seed_draws_terrain_the_policy_never_saw(terrain_run):
    own = eval_env(terrain_run, EvalConfig())
    other = eval_env(terrain_run, EvalConfig(terrain_seed=7))
    assert own.config.terrain.seed == 0 and other.config.terrain.seed == 7
    top = own.config.terrain.num_levels - 1
    a = np.asarray(own.heights_at(np.int32(top), np.int32(0)))
    b = np.asarray(other.heights_at(np.int32(top), np.int32(0)))
    assert a.shape == b.shape and np.abs(a - b).max() > 0.05  # other hills, same zScale
    np.testing.assert_allclose(a.max() - a.min(), b.max() - b.min(), rtol=0.05)
    trained, _ = runner.load_config(terrain_run)
    summary = {"command": {"forward_speed": 0.75, "yaw_rate": 0.0}, "payload_mass": 8.0,
               "scenario": "terrain", "level": top, "zscale": 0.5, "terrain_seed": 7}  # fmt: skip
    assert outside_training(summary, trained) == ["terrain drawn from seed 7, trained on seed 0's"]
    with pytest.raises(ValueError, match="terrain_seed=-1"):
        EvalConfig(terrain_seed=-1)


def test_perturbations_are_the_evaluations_own_and_named_in_the_file(terrain_run):
    """Pushes and sensor noise: off unless the evaluation names them (even for
    a run trained with them), then in its world, its summary's name and the CLI."""
    from quadteam.config import REFERENCE_OBS_NOISE
    from quadteam.evaluate import _tag
    from train import evaluate as evaluate_cli

    tree = json.loads((terrain_run / "config.json").read_text())
    tree["scenario"]["push"] = {"payload_speed": 0.5, "robot_speed": 0.2, "every_s": 2.0}
    (terrain_run / "config.json").write_text(json.dumps(tree))
    plain = eval_env(terrain_run, EvalConfig())
    assert not plain.config.push.on and not plain.config.obs_noise.on
    ec = EvalConfig(push_speed=0.3, push_every_s=3.0, obs_noise_scale=2.0)
    env = eval_env(terrain_run, ec)
    assert (env.config.push.payload_speed, env.config.push.robot_speed) == (0.3, 0.0)
    assert env.config.obs_noise.joint_vel == pytest.approx(2 * REFERENCE_OBS_NOISE.joint_vel)
    summary = {"scenario": "terrain", "payload_mass": 8.0, "zscale": 0.5, "backend": "mujoco",
               "deterministic": True, "episodes": 16, "seed": 0, "joint_noise": 0.05,
               "command": {"forward_speed": 0.75, "yaw_rate": 0.0},
               "push_speed": 0.3, "push_every_s": 3.0, "obs_noise_scale": 2.0}  # fmt: skip
    assert "_p0.3e3_o2_" in _tag(summary)
    args = evaluate_cli.build_parser().parse_args(
        ["run", "--push-speed", "0.3", "--push-every", "2", "--obs-noise", "1"]
    )
    fields = evaluate_cli.rollout_fields(args)
    assert (fields["push_speed"], fields["push_every_s"], fields["obs_noise_scale"]) == (0.3, 2, 1)
    for bad, message in (({"push_speed": -1}, "push_speed"), ({"push_every_s": 0}, "push_every_s"),
                         ({"obs_noise_scale": -0.5}, "obs_noise_scale")):  # fmt: skip
        with pytest.raises(ValueError, match=message):
            EvalConfig(**bad)


def test_a_randomized_run_is_evaluated_in_the_nominal_world_unless_one_is_named(terrain_run):
    """A run trained over drawn worlds is judged in its scene's own world
    (8 kg, friction 0.7), or at the friction and payload offset an evaluation
    names: a fixed value, the same in every episode, in the summary's name."""
    from quadteam.evaluate import _tag
    from train import evaluate as evaluate_cli

    tree = json.loads((terrain_run / "config.json").read_text())
    tree["scenario"]["randomize"] = {"payload_mass_range": [5.0, 30.0],
                                     "ground_friction": [0.3, 1.3]}  # fmt: skip
    (terrain_run / "config.json").write_text(json.dumps(tree))
    trained, _ = runner.load_config(terrain_run)
    assert trained.randomize.active == ("payload_mass_range", "ground_friction")
    plain = eval_env(terrain_run, EvalConfig())
    assert plain.randomizer is None and not plain.config.randomize.on
    env = eval_env(terrain_run, EvalConfig(ground_friction=0.4, payload_com_offset=0.1))
    assert env.config.randomize.ground_friction == (0.4, 0.4)
    assert env.config.randomize.payload_com_offset == (0.1, 0.1)
    assert env.config.randomize.payload_mass_range == ()
    summary = {"scenario": "terrain", "payload_mass": 8.0, "zscale": 0.5, "backend": "mujoco",
               "deterministic": True, "episodes": 16, "seed": 0, "joint_noise": 0.05,
               "command": {"forward_speed": 0.75, "yaw_rate": 0.0},
               "ground_friction": 0.4, "payload_com_offset": 0.1}  # fmt: skip
    assert "_f0.4_c0.1_" in _tag(summary)
    assert "_f" not in _tag({**summary, "ground_friction": None, "payload_com_offset": 0.0})
    args = evaluate_cli.build_parser().parse_args(
        ["run", "--ground-friction", "1.2", "--payload-com-offset", "-0.2"]
    )
    fields = evaluate_cli.rollout_fields(args)
    assert (fields["ground_friction"], fields["payload_com_offset"]) == (1.2, -0.2)
    for bad in ({"ground_friction": 0.0}, {"ground_friction": 5.0}, {"payload_com_offset": 2.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            EvalConfig(**bad)


def test_a_run_with_another_payload_size_and_terrain_seed_is_evaluated_in_that_world(
    terrain_run,
):
    """Issue: an evaluation of a run trained with a non-default payload size and
    terrain seed builds exactly the run's world (scene and terrain), whatever
    the scenario file says."""
    tree = json.loads((terrain_run / "config.json").read_text())
    tree["scenario"]["scene"]["payload_size"] = [3.0, 2.0, 0.2]
    tree["scenario"]["terrain"]["seed"] = 5
    (terrain_run / "config.json").write_text(json.dumps(tree))
    trained, _ = runner.load_config(terrain_run)
    env = eval_env(terrain_run, EvalConfig())
    assert env.config.scene.payload_size == (3.0, 2.0, 0.2)
    assert env.config.terrain.seed == 5
    # Everything but what an evaluation sets itself is the run's own.
    own_fields = ("command", "terrain", "push", "obs_noise", "reset_joint_noise", "backend")
    mine = {k: v for k, v in vars(env.config).items() if k not in own_fields}
    theirs = {k: v for k, v in vars(trained).items() if k not in own_fields}
    assert mine == theirs and set(mine) >= {"scene", "targets", "weights", "termination"}
    assert env.config.terrain.zscale_max == trained.terrain.zscale_max
    payload = env.mj_model.geom("payload")
    np.testing.assert_allclose(2 * payload.size, [3.0, 2.0, 0.2])
    top = env.config.terrain.num_levels - 1
    own = eval_env(terrain_run, EvalConfig(terrain_seed=5))
    np.testing.assert_array_equal(
        np.asarray(env.heights_at(np.int32(top), np.int32(0))),
        np.asarray(own.heights_at(np.int32(top), np.int32(0))),
    )


def test_an_action_delay_is_the_runs_own_unless_the_evaluation_names_one(terrain_run):
    """A run's latency carries into its evaluation; --action-delay names
    another, recorded in the summary's name and flagged as outside training."""
    from quadteam.evaluate import _tag, outside_training
    from train import evaluate as evaluate_cli

    tree = json.loads((terrain_run / "config.json").read_text())
    tree["scenario"]["action_delay"] = 1
    (terrain_run / "config.json").write_text(json.dumps(tree))
    trained, _ = runner.load_config(terrain_run)
    assert eval_env(terrain_run, EvalConfig()).config.action_delay == 1
    assert eval_env(terrain_run, EvalConfig(action_delay=0)).config.action_delay == 0
    summary = {"scenario": "terrain", "payload_mass": 8.0, "zscale": 0.5, "backend": "mujoco",
               "deterministic": True, "episodes": 16, "seed": 0, "joint_noise": 0.05,
               "command": {"forward_speed": 0.75, "yaw_rate": 0.0}, "action_delay": 2,
               "terrain_seed": trained.terrain.seed, "level": 10}  # fmt: skip
    assert "_d2_" in _tag(summary) and "_d" not in _tag({**summary, "action_delay": 0})
    assert "action delay 2 control steps, trained with 1" in outside_training(summary, trained)
    args = evaluate_cli.build_parser().parse_args(["run", "--action-delay", "2"])
    assert evaluate_cli.rollout_fields(args)["action_delay"] == 2
    with pytest.raises(ValueError, match=r"action_delay=7 must lie in \[0, 3\]"):
        EvalConfig(action_delay=7)


def test_a_mass_inside_the_randomized_training_range_is_no_note():
    """A policy trained on payloads drawn from 5-30 kg saw 20 kg (the robust
    recipe's evaluation once said it never had); 40 kg it did not."""
    trained, _ = runner.load_config(ROOT / "results" / "recipe-robust-S0")
    assert trained.randomize.payload_mass_range == (5.0, 30.0)
    summary = {"command": {"forward_speed": 0.75, "yaw_rate": 0.0}, "payload_mass": 20.0,
               "scenario": trained.name, "level": 0, "zscale": 0.0}  # fmt: skip
    assert outside_training(summary, trained) == []
    assert outside_training({**summary, "payload_mass": 40.0}, trained) == [
        "payload 40 kg is outside the trained 5-30 kg"
    ]


def test_more_episodes_than_warps_contact_buffers_are_refused_before_any_rollout():
    """MuJoCo Warp sizes its contact buffers for a batch up front (the physics'
    max_batch); an evaluation of more episodes is one clear error, not an
    overflow inside the rollout."""
    from types import SimpleNamespace

    from quadteam import evaluate

    env = SimpleNamespace(
        physics=SimpleNamespace(max_batch=4), backend="mjx-warp",
        config=SimpleNamespace(episode_length=10),
    )  # fmt: skip
    with pytest.raises(ValueError, match="episodes=8 is more than the 4 environments"):
        evaluate._rollout(env, None, False, None, None, EvalConfig(episodes=8))
