"""Every config field refuses a bad value with a message that names it.

Table-driven over every field of the scenario and trainer configs: a value
of the wrong type, a non-finite number, and (from :data:`OUT_OF_RANGE`) one
outside the field's range.  A new field must be given a row here or be
listed in :data:`NO_RANGE` (the test over the field list fails otherwise),
so no field joins the configs unchecked.
"""

import dataclasses
import math
import typing

import pytest

from quadteam.config import ScenarioConfig, load_scenario
from quadteam.networks import NetworkConfig
from quadteam.train_config import TrainConfig

# One out-of-range value per field (dotted scenario paths; trainer names).
OUT_OF_RANGE = {
    "episode_length": 0,
    "action_scale": 0.0,
    "backend": "gpu",
    "reward_aggregation": "sum",
    "observation": "global",
    "observation_frame": "payload",
    "reset_joint_noise": 0.6,
    "action_delay": 4,
    "scene.num_agents": 0,
    "scene.payload_mass": 0.0,
    "scene.payload_size": (4.0, 0.0, 0.2),
    "scene.vertex_inset": 0.0,
    "scene.friction": 0.0,
    "scene.restitution_payload": 1.0,
    "scene.restitution_terrain": 0.0,
    "scene.contact_frequency": 0.0,
    "scene.timestep": 0.0,
    "scene.control_dt": 0.003,
    "scene.solver_iterations": 0,
    "scene.ls_iterations": 0,
    "scene.terrain_size": (0.0, 12.0),
    "scene.terrain_resolution": 0.0,
    "scene.terrain_max_height": 0.0,
    "command.forward_speed": (1.0, 0.5),
    "command.lateral_speed": (0.2, -0.2),
    "command.yaw_rate": (0.1, -0.1),
    "command.resample_s": -1.0,
    "push.payload_speed": -0.3,
    "push.robot_speed": 2.5,
    "push.every_s": 0.0,
    "obs_noise.joint_pos": -0.01,
    "obs_noise.joint_vel": 11.0,
    "obs_noise.base_euler": -1.0,
    "obs_noise.base_angvel": -0.2,
    "obs_noise.base_vel": -0.1,
    "obs_noise.payload": 20.0,
    "randomize.payload_mass_range": (30.0, 5.0),  # low > high
    "randomize.payload_com_offset": (-2.0, 0.0),
    "randomize.ground_friction": (-0.4, 1.0),  # negative
    "randomize.payload_friction": (0.0, 1.0),
    "randomize.link_mass_scale": (0.9,),  # not a pair
    "randomize.stiffness_scale": (0.8, 5.0),
    "randomize.damping_scale": (-1.0, 1.0),
    "randomize.torque_scale": (1.2, 0.8),
    "targets.h0": 0.6,
    "targets.k_h": -0.1,
    "targets.h_min": 0.6,
    "targets.h_max": 0.3,
    "targets.history_length": 0,
    "terrain.zscale_step": 0.0,
    "terrain.zscale_max": -0.05,
    "terrain.frequency": 0.0,
    "terrain.octaves": 0,
    "terrain.lacunarity": 1.0,
    "terrain.gain": 1.0,
    "terrain.variants": 0,
    "terrain.seed": -1,
    "terrain.initial_level": -1,
    "terrain.curriculum": "random",
    "terrain.promote_fraction": 0.0,
    "terrain.demote_fraction": 0.9,
    "scan.x": (0.3, 0.0),  # not increasing
    "scan.y": (-3.0, 0.0),  # beyond the scan's reach (2 m)
    "termination.min_trunk_height": 0.0,
    "termination.max_trunk_tilt": 4.0,
    "termination.max_payload_drop": -0.1,
    "termination.max_payload_tilt": 0.0,
    **{f"sharpness.{f.name}": -1.0 for f in dataclasses.fields(ScenarioConfig().sharpness)},
    # trainer
    "layout": "ring",
    "num_envs": 0,
    "unroll_length": 0,
    "num_minibatches": 3,  # does not divide 4096 x 25
    "num_epochs": 0,
    "num_iterations": 0,
    "discount": 1.5,
    "gae_lambda": -0.1,
    "learning_rate": 0.0,
    "learning_rate_schedule": "cosine",
    "desired_kl": 0.0,
    "clip_epsilon": 1.0,
    "vf_coefficient": -1.0,
    "entropy_cost": -0.1,
    "max_grad_norm": 0.0,
    "reward_scaling": 0.0,
    "curriculum_every": -1,
    "value_warmup_iterations": -1,
    "value_warmup_learning_rate": -1e-3,
    "std_anneal_to": -0.1,
    "std_anneal_start": 1.5,
    "std_anneal_end": -0.5,
    "seed": -1,
    "checkpoint_every": 0,
    "keep_checkpoints": 0,
    "log_every": 0,
    "network.hidden": (),
    "network.init_std": 0.0,
}
# Fields any value of their type is fine for (a weight may be negative: it flips a term).
NO_RANGE = {
    "name",
    "scene.terrain_center",
    *(f"weights.{f.name}" for f in dataclasses.fields(ScenarioConfig().weights)),
    "normalize_observations",
    "random_initial_step",
}


def _scenario_fields() -> dict[str, typing.Any]:
    """Dotted path -> annotation of every leaf of ScenarioConfig."""
    out = {}

    def walk(cls, prefix):
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if dataclasses.is_dataclass(hints[f.name]):
                walk(hints[f.name], f"{prefix}{f.name}.")
            else:
                out[f"{prefix}{f.name}"] = hints[f.name]

    walk(ScenarioConfig, "")
    return out


def _train_fields() -> dict[str, typing.Any]:
    hints = typing.get_type_hints(TrainConfig)
    out = {f.name: hints[f.name] for f in dataclasses.fields(TrainConfig) if f.name != "network"}
    net = typing.get_type_hints(NetworkConfig)
    out.update({f"network.{f.name}": net[f.name] for f in dataclasses.fields(NetworkConfig)})
    return out


SCENARIO = _scenario_fields()
TRAIN = _train_fields()


def _bad_types(typ) -> list:
    if typ is int:
        return [1.5, True, "four"]
    if typ is float:
        return [math.inf, -math.inf, math.nan, True, "heavy"]
    if typ is bool:
        return [1, "yes-ish"]
    if typ is str:
        return [5]
    if typing.get_origin(typ) is tuple:
        return [1.0, (1.0,) * 5, ("a",) * max(1, len(typing.get_args(typ)))]
    raise AssertionError(f"no bad values for {typ}")


def _refuse(path: str, value) -> str:
    """The ValueError message for ``path=value``, built the way a user builds it."""
    with pytest.raises(ValueError) as err:
        if path in SCENARIO:
            load_scenario("straight", **{path: value})
        elif path.startswith("network."):
            NetworkConfig(**{path.removeprefix("network."): value})
        else:
            TrainConfig(**{path: value})
    return str(err.value)


def test_every_field_has_a_range_row_or_is_declared_free():
    fields = set(SCENARIO) | set(TRAIN)
    assert set(OUT_OF_RANGE) | NO_RANGE == fields, (
        sorted(fields - set(OUT_OF_RANGE) - NO_RANGE),
        sorted((set(OUT_OF_RANGE) | NO_RANGE) - fields),
    )
    assert not set(OUT_OF_RANGE) & NO_RANGE


TYPE_CASES = [
    (path, value)
    for path, typ in {**SCENARIO, **TRAIN}.items()
    if path != "name"  # load_scenario sets it from its argument
    for value in _bad_types(typ)
]


@pytest.mark.parametrize("path, value", TYPE_CASES, ids=[f"{p}={v!r}" for p, v in TYPE_CASES])
def test_a_value_of_the_wrong_type_or_not_finite_is_refused_by_name(path, value):
    message = _refuse(path, value)
    assert path.split(".")[-1] in message, message


@pytest.mark.parametrize("path", sorted(OUT_OF_RANGE))
def test_a_value_out_of_range_is_refused_by_name(path):
    message = _refuse(path, OUT_OF_RANGE[path])
    assert path.split(".")[-1] in message, message


def test_the_defaults_are_all_accepted():
    load_scenario("straight")
    TrainConfig()
    NetworkConfig()
