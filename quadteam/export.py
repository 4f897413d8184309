"""A trained team as ONNX files: one per robot, readable without JAX.

Each file maps one robot's observation row ``obs [N, 196]`` (float32; the
layout of :mod:`quadteam.observations`, row ``i`` of the environment's
``obs``) to two outputs: ``action [N, 12]``, the Gaussian policy's mean, and
``joint_target [N, 12]``, the PD controller's desired joint positions
(``standing pose + action_scale * action``, rad).  The observation
normalizer of training is folded in (``clip((obs - mean) / sqrt(var + 1e-6),
-10, 10)``), so the file takes raw observations.

The graph is built from the weights with ``onnx``'s own helpers (MatMul,
Add, LeakyRelu, Clip: opset 17), not traced through a converter: a policy
here is four small MLPs, and a hand-built graph of standard operators is the
one every runtime reads and the one whose parity is easy to check (the
maintained jax2onnx converter would add a dependency that tracks JAX's
internals).  ``team.json`` beside the files says what the numbers mean:
the observation's blocks (name, offset, size, unit), the action's joints,
the control period, the PD gains.  ``world.json`` (and ``terrain.npz`` on
rough ground) is the world the run trained in, for :mod:`quadteam.play`'s
sim-to-sim runs: the scene's configuration (MuJoCo C rebuilds the same model
from it), the tracking targets' and terminations' constants, the trained
command range and episode length.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from quadteam.fileio import atomic_write_bytes, atomic_write_text

OPSET = 17
LEAKY_SLOPE = 0.01  # flax.linen.leaky_relu's default (Table I: Leaky ReLU)
NORM_EPS, NORM_CLIP = 1e-6, 10.0  # quadteam.normalizer.normalize
JOINTS = ("LF", "RF", "LH", "RH")  # x (HAA, HFE, KFE): the 12 actions, in order
TEAM_FILE = "team.json"
WORLD_FILE = "world.json"
TERRAIN_FILE = "terrain.npz"


def _layers(arrays: dict[str, np.ndarray], agent: int | None) -> list[tuple[np.ndarray, ...]]:
    """The policy MLP's (kernel, bias) pairs, in order, for one agent's tree."""
    layers = []
    i = 0
    while f"policy/['mlp']['params']['Dense_{i}']['kernel']" in arrays:
        k = arrays[f"policy/['mlp']['params']['Dense_{i}']['kernel']"]
        b = arrays[f"policy/['mlp']['params']['Dense_{i}']['bias']"]
        if agent is not None:
            k, b = k[agent], b[agent]
        layers.append((np.asarray(k, np.float32), np.asarray(b, np.float32)))
        i += 1
    if not layers:
        raise ValueError("the policy file holds no MLP layers (policy/['mlp']['params'])")
    return layers


def policy_graph(
    layers: list[tuple[np.ndarray, np.ndarray]],
    mean: np.ndarray,
    var: np.ndarray,
    standing: np.ndarray,
    action_scale: float,
    name: str,
    agent_id: np.ndarray | None = None,
):
    """One robot's ONNX model: raw observation -> (action mean, joint target).

    ``layers``: (kernel ``[in, out]``, bias ``[out]``) per Dense layer;
    ``mean``, ``var`` ``[O]``: that row's observation statistics;
    ``standing`` ``[out]``: the standing pose the action is added to;
    ``agent_id``: the one-hot appended to the normalized observation (the
    ``shared`` layout), or None.
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    inits = [
        numpy_helper.from_array(np.asarray(mean, np.float32), "obs_mean"),
        numpy_helper.from_array(np.sqrt(np.asarray(var, np.float32) + NORM_EPS), "obs_std"),
        numpy_helper.from_array(np.float32(-NORM_CLIP), "clip_lo"),
        numpy_helper.from_array(np.float32(NORM_CLIP), "clip_hi"),
        numpy_helper.from_array(np.asarray(standing, np.float32), "standing"),
        numpy_helper.from_array(np.float32(action_scale), "action_scale"),
    ]
    nodes = [
        helper.make_node("Sub", ["obs", "obs_mean"], ["centred"]),
        helper.make_node("Div", ["centred", "obs_std"], ["scaled"]),
        helper.make_node("Clip", ["scaled", "clip_lo", "clip_hi"], ["x0"]),
    ]
    x = "x0"
    if agent_id is not None:  # the shared layout: [obs_n, one-hot]
        x = _append_agent_id(nodes, inits, agent_id)
    x = _dense_layers(nodes, inits, layers, x)
    out = layers[-1][0].shape[1]
    nodes += [
        helper.make_node("Identity", [x], ["action"]),
        helper.make_node("Mul", ["action", "action_scale"], ["scaled_action"]),
        helper.make_node("Add", ["scaled_action", "standing"], ["joint_target"]),
    ]
    graph = helper.make_graph(
        nodes, name,
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", mean.shape[-1]])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["N", out]),
         helper.make_tensor_value_info("joint_target", TensorProto.FLOAT, ["N", out])],
        initializer=inits,
    )  # fmt: skip
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
    model.ir_version = min(model.ir_version, 9)  # readable by onnxruntime releases of 2024 on
    onnx.checker.check_model(model)
    return model


def _append_agent_id(nodes: list, inits: list, agent_id: np.ndarray) -> str:
    """Nodes that append the robot's one-hot to each row of ``x0`` (the shared
    layout); returns the output's name."""
    from onnx import helper, numpy_helper

    inits.append(numpy_helper.from_array(np.asarray(agent_id, np.float32)[None], "agent_id"))
    nodes += [
        helper.make_node("Shape", ["x0"], ["x0_shape"]),
        helper.make_node("Slice", ["x0_shape", "zero", "one"], ["batch"]),
        helper.make_node("Concat", ["batch", "minus_one"], ["id_shape"], axis=0),
        helper.make_node("Expand", ["agent_id", "id_shape"], ["ids"]),
        helper.make_node("Concat", ["x0", "ids"], ["x0id"], axis=1),
    ]
    inits += [
        numpy_helper.from_array(np.array([0], np.int64), "zero"),
        numpy_helper.from_array(np.array([1], np.int64), "one"),
        numpy_helper.from_array(np.array([agent_id.shape[-1]], np.int64), "minus_one"),
    ]
    return "x0id"


def _dense_layers(nodes: list, inits: list, layers, x: str) -> str:
    """The MLP's nodes on ``x`` (leaky ReLU between layers, none after the
    last); returns the output's name."""
    from onnx import helper, numpy_helper

    for i, (k, b) in enumerate(layers):
        inits += [numpy_helper.from_array(k, f"W{i}"), numpy_helper.from_array(b, f"b{i}")]
        nodes += [
            helper.make_node("MatMul", [x, f"W{i}"], [f"h{i}"]),
            helper.make_node("Add", [f"h{i}", f"b{i}"], [f"z{i}"]),
        ]
        x = f"z{i}"
        if i < len(layers) - 1:
            nodes.append(helper.make_node("LeakyRelu", [x], [f"a{i}"], alpha=LEAKY_SLOPE))
            x = f"a{i}"
    return x


_UNITS = {"h": "m", "theta": "rad", "q": "rad", "qd": "rad/s", "v": "m/s", "omega": "rad/s",
          "contact": "0/1", "p_R": "m", "h_tgt": "m", "v_tgt": "m/s", "e_v": "m/s",
          "e_w": "rad/s", "s_vr": "m", "p": "m", "vertex": "m", "yaw": "rad",
          "scan": "m"}  # fmt: skip


def _unit(name: str) -> str:
    for prefix in ("prev_", "next_", "payload_"):  # the local view's neighbour and payload fields
        name = name.removeprefix(prefix)
    return _UNITS.get(name, "")


def _observation_blocks(scenario) -> tuple[list[dict], str]:
    """The observation row's blocks (name, offset, size, unit) and what a row is."""
    from quadteam.observations import AGENT_LAYOUT, LOCAL_LAYOUT, PAYLOAD_LAYOUT

    if scenario.observation == "local":
        rows = [("self", LOCAL_LAYOUT)]
        what = ("file i reads row i of the environment's obs: robot i's own view (its block, "
                "its vertex and the payload from its trunk, its two neighbours on the payload; "
                "quadteam/observations.py, the local observation)")  # fmt: skip
    else:
        rows = [("self" if a == 0 else f"agent +{a} (cyclic order)", AGENT_LAYOUT)
                for a in range(scenario.scene.num_agents)]  # fmt: skip
        rows.append(("payload", PAYLOAD_LAYOUT))
        what = (
            "file i reads row i of the environment's obs: its own block first, then the "
            "others in cyclic order, then the payload (quadteam/observations.py)"
        )
        if scenario.observation == "scan":
            rows.append(("self", (("scan", scenario.scan.size),)))
            what += (", then its own terrain height scan: the terrain at each of scan_points "
                     "(x ahead, y left of its trunk, rotated by its yaw) minus the terrain "
                     "beneath its trunk, clipped to +-1 m")  # fmt: skip
    blocks, offset = [], 0
    for who, layout in rows:
        for name, size in layout:
            blocks.append({"block": who, "name": name, "offset": offset, "size": size,
                           "unit": _unit(name)})  # fmt: skip
            offset += size
    return blocks, what


def _frame_note(scenario) -> str:
    """What "world" means in the observation's blocks (team.json)."""
    if scenario.observation_frame == "command":
        return ("command: every world-frame field (yaws; the payload's position, velocity and "
                "angular velocity) is read in the frame of the commanded heading, the "
                "integral of the commanded yaw rate since the episode began")  # fmt: skip
    return "world: world-frame fields are read in the world frame (the paper's)"


def _team_description(scenario, layout: str, files: list[str], source: dict) -> dict[str, Any]:
    blocks, what = _observation_blocks(scenario)
    observation = {"mode": scenario.observation, "size": sum(b["size"] for b in blocks),
                   "row": what, "blocks": blocks, "frame": _frame_note(scenario)}  # fmt: skip
    if scenario.observation == "scan":  # each scan number's (x ahead, y left) of the trunk, m
        observation["scan_points"] = [[x, y] for x in scenario.scan.x for y in scenario.scan.y]
    return {
        "files": files,
        "layout": layout,
        "observation": observation,
        "action": {
            "size": 12,
            "joints": [f"{leg}_{j}" for leg in JOINTS for j in ("HAA", "HFE", "KFE")],
            "meaning": "joint_target = standing + action_scale * action (rad), fed to the PD",
            "action_scale": scenario.action_scale,
        },
        "control_dt_s": scenario.scene.control_dt,
        "physics_dt_s": scenario.scene.timestep,
        "pd_gains": {"kp_Nm_per_rad": 80.0, "kv_Nms_per_rad": 2.0, "torque_limit_Nm": 80.0},
        "source": source,
    }


def export(run_dir: Path, out_dir: Path | None = None) -> dict[str, Any]:
    """Writes one ``robot_<i>.onnx`` per robot and ``team.json`` to ``out_dir``
    (default ``run_dir/onnx``; for a run committed under results/,
    ``runs/results/<run>/onnx``); returns the description.  The centralized
    layout is one network for the team: ``team.onnx``, 48 outputs."""
    from quadteam.networks import LAYOUT_REGISTRY
    from quadteam.rundir import POLICY_FILE, load_config, output_root, read_policy_arrays
    from quadteam.scene import STANDING_POSE

    run_dir = Path(run_dir)
    out_dir = Path(out_dir) if out_dir is not None else output_root(run_dir) / "onnx"
    # Read and checked as every CLI reads a run: a damaged config.json is one
    # line naming it (a file without its "train" table was a KeyError here).
    scenario, train_cfg = load_config(run_dir)
    layout = train_cfg.layout
    arrays = read_policy_arrays(run_dir / POLICY_FILE)
    n = scenario.scene.num_agents
    mean, var = arrays["normalizer/mean"], arrays["normalizer/var"]
    if mean.ndim == 1:  # one row of statistics for every robot (the pooled layout)
        mean, var = np.broadcast_to(mean, (n, mean.size)), np.broadcast_to(var, (n, var.size))
    standing = np.asarray(STANDING_POSE, np.float32)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = []
    if layout == "centralized":
        model = policy_graph(_layers(arrays, None), mean[0], var[0], np.tile(standing, n),
                             scenario.action_scale, "team")  # fmt: skip
        files.append(_write(model, out_dir / "team.onnx"))
    else:
        for i in range(n):
            per_agent = layout == "decentralized"
            indexed = LAYOUT_REGISTRY[layout].agent_id
            agent_id = np.eye(n, dtype=np.float32)[i] if indexed else None
            model = policy_graph(_layers(arrays, i if per_agent else None), mean[i], var[i],
                                 standing, scenario.action_scale, f"robot_{i}",
                                 agent_id)  # fmt: skip
            files.append(_write(model, out_dir / f"robot_{i}.onnx"))
    source = {"run_dir": str(run_dir), "iteration": int(arrays.get("iteration", -1))}
    team = _team_description(scenario, layout, files, source)
    atomic_write_text(out_dir / TEAM_FILE, json.dumps(team, indent=1) + "\n")
    write_world(scenario, out_dir)
    return team


def world_description(scenario) -> dict[str, Any]:
    """What :mod:`quadteam.play` needs to rebuild and run a run's world without
    JAX: plain numbers, no quadteam class (``scene`` is
    :class:`quadteam.scene.SceneConfig`'s fields)."""
    import dataclasses

    from quadteam.config import COMMAND_LIMITS

    terrain = scenario.terrain
    return {
        "scenario": scenario.name,
        "scene": dataclasses.asdict(scenario.scene),
        "targets": dataclasses.asdict(scenario.targets),
        "termination": dataclasses.asdict(scenario.termination),
        "command": dataclasses.asdict(scenario.command),
        "command_limits": {name: limit for name, limit, _ in COMMAND_LIMITS},
        "episode_length": scenario.episode_length,
        "action_scale": scenario.action_scale,
        "observation": scenario.observation,
        "observation_frame": scenario.observation_frame,
        **({"scan": dataclasses.asdict(scenario.scan)} if scenario.observation == "scan" else {}),
        "reset_joint_noise": scenario.reset_joint_noise,
        "action_delay": scenario.action_delay,  # control steps before an action acts
        # Rough ground: the top level's terrains, in terrain.npz; none on a plane.
        "terrain": None if not any(terrain.zscales) else {
            "file": TERRAIN_FILE, "level": terrain.num_levels - 1,
            "zscale": float(terrain.zscales[-1]), "seed": terrain.seed,
            "variants": terrain.variants,
        },
    }  # fmt: skip


def write_world(scenario, out_dir: Path) -> dict[str, Any]:
    """Writes ``world.json`` (and ``terrain.npz`` on rough ground) to ``out_dir``."""
    import io

    world = world_description(scenario)
    if world["terrain"] is not None:
        from quadteam.terrain import level_buffers

        sc = scenario.scene
        heights = level_buffers(scenario.terrain, sc.grid_shape, sc.terrain_resolution)[-1]
        buf = io.BytesIO()
        np.savez_compressed(buf, heights=heights)  # [variants, nrow, ncol], metres
        atomic_write_bytes(out_dir / TERRAIN_FILE, buf.getvalue())
    atomic_write_text(out_dir / WORLD_FILE, json.dumps(world, indent=1) + "\n")
    return world


def _write(model, path: Path) -> str:
    atomic_write_bytes(path, model.SerializeToString())
    return path.name
