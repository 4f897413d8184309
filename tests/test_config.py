"""Scenario configuration: loading, overrides, and clear errors."""

import pytest

import quadteam
from quadteam.config import load_scenario, scenario_names


def test_the_three_scenarios_exist():
    assert {"straight", "curve", "terrain", "joystick"} <= set(scenario_names())
    assert load_scenario("curve").command.yaw_rate == (-0.2, -0.2)
    assert load_scenario("terrain").terrain.num_levels == 11  # zScale 0 .. 0.5


def test_overrides_by_name_and_by_path():
    cfg = load_scenario("straight", payload_mass=20.0, **{"command.forward_speed": (1.0, 1.0)})
    assert cfg.scene.payload_mass == 20.0
    assert cfg.command.forward_speed == (1.0, 1.0)
    assert load_scenario("straight", scene__num_agents=3).scene.num_agents == 3


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"payload_mass": -1.0}, "scene.payload_mass"),
        ({"num_agents": 0}, "scene.num_agents"),
        ({"episode_length": 0}, "episode_length"),
        ({"forward_speed": (1.0, 0.5)}, "command.forward_speed"),
        ({"zscale_max": 2.0}, "terrain.zscale_max"),
        ({"h_min": 0.6}, "h_min"),
        ({"min_trunk_height": -0.1}, "termination.min_trunk_height"),
        ({"no_such_field": 1}, "no_such_field"),
        ({"yaw_rate": 0.1}, "ambiguous"),  # a weight and a command share the name
    ],
)
def test_bad_configuration_fails_at_construction_naming_the_field(overrides, message):
    with pytest.raises(ValueError, match=message):
        quadteam.make_env("straight", **overrides)


def test_unknown_scenario_is_named():
    with pytest.raises(ValueError, match="scenario='hover' is unknown"):
        quadteam.make_env("hover")


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"episode_length": 1.5}, "episode_length=1.5 must be an integer"),
        ({"episode_length": True}, "episode_length=True must be an integer"),
        ({"history_length": 2.5}, "targets.history_length=2.5 must be an integer"),
        ({"variants": 1.5}, "terrain.variants=1.5 must be an integer"),
        ({"payload_mass": True}, "scene.payload_mass=True must be a finite number"),
        ({"payload_mass": float("inf")}, "scene.payload_mass=inf must be a finite number"),
        ({"forward_speed": (0.5, "fast")}, r"command.forward_speed=\(0.5, 'fast'\) must be"),
        ({"forward_speed": (0.5, 0.6, 0.7)}, "command.forward_speed="),
    ],
)
def test_mistyped_values_are_refused_naming_the_field(overrides, message):
    with pytest.raises(ValueError, match=message):
        load_scenario("terrain", **overrides)


def test_ints_still_do_for_floats():
    cfg = load_scenario("straight", payload_mass=10, forward_speed=(1, 1))
    assert cfg.scene.payload_mass == 10 and cfg.command.forward_speed == (1.0, 1.0)


def test_every_shipped_training_config_builds_its_scenario_and_trainer():
    """train/configs/*.toml: each is read as the CLI reads it, and its scenario
    (with its [env] values) and [train] table make valid configs."""
    from quadteam.train_config import TrainConfig
    from train import train as train_cli

    names = sorted(p.stem for p in train_cli.CONFIG_DIR.glob("*.toml"))
    assert {"cpu", "quick", "gpu", "curve", "terrain", "joystick"} <= set(names)
    for name in names:
        tree = train_cli._read_config(name)
        scenario = load_scenario(tree.get("scenario", "straight"), **tree.get("env", {}))
        train = {k: v for k, v in tree.get("train", {}).items() if k != "policy"}
        TrainConfig(**train)
        if name == "joystick":
            assert scenario.command.resample_s == 2.0 and scenario.command.yaw_rate == (-0.3, 0.3)
