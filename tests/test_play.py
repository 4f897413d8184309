"""quadteam.play: the exported team walks in MuJoCo C with no JAX in the process.

(That play computes the environment's own observations from the same
physics states is checked in tests/test_export.py, on recorded states.)
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from quadteam import play
from train import export as export_cli

ROOT = Path(__file__).resolve().parent.parent
RUN = ROOT / "results" / "recipe-S0"  # RESULTS.md row 0: 0 / 64 falls at 0.75 m/s, 0.720 m/s


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("recipe-S0-onnx")
    export_cli.main([str(RUN), "--out", str(out)])
    return out


def test_the_exported_team_walks_without_jax(exported, tmp_path):
    """Two drawn starts at 0.75 m/s in a fresh process that imports quadteam.play
    alone: the recipe's team carries the payload at the speed train.evaluate
    measured (0.720 m/s over 2-4 s, 0 / 64 falls), and no JAX module was loaded."""
    out = tmp_path / "play.json"
    code = (
        "import sys, json\n"
        "from quadteam import play\n"
        f"s = play.main([{str(exported)!r}, '--episodes', '2', '--speed', '0.75', "
        f"'--no-progress', '--out', {str(out)!r}])\n"
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] in "
        "('jax', 'jaxlib', 'flax', 'optax', 'orbax', 'brax'))\n"
        "print(json.dumps(heavy))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       cwd=ROOT)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout.strip().splitlines()[-1]) == []
    assert "falls 0/2" in r.stdout and f"wrote {out}" in r.stdout
    s = json.loads(out.read_text())
    assert s["falls"] == 0 and s["events"]["nan"] == 0
    assert s["mean_forward_speed"] == pytest.approx(0.72, abs=0.05)
    assert s["control_steps"] == 2 * 400 and s["outside_training"] == []


def test_play_reads_a_run_directory_through_its_export(exported, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text((RUN / "config.json").read_text())
    with pytest.raises(play.PlayError, match=r"no exported team .*python -m train.export"):
        play.export_dir(run)
    (run / "onnx").symlink_to(exported, target_is_directory=True)
    assert play.export_dir(run) == run / "onnx"


def test_play_refuses_bad_input_in_one_line(exported, tmp_path):
    with pytest.raises(SystemExit, match=r"^error: .* does not exist$"):
        play.main([str(tmp_path / "nowhere")])
    broken = tmp_path / "broken"
    broken.mkdir()
    for f in exported.iterdir():
        (broken / f.name).write_bytes(f.read_bytes())
    (broken / "robot_1.onnx").unlink()
    with pytest.raises(play.PlayError, match=r"robot_1.onnx is missing \(team.json lists it\)"):
        play.Team(broken)
    (broken / "robot_1.onnx").write_bytes(b"not a model" * 10)
    with pytest.raises(play.PlayError, match=r"robot_1.onnx is not a readable ONNX model"):
        play.Team(broken)
    world = json.loads((exported / "world.json").read_text())
    (broken / "world.json").write_text(json.dumps({**world, "targets": 5}))
    with pytest.raises(play.PlayError, match=r"world.json is not train.export's"):
        play.World(broken)
    (broken / "world.json").write_text(json.dumps({**world, "terrain": {"file": "terrain.npz"}}))
    (broken / "terrain.npz").write_bytes(b"PK not a zip")
    with pytest.raises(play.PlayError, match=r"terrain.npz is not readable terrain"):
        play.World(broken)
    np.savez(broken / "terrain.npz", heights=np.zeros((2, 3, 3)))
    with pytest.raises(play.PlayError, match=r"terrain.npz holds heights of shape \(2, 3, 3\)"):
        play.World(broken)
    (broken / "world.json").unlink()
    with pytest.raises(play.PlayError, match=r"world.json is missing"):
        play.World(broken)
    team_json = json.loads((exported / "team.json").read_text())
    team_json["observation"]["size"] = "many"
    (broken / "team.json").write_text(json.dumps(team_json))
    with pytest.raises(play.PlayError, match=r"team.json is not train.export's"):
        play.Team(broken)
    team = play.Team(exported)
    with pytest.raises(play.PlayError, match=r"the exported team reads \[episodes, robots, 196\]"):
        team.act(np.zeros((1, 4, 150), np.float32))
    world = play.World(exported)
    with pytest.raises(play.PlayError, match=r"forward_speed 9 m/s must lie within \+-2 m/s"):
        play.check_command(world, 9.0, 0.0)
    assert play.check_command(world, 1.2, 0.0) == [
        "forward_speed 1.2 m/s is outside the trained 0.5-1"
    ]
    with pytest.raises(SystemExit, match=r"^error: payload_mass"):
        play.main([str(exported), "--payload-mass", "-3"])
    with pytest.raises(SystemExit, match=r"^error: episodes must be a positive"):
        play.main([str(exported), "--episodes", "0"])


def test_the_team_acts_as_one_call_per_robot(exported):
    """Team.act: observations [E, A, 196] in, joint targets [E, A, 12] out,
    robot i's file reading row i; the batch does not change a row's answer."""
    team = play.Team(exported)
    obs = np.random.default_rng(0).normal(size=(5, 4, 196)).astype(np.float32)
    targets = team.act(obs)
    assert targets.shape == (5, 4, 12)
    np.testing.assert_allclose(team.act(obs[2:3])[0], targets[2], atol=1e-6)
    swapped = obs[:, [1, 0, 2, 3]]
    assert not np.allclose(team.act(swapped)[:, 0], targets[:, 1])  # four different networks


def test_the_benchmark_times_the_exported_team(exported):
    from quadteam.benchmark import measure_deploy

    row = measure_deploy(exported, steps=20)
    assert row["layout"] == "decentralized" and row["network_threads"] == 1
    assert row["network_steps_per_s"] > 0 and row["play_steps_per_s"] > 0
    with pytest.raises(SystemExit, match=r"^error: --deploy: .* does not exist"):
        measure_deploy(exported / "nowhere")
