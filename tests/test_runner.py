"""Runs from the command line: run directory, resume, evaluation, notebook.

One tiny run of the real environment (terrain scenario, three levels, four
environments) is trained through the CLI; a second is stopped by a time
limit after one iteration and resumed.  Both must end with identical
training states.
"""

import hashlib
import json
import os
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp
import pytest

from quadteam import metrics
from quadteam.evaluate import EvalConfig, evaluate
from quadteam.ppo import checkpoint, runner
from train import compare as compare_cli
from train import sweep as sweep_cli
from train import train as train_cli

ARGS = [
    "--config", "cpu", "--scenario", "terrain", "--env", "zscale_max=0.1",
    "--num_envs", "4", "--unroll_length", "5", "--num_minibatches", "2",
    "--checkpoint_every", "2", "--curriculum_every", "1", "--hidden", "32,32",
    "--no-progress", "--final-eval", "0", "--std_anneal_to", "0",
    # A fixed rate: the fine-tuning test's rate of 1e-12 then shares these
    # runs' compiled iteration (the rate is optimizer state, not program).
    "--learning_rate_schedule", "fixed",
]  # fmt: skip


_PAIRS: dict[str, tuple[Path, Path]] = {}


def _pair(tmp_path_factory, backend: str) -> tuple[Path, Path]:
    """A whole run and a cut-and-resumed one under ``backend``, trained once a session."""
    if backend in _PAIRS:
        return _PAIRS[backend]
    root = tmp_path_factory.mktemp(f"runs-{backend}")
    whole, cut = root / "whole", root / "cut"
    args = [*ARGS, "--backend", backend]
    # In this process under both backends: the three runs lower one program,
    # which the runner compiles once (runner.compile_iteration).  Measured on
    # 2 quiet cores, MJX: three child processes 102 s (compiles of 86, 24, 26 s).
    train = train_cli.main
    train([*args, "--num_iterations", "4", "--run-dir", str(whole)])
    # Stopped by its time limit after the first iteration (checkpointed there).
    train([*args, "--num_iterations", "4", "--time-limit", "0", "--run-dir", str(cut)])
    assert sorted(p.name for p in (cut / "checkpoints").iterdir()) == ["1"]
    # A save killed midway leaves a temporary directory; resume must skip it.
    (cut / "checkpoints" / "3.orbax-checkpoint-tmp").mkdir()
    train(["--resume", str(cut), "--num_iterations", "4", "--no-progress"])
    _PAIRS[backend] = whole, cut
    return whole, cut


@pytest.fixture(scope="module", params=["mujoco", "mjx"])
def runs(tmp_path_factory, request):
    """A whole run and a cut-and-resumed one, under each physics backend: for
    what differs between the backends (the run directory, exact resume, the
    evaluation under the other one)."""
    return _pair(tmp_path_factory, request.param)


@pytest.fixture(scope="module")
def runs_c(tmp_path_factory):
    """The MuJoCo C pair alone, for what is the same whichever physics trained
    the run (fine-tuning, refusals, sweep, compare, notebook): once, not twice."""
    return _pair(tmp_path_factory, "mujoco")


def _checkpoint_tree(run_dir, step):
    path = (run_dir / "checkpoints" / str(step) / "default").resolve()
    return ocp.StandardCheckpointer().restore(path)


def test_run_directory_is_complete(runs):
    whole, _ = runs
    for name in ("config.json", "metrics.jsonl", "policy.npz", "tb", "checkpoints"):
        assert (whole / name).exists(), name
    lines = [json.loads(x) for x in (whole / "metrics.jsonl").read_text().splitlines()]
    assert [m["iteration"] for m in lines] == [1, 2, 3, 4]
    for key in ("episode/return", "reward/vertex_track", "loss/policy", "loss/approx_kl",
                "policy/entropy", "loss/explained_variance", "curriculum/level_mean",
                "perf/steps_per_s", "perf/compile_s"):  # fmt: skip
        assert key in lines[-1], key
    assert len(lines[-1]["curriculum/level_hist"]) == 3
    assert sorted(int(p.name) for p in (whole / "checkpoints").iterdir() if p.name.isdigit()) == [
        2, 4,
    ]  # fmt: skip
    config = json.loads((whole / "config.json").read_text())
    assert config["train"]["num_envs"] == 4 and config["scenario"]["name"] == "terrain"
    assert config["scenario"]["backend"] in ("mujoco", "mjx")  # resolved, never "auto"


def test_resumed_run_equals_the_uninterrupted_one(runs):
    whole, cut = runs
    a, b = _checkpoint_tree(whole, 4), _checkpoint_tree(cut, 4)
    leaves_a, tree_a = jax.tree.flatten(a)
    leaves_b, tree_b = jax.tree.flatten(b)
    assert tree_a == tree_b
    for x, y in zip(leaves_a, leaves_b, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    lines = (cut / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["iteration"] for x in lines] == [1, 2, 3, 4]


def test_resume_without_a_checkpoint_is_a_clear_error(runs_c, tmp_path):
    whole, _ = runs_c
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "config.json").write_text((whole / "config.json").read_text())
    scenario, cfg = runner.load_config(empty)
    import quadteam

    with pytest.raises(checkpoint.CheckpointError, match="no complete checkpoint"):  # library
        runner.train(quadteam.make_env(scenario), cfg, empty, resume=True, progress=False)
    with pytest.raises(SystemExit, match="not a run directory"):
        train_cli.main(["--resume", str(tmp_path / "nowhere")])


def test_a_warm_start_reads_a_checkpoint_without_orbax_warning(runs_c, caplog):
    """Reading a checkpoint's item folder straight (--init-from's critic) made
    orbax log "Metadata file does not exist" on every warm start; the read
    itself needs only the item's own metadata."""
    whole, _ = runs_c
    with caplog.at_level("WARNING"):
        tree = checkpoint.read_raw(whole / "checkpoints" / "4")
    assert int(tree["iteration"]) == 4 and "value" in tree["params"]
    assert not [r for r in caplog.records if "Metadata file" in r.getMessage()]


def test_a_new_run_refuses_to_overwrite_an_old_one(runs_c):
    whole, _ = runs_c
    with pytest.raises(SystemExit, match="already holds a run"):
        train_cli.main([*ARGS, "--num_iterations", "1", "--run-dir", str(whole)])


def test_fine_tuning_starts_from_the_given_policy(runs_c, tmp_path):
    """--init-from: the new run's policy starts as the old one's (on MuJoCo C,
    whichever physics trained it), recorded in init_from.json."""
    whole, _ = runs_c
    tuned = tmp_path / "tuned"
    args = [
        *ARGS,
        "--backend",
        "mujoco",
        "--num_iterations",
        "1",
        "--learning_rate",
        "1e-12",
        "--learning_rate_schedule",
        "fixed",
    ]  # fmt: skip (the adaptive rate floors at 1e-5)
    train_cli.main([*args, "--init-from", str(whole), "--run-dir", str(tuned)])
    with np.load(whole / "policy.npz") as src, np.load(tuned / "policy.npz") as new:
        for k in src.files:
            if k.startswith("policy/"):  # moved by 1e-12 per Adam step at most
                np.testing.assert_allclose(new[k], src[k], atol=1e-8, err_msg=k)
        # the statistics continue: one more iteration's 4 x 5 samples on top
        assert float(new["normalizer/count"]) == float(src["normalizer/count"]) + 20
        assert int(new["iteration"]) == 1 and int(src["iteration"]) == 4
    info = json.loads((tuned / runner.INIT_FILE).read_text())
    assert Path(info["policy"]).resolve() == (whole / "policy.npz").resolve()
    assert info["sha256"] == hashlib.sha256((whole / "policy.npz").read_bytes()).hexdigest()
    assert info["source_iteration"] == 4
    assert info["source_env_steps"] == runner.read_metrics(whole)[-1]["env_steps"]
    assert info["reset_std"] is None
    # The whole actor-critic: the critic as the source's checkpoint 4 left it
    # (moved by 1e-12 a step at most), Adam's moments carried (its step count
    # goes on from the source's: 4 epochs x 2 minibatches an iteration).
    assert info["critic"] == str(whole / "checkpoints" / "4")
    src, new = _checkpoint_tree(whole, 4), _checkpoint_tree(tuned, 1)
    for a, b in zip(jax.tree.leaves(src["params"]["value"]),
                    jax.tree.leaves(new["params"]["value"]), strict=True):  # fmt: skip
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), atol=1e-8)
    count = lambda t: int(t["opt_state"]["inner_state"][0]["count"])  # noqa: E731
    assert count(new) == count(src) + 8
    # The rate is the new run's own.
    np.testing.assert_allclose(float(new["opt_state"]["hyperparams"]["learning_rate"]), 1e-12)
    # A policy file without its run's checkpoint: the critic starts fresh, and it says so.
    bare = tmp_path / "bare.npz"
    bare.write_bytes((whole / "policy.npz").read_bytes())
    warm = runner.WarmStart.of(bare)
    assert warm.critic is None and "start fresh" in warm.describe()
    assert "--value_warmup_iterations" in warm.describe()
    # A run that warms the new critic up says so instead of suggesting it.
    assert "first 10 iterations fit the new critic" in warm.describe(10)
    assert "--value_warmup_iterations" not in warm.describe(10)
    # A fresh run of the same seed does not start there.
    fresh = tmp_path / "fresh"
    train_cli.main([*args, "--run-dir", str(fresh)])
    with np.load(whole / "policy.npz") as src, np.load(fresh / "policy.npz") as new:
        key = "policy/['mlp']['params']['Dense_0']['kernel']"
        assert not np.allclose(new[key], src[key], atol=1e-3)

    reset = tmp_path / "reset"
    train_cli.main([*args, "--init-from", str(whole / "policy.npz"), "--init-std", "0.3",
                    "--run-dir", str(reset)])  # fmt: skip
    with np.load(reset / "policy.npz") as f:
        np.testing.assert_allclose(np.exp(f["policy/['log_std']"]), 0.3, rtol=1e-5)
    # A config file's [network] init_std resets it too (a recipe's file says it
    # once; config.json would otherwise record a std the policy never had).
    cfg_file = tmp_path / "fine.toml"
    cfg_file.write_text((train_cli.CONFIG_DIR / "cpu.toml").read_text()
                        + "\n[network]\ninit_std = 0.25\n")  # fmt: skip
    by_file = tmp_path / "by_file"
    train_cli.main([*args, "--config", str(cfg_file), "--init-from", str(whole / "policy.npz"),
                    "--run-dir", str(by_file)])  # fmt: skip
    with np.load(by_file / "policy.npz") as f:
        np.testing.assert_allclose(np.exp(f["policy/['log_std']"]), 0.25, rtol=1e-5)
    assert json.loads((by_file / runner.INIT_FILE).read_text())["reset_std"] == 0.25
    # --init-std keep: the loaded std stays, whatever the file says.
    kept = tmp_path / "kept"
    train_cli.main([*args, "--config", str(cfg_file), "--init-from", str(whole / "policy.npz"),
                    "--init-std", "keep", "--run-dir", str(kept)])  # fmt: skip
    with np.load(kept / "policy.npz") as f, np.load(whole / "policy.npz") as src:
        key = "policy/['log_std']"
        np.testing.assert_allclose(f[key], src[key], atol=1e-6)  # moved by 1e-12 a step
    assert json.loads((kept / runner.INIT_FILE).read_text())["reset_std"] is None


def test_fine_tuning_refusals_are_named(runs_c, tmp_path):
    whole, _ = runs_c
    args = [*ARGS, "--backend", "mujoco", "--num_iterations", "1"]
    with pytest.raises(SystemExit, match="is missing"):
        train_cli.main([*args, "--init-from", str(tmp_path), "--run-dir", str(tmp_path / "a")])
    assert not (tmp_path / "a").exists()  # refused before the run directory was made
    with pytest.raises(SystemExit, match="does not fit this network"):
        train_cli.main([*args, "--hidden", "16,16", "--init-from", str(whole),
                        "--run-dir", str(tmp_path / "b")])  # fmt: skip
    assert not (tmp_path / "b" / "config.json").exists()  # refused before anything is written
    with pytest.raises(SystemExit, match="normalize_observations=True, this one False"):
        train_cli.main([*args, "--normalize_observations", "0", "--init-from", str(whole),
                        "--run-dir", str(tmp_path / "b2")])  # fmt: skip
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes((whole / "policy.npz").read_bytes()[:300])
    with pytest.raises(SystemExit, match="not a readable policy file"):
        train_cli.main([*args, "--init-from", str(truncated), "--run-dir", str(tmp_path / "d")])
    other = tmp_path / "other.npz"
    np.savez(other, weights=np.zeros(3))
    with pytest.raises(SystemExit, match="not a policy file of this project"):
        train_cli.main([*args, "--init-from", str(other), "--run-dir", str(tmp_path / "e")])
    with pytest.raises(SystemExit, match="--resume continues"):
        train_cli.main(["--resume", str(whole), "--init-from", str(whole)])
    with pytest.raises(SystemExit, match="init_std"):
        train_cli.main([*args, "--init-from", str(whole), "--init-std", "nan",
                        "--run-dir", str(tmp_path / "c")])  # fmt: skip
    with pytest.raises(SystemExit, match="give --init-from"):
        train_cli.main([*args, "--init-std", "keep", "--run-dir", str(tmp_path / "f")])


def test_bad_command_line_values_are_named(tmp_path):
    with pytest.raises(SystemExit, match="time_limit_s"):
        train_cli.main(["--time-limit", "-1", "--no-progress"])
    bad = tmp_path / "bad.toml"
    bad.write_text('time_limit_s = "ten minutes"\n')
    with pytest.raises(SystemExit, match="time_limit_s"):
        train_cli.main(["--config", str(bad), "--no-progress"])
    with pytest.raises(SystemExit, match="num_envs"):
        train_cli.main(["--num_envs", "0", "--no-progress"])
    with pytest.raises(SystemExit, match="payload_mass"):
        train_cli.main(["--env", "payload_mass=-3", "--no-progress"])
    with pytest.raises(SystemExit, match="payload_mass"):
        train_cli.main(["--payload-mass", "-3", "--no-progress"])
    with pytest.raises(SystemExit, match="name the same quantity"):
        train_cli.main(["--payload-mass", "20", "--env", "payload_mass=10", "--no-progress"])
    with pytest.raises(SystemExit, match="no such config"):
        train_cli.main(["--config", "huge"])


@pytest.fixture(scope="module")
def evaluated(runs):
    """Evaluated under the other backend than the one that trained it (sim-to-sim)."""
    whole, _ = runs
    trained = json.loads((whole / "config.json").read_text())["scenario"]["backend"]
    other = {"mujoco": "mjx", "mjx": "mujoco"}[trained]
    summary = evaluate(whole, EvalConfig(episodes=2, level=2, backend=other), video=False)
    assert (summary["backend"], summary["trained_backend"]) == (other, trained)
    return whole, summary


def test_evaluation_writes_trajectory_and_summary(evaluated):
    whole, summary = evaluated
    assert summary["episodes"] == 2 and summary["zscale"] == pytest.approx(0.1)
    assert len(summary["terrain_variants"]) == 2  # the terrain each episode drew
    assert all(0 <= v < 2 for v in summary["terrain_variants"])  # of terrain.variants = 2
    files = sorted(p.name for p in (whole / "eval").iterdir())
    assert any(f.endswith(".npz") for f in files) and any(f.endswith(".json") for f in files)
    npz = next((whole / "eval").glob("*.npz"))
    with np.load(npz) as f:
        assert f["forward_speed"].shape == (400, 2)
        assert f["joint_angles"].shape == (400, 2, 4, 12)
        assert f["alive"].shape == (400, 2)
        assert f["agent_yaw_error"].shape == (400, 2, 4)
        assert np.all((f["agent_yaw_error"] >= 0) & (f["agent_yaw_error"] <= np.pi + 1e-5))
        yaw, posed = f["agent_yaw_error"], f["alive"].copy()
        posed[-1] = 0  # the last row shows a truncated episode's reset pose
        err = np.stack(
            [metrics.window_mean(yaw[..., a], posed, f["dt"]) for a in range(4)], axis=-1
        )
        want = [float(np.nanmean(e)) if np.isfinite(e).any() else None for e in err.T]
        assert summary["metrics"]["agent_yaw_error_per_agent"] == pytest.approx(want, rel=1e-5)
        assert f["agent_tilt"].shape == (400, 2, 4)


@pytest.fixture(scope="module")
def swept(runs_c):
    whole, _ = runs_c
    rows = sweep_cli.main(
        [str(whole), "--masses", "5", "30", "--episodes", "2", "--level", "1", "--name", "fig4"]
    )
    return whole, rows


def test_sweep_writes_one_table_and_a_figure(swept):
    whole, rows = swept
    assert [r["payload_mass"] for r in rows] == [5.0, 30.0]
    for suffix in (".csv", ".json", ".png"):
        assert (whole / "sweep" / f"fig4{suffix}").stat().st_size > 0, suffix
    header = (whole / "sweep" / "fig4.csv").read_text().splitlines()[0].split(",")
    assert {"falls", "speed_settling_time", "speed_rms_error", "joint_jerk"} <= set(header)
    for r in rows:
        assert (whole / "eval" / r["trajectory"]).exists()
        assert r["episodes"] == 2 and 0 <= r["falls"] <= 2
    with pytest.raises(SystemExit, match="masses"):
        sweep_cli.main([str(whole), "--masses", "-1"])


def test_compare_tabulates_runs_with_their_layout_seed_and_budget(runs_c, tmp_path):
    whole, cut = runs_c
    out = tmp_path / "fig8"
    rows, summary = compare_cli.main(
        [str(whole), str(cut), "--episodes", "2", "--backend", "mujoco", "--out", str(out)]
    )
    for path in (out.with_suffix(".csv"), out.with_suffix(".json"),
                 tmp_path / "fig8-summary.json", out.with_suffix(".png")):  # fmt: skip
        assert path.stat().st_size > 0, path
    last = [json.loads(x) for x in (whole / "metrics.jsonl").read_text().splitlines()][-1]
    assert [r["run"] for r in rows] == [str(whole), str(cut)]
    assert rows[0]["layout"] == "decentralized" and rows[0]["seed"] == 0
    assert (rows[0]["iteration"], rows[0]["env_steps"]) == (last["iteration"], last["env_steps"])
    assert rows[0]["total_env_steps"] == last["env_steps"]  # trained from scratch: its own
    assert all(r["episodes"] == 2 and r["payload_mass"] == 8.0 for r in rows)
    assert all((Path(r["run"]) / "eval" / r["trajectory"]).exists() for r in rows)
    s = summary["decentralized"]
    assert s["runs"] == 2 and s["seeds"] == [0, 0]
    jerks = [r["joint_jerk"] for r in rows if r["joint_jerk"] is not None]
    assert s["joint_jerk"]["n"] == len(jerks)
    if jerks:
        assert s["joint_jerk"]["mean"] == pytest.approx(np.mean(jerks))
    # The resumed run ends where the whole one does: the same policy, the same numbers.
    assert rows[0]["joint_jerk"] == pytest.approx(rows[1]["joint_jerk"], rel=1e-6)
    header = out.with_suffix(".csv").read_text().splitlines()[0].split(",")
    assert header[:6] == ["run", "layout", "seed", "iteration", "env_steps", "total_env_steps"]
    with pytest.raises(SystemExit, match="file stem"):
        compare_cli.main([str(whole), "--out", str(tmp_path / "fig8.png")])
    # A folder that exists, as evaluate's and sweep's --out: its comparison.* files.
    assert compare_cli.out_stem(tmp_path) == tmp_path / "comparison"
    assert compare_cli.out_stem(out) == out  # fig8: no folder, a stem
    with pytest.raises(SystemExit, match="not a run directory"):
        compare_cli.main([str(whole), str(tmp_path / "nowhere"), "--out", str(out)])


def test_stochastic_evaluation_is_kept_apart(runs_c):
    whole, _ = runs_c
    first = evaluate(whole, EvalConfig(episodes=2, level=2, backend="mujoco"), video=False)
    ec = EvalConfig(episodes=2, level=2, backend="mujoco", deterministic=False)
    summary = evaluate(whole, ec, video=False)
    assert summary["deterministic"] is False and first["deterministic"] is True
    assert "stochastic" in summary["trajectory"] and summary["trajectory"] != first["trajectory"]
    assert (whole / "eval" / first["trajectory"]).exists()  # not overwritten
    # The barely trained policy falls under its noise: the fall fields have
    # something to say (times, the robot, the rate's interval).
    assert summary["falls"] >= 1, "the stochastic evaluation was expected to fall"
    assert len(summary["fall_times_s"]) == len(summary["fall_agents"]) == summary["falls"]
    with np.load(whole / "eval" / summary["trajectory"]) as f:
        lengths = f["alive"].sum(axis=0).astype(int)
        ended = sorted(np.flatnonzero(lengths < 400), key=lambda e: lengths[e])
        times = [(lengths[e] + 1) * f["dt"] for e in ended]
        assert summary["fall_times_s"] == pytest.approx(times, abs=1e-3)
        # Each named robot is the most tilted on its episode's last row.
        want = [int(np.argmax(f["agent_tilt"][lengths[e] - 1, e])) for e in ended]
        assert summary["fall_agents"] == want
    lo, hi = summary["fall_rate_95ci"]
    assert 0 < lo <= summary["falls"] / 2 <= hi <= 1


def test_deterministic_episodes_differ_by_their_start_noise(runs_c):
    """On flat ground the mean policy's episodes differ only by the start's
    joint noise: with it they are distinct (and the tag says so), without it
    one episode is repeated."""
    whole, _ = runs_c
    trajectories = {}
    for noise in (0.0, 0.05):
        ec = EvalConfig(scenario="straight", episodes=2, backend="mujoco", joint_noise=noise)
        summary = evaluate(whole, ec, video=False)
        assert summary["joint_noise"] == noise
        assert ("_j0.05_" in summary["trajectory"]) == (noise > 0)
        with np.load(whole / "eval" / summary["trajectory"]) as f:
            trajectories[noise] = f["joint_angles"][:, :, 0, 2]  # [T, 2] a knee
    np.testing.assert_array_equal(trajectories[0.0][:, 0], trajectories[0.0][:, 1])
    assert not np.array_equal(trajectories[0.05][:, 0], trajectories[0.05][:, 1])
    with pytest.raises(ValueError, match="joint_noise"):
        EvalConfig(joint_noise=-0.1)


def test_notebook_runs_on_a_tiny_run(swept, tmp_path):
    import nbformat
    from nbclient import NotebookClient

    whole, _ = swept
    path = Path(__file__).resolve().parent.parent / "notebooks" / "training_results.ipynb"
    nb = nbformat.read(path, as_version=4)
    os.environ["QUADTEAM_RUN_DIR"] = str(whole)
    os.environ["MPLBACKEND"] = "Agg"
    NotebookClient(
        nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    ).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not any(o.get("output_type") == "error" for o in outputs)
    assert any("image/png" in o.get("data", {}) for o in outputs)  # the plots were drawn


def test_video_renders_or_says_why_not(runs_c, capsys):
    import quadteam
    from quadteam.evaluate import render_video

    whole, _ = runs_c
    env = quadteam.make_env("straight")
    qpos = np.tile(np.asarray(env._qpos0), (3, 1))
    out = render_video(env, qpos, whole / "eval" / "video_check")
    if out is None:
        assert "OpenGL" in capsys.readouterr().out
    else:
        assert Path(out).exists() and Path(out).stat().st_size > 0


def test_the_resume_rule_holds_for_the_library_as_for_the_command_line(tmp_path):
    """runner.check_resume (what runner.train(resume=True) calls) refuses a
    setting the checkpoint fixes, before anything is read of the checkpoint,
    and lets a resumable one through (to the next check: no checkpoint here)."""
    import dataclasses

    run = tmp_path / "run"
    run.mkdir()
    recipe = Path(__file__).resolve().parent.parent / "results" / "recipe-S0"
    (run / "config.json").write_text((recipe / "config.json").read_text())
    _, cfg = runner.load_config(run)
    with pytest.raises(ValueError, match=r"num_envs=64 cannot change on resume .*num_envs=256"):
        runner.check_resume(run, dataclasses.replace(cfg, num_envs=64))
    with pytest.raises(runner.NothingToResume, match="no complete checkpoint"):
        runner.check_resume(run, dataclasses.replace(cfg, learning_rate=1e-5))
    assert not (run / "checkpoints").exists()  # the refusal wrote nothing


def test_time_limit_clock_starts_after_the_first_iteration(monkeypatch):
    """The first iteration's time (where MJX's Warp implementation builds its
    kernels) is not training: the limit counts from its end.  A fake clock, so
    the machine's speed does not matter."""
    now = [0.0]
    monkeypatch.setattr(runner.time, "perf_counter", lambda: now[0])
    state = {"x": jax.numpy.zeros(2)}
    clock = runner._TrainingClock(10.0)
    now[0] = 300.0  # a first iteration that took 300 s
    assert not clock.out_of_time(state)
    now[0] = 309.0
    assert not clock.out_of_time(state)
    now[0] = 310.0
    assert clock.out_of_time(state)
    assert runner._TrainingClock(0.0).out_of_time(state)  # 0: one iteration, then stop
    assert not runner._TrainingClock(None).out_of_time(state)
