"""Faults that lost data or ended in tracebacks: full disks, read-only folders,
damaged policy files, repeated Ctrl-C, resume edge cases, absurd values.

Each test reproduces one case of the fault sweep and checks the outcome: one
line naming the file or field, no traceback, nothing lost.  Full and
read-only disks are real (a small tmpfs); where this machine cannot mount
one the test is skipped, saying so.
"""

import contextlib
import json
import shutil
import signal
import subprocess
import uuid
from pathlib import Path

import numpy as np
import pytest
from test_faults import HANG_S, TINY, _assert_policy_loads, _checkpoints, _iterations, _start

from quadteam import rundir
from quadteam.metrics import masked_mean
from quadteam.ppo import runner
from train import compare as compare_cli
from train import evaluate as evaluate_cli
from train import sweep as sweep_cli
from train import train as train_cli


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A tiny finished run: 2 iterations, checkpoints 1 and 2, its policy."""
    run_dir = tmp_path_factory.mktemp("finished") / "run"
    train_cli.main([*TINY, "--num_iterations", "2", "--checkpoint_every", "1",
                    "--run-dir", str(run_dir)])  # fmt: skip
    assert _checkpoints(run_dir) == [1, 2]
    return run_dir


@contextlib.contextmanager
def _tmpfs(root: Path, size: str, read_only: bool = False):
    """A real small filesystem at ``root`` (root's privilege), unmounted after."""
    root.mkdir(parents=True, exist_ok=True)
    opts = f"size={size}" + (",ro" if read_only else "")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(root)],
                          capture_output=True, text=True)  # fmt: skip
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({done.stderr.strip() or done.returncode})")
    try:
        yield root
    finally:
        subprocess.run(["umount", "-l", str(root)], capture_output=True)


def _remount_read_only(root: Path) -> None:
    subprocess.run(["mount", "-o", "remount,ro", str(root)], check=True, capture_output=True)


# --- full disk ----------------------------------------------------------------


def test_a_full_disk_stops_training_in_one_line_keeping_the_policy(tmp_path):
    """3 MB: config, metrics and the 1.9 MB policy fit, the checkpoint does not.
    The policy is written first, so it is kept; orbax's threads print nothing."""
    with _tmpfs(tmp_path / "small", "3m") as disk:
        run_dir = disk / "run"
        args = [a for a in TINY if a not in ("--hidden", "32,32")]  # the real network's size
        proc = _start(*args, "--num_iterations", "3", "--checkpoint_every", "2",
                      "--run-dir", str(run_dir))  # fmt: skip
        out, err = proc.communicate(timeout=HANG_S)
        assert proc.returncode == 1, (out, err)
        assert "Traceback" not in err, err
        lines = [x for x in err.splitlines() if x.strip()]
        assert len(lines) == 1 and lines[0].startswith("error: could not write checkpoint 2"), err
        assert "No space left on device" in lines[0] and "policy.npz" in lines[0]
        _assert_policy_loads(run_dir)


def test_a_resume_on_a_full_disk_is_one_line_and_changes_nothing(finished, tmp_path):
    # Room for the copied run with some to spare (1.8 MB in 60-66 files, as many
    # as orbax wrote, each a page or more): the filler then takes the rest.  At
    # 2 MB the copy alone filled the disk once, and the filler's open failed.
    with _tmpfs(tmp_path / "small", "4m") as disk:
        run_dir = disk / "run"
        shutil.copytree(finished, run_dir)
        before = (run_dir / "config.json").read_text()
        _fill(disk)
        with pytest.raises(SystemExit, match="error: could not write .*No space left on device"):
            train_cli.main(["--resume", str(run_dir), "--num_iterations", "3", "--no-progress"])
        assert (run_dir / "config.json").read_text() == before  # atomic: the old one whole
        assert _iterations(run_dir) == [1, 2]


def _fill(disk: Path) -> None:
    """Fills ``disk`` to the last byte.  The close's flush of what did not fit
    fails too (the test once died of that ENOSPC): both are expected."""
    with contextlib.suppress(OSError), (disk / "filler").open("wb") as f:
        while True:
            f.write(b"\0" * 65536)
            f.flush()


def test_a_full_disk_stops_the_event_file_instead_of_hanging_it(tmp_path):
    """TensorBoard's events fail in the caller, where the run's other writes
    are checked.  Written from tensorboardX's own thread (its SummaryWriter,
    this same case), a full disk killed that thread with a traceback, and
    ten events later the next add_scalar waited forever."""
    from quadteam.rundir import _EventFile

    with _tmpfs(tmp_path / "small", "1m") as disk:
        events = _EventFile(disk / "tb", purge_step=None)
        _fill(disk)
        with pytest.raises(OSError, match="No space left on device"):
            for step in range(1, 100000):  # each write fills what its page left
                events.write(step, {"loss/total": 1.0, "curriculum/level_hist": [1, 2]})
        with contextlib.suppress(OSError):
            events.close()


def test_a_full_disk_is_one_line_for_a_new_run_an_evaluation_and_a_sweep(finished, tmp_path):
    """Fault sweep: a new run whose lock file could be opened but not written,
    and evaluations whose trajectory did not fit, ended in tracebacks."""
    with _tmpfs(tmp_path / "small", "1m") as disk:
        (disk / "run").mkdir()
        (disk / "run" / runner.LOCK_FILE).touch()  # opened fine, written not
        _fill(disk)
        with pytest.raises(SystemExit, match=r"error: .*cannot write in .*No space left"):
            train_cli.main([*TINY, "--num_iterations", "1", "--run-dir", str(disk / "run")])
        rollout = ["--episodes", "2", "--backend", "mujoco"]
        with pytest.raises(SystemExit, match=r"^error: could not write .*No space left on device"):
            evaluate_cli.main([str(finished), *rollout, "--no-video", "--out", str(disk / "ev")])
        with pytest.raises(SystemExit, match=r"^error: could not write .*No space left on device"):
            sweep_cli.main([str(finished), *rollout, "--masses", "8", "--out", str(disk / "sw")])
    assert not any(p.name.endswith(".npz") for p in (finished / "eval").glob("*"))  # untouched
    # compare's --out under a file: refused before any evaluation, in one line.
    (tmp_path / "afile").write_text("")
    with pytest.raises(SystemExit, match=r"^error: cannot write in .*afile"):
        compare_cli.main([str(finished), *rollout, "--out", str(tmp_path / "afile" / "x")])


# --- read-only folders ------------------------------------------------------------


def test_read_only_folders_are_refused_before_any_work(finished, tmp_path, capsys):
    with _tmpfs(tmp_path / "ro", "4m") as disk:
        run_dir = disk / "run"
        shutil.copytree(finished, run_dir)
        _remount_read_only(disk)
        with pytest.raises(SystemExit, match=f"error: cannot write in {run_dir}: Read-only"):
            train_cli.main(["--resume", str(run_dir), "--num_iterations", "3", "--no-progress"])
        with pytest.raises(SystemExit, match=f"error: cannot write in {disk / 'new'}: Read-only"):
            train_cli.main([*TINY, "--num_iterations", "1", "--run-dir", str(disk / "new")])
        capsys.readouterr()
        # The evaluation is refused before its rollout (nothing printed after the start line).
        with pytest.raises(SystemExit, match="error: cannot write in .*eval: Read-only.*--out"):
            evaluate_cli.main([str(run_dir), "--episodes", "1", "--no-video"])
        assert "falls" not in capsys.readouterr().out
        # --out elsewhere works, and leaves the run's folder untouched.
        out = tmp_path / "elsewhere"
        summary = evaluate_cli.main([str(run_dir), "--episodes", "1", "--no-video",
                                     "--out", str(out)])  # fmt: skip
        assert summary["out_dir"] == str(out) and any(out.glob("*.json"))
        assert "wrote " + str(out) in capsys.readouterr().out


# --- damaged policy files -------------------------------------------------------


@pytest.mark.parametrize("damage", ["empty", "truncated", "random", "npy"])
def test_a_damaged_policy_file_is_named_by_evaluate(finished, tmp_path, damage):
    run_dir = tmp_path / "run"
    shutil.copytree(finished, run_dir)
    policy = run_dir / "policy.npz"
    data = policy.read_bytes()
    if damage == "empty":
        policy.write_bytes(b"")
    elif damage == "truncated":
        policy.write_bytes(data[:300])
    elif damage == "random":
        policy.write_bytes(np.random.default_rng(0).bytes(5000))
    else:
        with policy.open("wb") as f:
            np.save(f, np.zeros(3))
    with pytest.raises(SystemExit, match=f"error: {policy}: not a readable policy file"):
        evaluate_cli.main([str(run_dir), "--episodes", "1", "--no-video"])
    with pytest.raises(SystemExit, match=f"error: --init-from {policy}: not a readable"):
        train_cli.main([*TINY, "--num_iterations", "1", "--init-from", str(run_dir),
                        "--run-dir", str(tmp_path / "new")])  # fmt: skip


# --- signals ----------------------------------------------------------------------


def test_two_quick_ctrl_c_keep_the_stops_checkpoint(tmp_path):
    """The second SIGINT comes once the first one's stop is under way (its
    message seen): it is told to wait, and the stop's checkpoint is written
    whole.  The real network's size, so that the save takes a while."""
    run_dir = tmp_path / "run"
    args = [a for a in TINY if a not in ("--hidden", "32,32")]
    proc = _start(*args, "--num_iterations", "100000", "--checkpoint_every", "100000",
                  "--run-dir", str(run_dir))  # fmt: skip
    try:
        from test_faults import _wait_for

        _wait_for(lambda: len(_iterations(run_dir)) >= 2, proc)
        proc.send_signal(signal.SIGINT)
        seen = []
        for line in proc.stdout:  # until the first signal is acknowledged
            seen.append(line)
            if "stopping after this iteration" in line:
                break
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=HANG_S)
        out = "".join(seen) + out
    finally:
        proc.kill()
    assert proc.returncode == 130, (out, err)
    assert "Traceback" not in out + err, err
    stopped = _iterations(run_dir)[-1]
    assert _checkpoints(run_dir) == [stopped]
    assert not [p for p in (run_dir / "checkpoints").iterdir() if "tmp" in p.name]
    _assert_policy_loads(run_dir)
    assert f"--resume {run_dir}" in err
    if "already stopping" not in out:  # the stop ended before the second one landed
        assert "SIGINT: stopped after iteration" in err


def test_ctrl_c_while_starting_is_one_line(tmp_path):
    """Ctrl-C while JAX is still being imported: exit 130, no traceback."""
    code = (
        "from train import exit_quietly_while_starting as quiet; quiet(); "
        "import os, signal; os.kill(os.getpid(), signal.SIGINT); import jax"
    )
    done = subprocess.run([sys_executable(), "-c", code], cwd=Path(__file__).parent.parent,
                          capture_output=True, text=True, timeout=HANG_S)  # fmt: skip
    assert done.returncode == 130, done
    assert done.stderr.strip() == "interrupted while starting: nothing was written"
    source = (Path(__file__).parent.parent / "train" / "train.py").read_text()
    head = source.split("from quadteam")[0]
    assert 'exit_quietly_while_starting("train")' in head  # before the heavy imports


def sys_executable() -> str:
    import sys

    return sys.executable


# --- resume edge cases ------------------------------------------------------------


def test_resume_edge_cases_are_said_before_anything_is_built(finished, tmp_path, monkeypatch,
                                                             capsys):  # fmt: skip
    run_dir = tmp_path / "run"
    shutil.copytree(finished, run_dir)
    before = (run_dir / "config.json").read_text()

    def no_build(*a, **k):
        raise AssertionError("the environment was built before the resume was checked")

    monkeypatch.setattr(train_cli, "shared_env", no_build)
    # A finished run: said, exit 0, nothing rewritten.
    assert train_cli.main(["--resume", str(run_dir), "--no-progress"]) == {}
    assert "is finished: 2 of 2 iterations" in capsys.readouterr().out
    # Fewer iterations than done.
    with pytest.raises(SystemExit, match="has done 2 iterations: --num_iterations 1 would train"):
        train_cli.main(["--resume", str(run_dir), "--num_iterations", "1", "--no-progress"])
    assert (run_dir / "config.json").read_text() == before
    # A committed run keeps no checkpoint: pointed to --init-from, nothing made.
    kept = tmp_path / "kept"
    kept.mkdir()
    for name in ("config.json", "policy.npz", "metrics.jsonl"):
        shutil.copy(run_dir / name, kept / name)
    with pytest.raises(SystemExit, match=f"no complete checkpoint.*--init-from {kept}"):
        train_cli.main(["--resume", str(kept), "--num_iterations", "5", "--no-progress"])
    assert not (kept / "checkpoints").exists()
    assert (kept / "config.json").read_text() == before
    # Killed while compiling: checkpoints/ holds only a temporary directory.
    (kept / "checkpoints" / "1.orbax-checkpoint-tmp").mkdir(parents=True)
    with pytest.raises(SystemExit, match="no complete checkpoint"):
        train_cli.main(["--resume", str(kept), "--num_iterations", "5", "--no-progress"])
    # Damaged metrics: refused, and no change is announced.
    (run_dir / "metrics.jsonl").write_text('{"iteration": 1}\nnot json\n{"iteration": 2}\n')
    with pytest.raises(SystemExit, match="line 2 is not JSON"):
        train_cli.main(["--resume", str(run_dir), "--num_iterations", "4",
                        "--learning_rate", "1e-4", "--no-progress"])  # fmt: skip
    assert "changes to" not in capsys.readouterr().out
    assert (run_dir / "config.json").read_text() == before


# --- values and names -----------------------------------------------------------


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--speed", "100"], "forward_speed=100.0 must lie within"),
        (["--speed", "-3"], "forward_speed=-3.0 must lie within"),
        (["--yaw-rate", "50"], "yaw_rate=50.0 must lie within"),
        (["--payload-mass", "1e6"], r"payload_mass=1000000.0 must lie in \(0, 200\] kg"),
    ],
)
def test_absurd_evaluation_commands_are_refused(finished, argv, message):
    with pytest.raises(SystemExit, match=f"error: {message}"):
        evaluate_cli.main([str(finished), "--episodes", "1", "--no-video", *argv])


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--env", "forward_speed=100,100"], "command.forward_speed=.*must lie within"),
        (["--env", "payload_mass=1e6"], "scene.payload_mass=1000000.0 must lie in"),
        (["--backend", "mujoco", "--env", "backend=gpu"], "backend='gpu'"),
        (["--env", "payload_mass"], r"--env 'payload_mass': expected NAME=VALUE"),
        (["--final-eval", "-2"], "final_eval_episodes=-2 must be a whole number"),
    ],
)
def test_absurd_training_values_are_refused_by_name(tmp_path, argv, message):
    with pytest.raises(SystemExit, match=f"^error: {message}"):
        train_cli.main([*TINY, *argv, "--num_iterations", "1", "--run-dir", str(tmp_path / "r")])
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    "text, message",
    [
        ("[train]\nnum_envz = 4\n", r"\[train\] has no field num_envz"),
        ("[network]\nwidth = 4\n", r"\[network\] has no field width"),
        ("num_iterations = 4\n", "unknown key 'num_iterations'"),
    ],
)
def test_unknown_config_keys_name_the_file_and_table(tmp_path, text, message):
    bad = tmp_path / f"{uuid.uuid4().hex}.toml"
    bad.write_text(text)
    with pytest.raises(SystemExit, match=f"error: --config {bad}: {message}"):
        train_cli.main(["--config", str(bad), "--run-dir", str(tmp_path / "r")])


@pytest.mark.parametrize("name", ["..", ".hidden", "a/b", ""])
def test_sweep_names_are_plain_file_stems(finished, name):
    with pytest.raises(SystemExit, match="must be a plain file stem"):
        sweep_cli.main([str(finished), "--name", name, "--episodes", "1"])


def test_file_names_keep_their_dots(finished, tmp_path):
    """Tables and videos are named stem + suffix: with_suffix cut '_j0.05_n1'
    to '_j0', and runs of other seeds overwrote each other."""
    from quadteam.evaluate import video_file
    from quadteam.sweep import read_table, write_table

    stem = tmp_path / "straight_m8_v0.75_w0_z0_mujoco_j0.05_n1_s0"
    assert video_file(stem, ".gif").name == stem.name + ".gif"
    write_table(tmp_path / "fig4-v0.5", [{"payload_mass": 8.0}])
    assert (tmp_path / "fig4-v0.5.csv").exists() and (tmp_path / "fig4-v0.5.json").exists()
    assert read_table(tmp_path / "fig4-v0.5") == [{"payload_mass": 8.0}]


def test_a_mean_over_no_live_step_is_none_not_zero():
    """Every episode fell before the window: the speed is unknown, not 0 m/s."""
    x = np.ones((10, 4))
    assert masked_mean(x, np.zeros((10, 4))) is None
    assert masked_mean(x, np.ones((10, 4))) == 1.0


def test_the_progress_line_says_fell_and_speed_and_no_return_before_an_episode_ends():
    row = {"perf/steps_per_s": 2000.0, "episode/count": 0.0, "episode/return": 0.0,
           "payload/forward_speed": 0.41, "event/fall": 0.0, "event/truncation": 0.0}  # fmt: skip
    assert runner.progress_fields(row) == {"steps/s": "2000", "fell": "-", "v": "0.41",
                                           "return": "-"}  # fmt: skip
    # Two episodes fell, and dropped the payload on the same step: 2 of 8 ended early.
    row.update({"episode/count": 8.0, "event/fall": 2.0, "event/payload_drop": 2.0,
                "event/truncation": 6.0, "episode/return": 61.5,
                "curriculum/level_mean": 1.5})  # fmt: skip
    fields = runner.progress_fields(row)
    assert fields["fell"] == "0.25" and fields["return"] == "61.50" and fields["level"] == "1.5"


def test_summaries_record_the_training_range_and_flag_what_lies_outside(finished, tmp_path):
    argv = ["--speed", "1.5", "--payload-mass", "20", "--out", str(tmp_path)]
    summary = evaluate_cli.main([str(finished), "--episodes", "1", "--no-video", *argv])
    assert summary["trained"]["forward_speed"] == [0.5, 1.0]
    notes = " | ".join(summary["outside_training"])
    assert "forward_speed 1.5 m/s is outside the trained 0.5-1" in notes
    assert "payload 20 kg, trained at 8 kg" in notes
    written = json.loads(next(tmp_path.glob("*.json")).read_text())
    assert written["outside_training"] == summary["outside_training"]


def test_a_config_file_can_chain_runs_with_init_from_and_run_dir(finished, tmp_path):
    """The curve and terrain recipes start from the straight one's directory,
    named in their config files (`init_from`, `run_dir`); flags still win."""
    cfg = tmp_path / "chain.toml"
    target = tmp_path / "chained"
    cfg.write_text(
        f'scenario = "straight"\ninit_from = "{finished}"\nrun_dir = "{target}"\n'
        "[train]\nnum_envs = 4\nunroll_length = 5\nnum_minibatches = 2\n"
        "num_epochs = 1\nnum_iterations = 1\n[network]\nhidden = [32, 32]\n"
    )
    train_cli.main(["--config", str(cfg), "--no-progress", "--backend", "mujoco"])
    record = json.loads((target / runner.INIT_FILE).read_text())
    assert record["source_iteration"] == 2
    assert record["critic"] == str(finished / "checkpoints" / "2")
    # The shipped chains name the straight recipe's run; the curve, its
    # committed policy (one command on a fresh clone).
    for name in ("terrain", "joystick"):
        text = (Path(train_cli.CONFIG_DIR) / f"{name}.toml").read_text()
        assert 'init_from = "runs/recipe-straight"' in text
    curve = train_cli._read_config("curve")["init_from"]
    repo = Path(train_cli.CONFIG_DIR).parent.parent
    assert curve == "results/recipe-S0" and (repo / curve / "policy.npz").is_file()
    assert (
        'run_dir = "runs/recipe-straight"' in (Path(train_cli.CONFIG_DIR) / "cpu.toml").read_text()
    )


def test_a_resumed_run_evaluates_itself_as_it_was_started_to(finished, tmp_path, monkeypatch):
    """The end-of-run evaluation a run was started with (a config file's
    final_eval_episodes, or --final-eval) is in config.json's run table, and a
    --resume without the flag does it too: a recipe run killed and resumed
    still ends with its verdict.  Then the evaluation itself: one episode at
    each end and the middle of the command range, summaries in RUN/eval/."""
    run_dir = tmp_path / "run"
    shutil.copytree(finished, run_dir)
    assert runner.load_run_info(run_dir) == {"final_eval_episodes": 0}  # TINY's --final-eval 0
    scenario, cfg = runner.load_config(run_dir)
    runner.save_config(run_dir, scenario, cfg, {"final_eval_episodes": 1})  # as if started so
    asked = []
    with monkeypatch.context() as m:
        m.setattr(train_cli, "_final_eval", lambda run, episodes: asked.append(episodes))
        train_cli.main(["--resume", str(run_dir), "--num_iterations", "3", "--no-progress"])
    assert asked == [1]
    assert runner.load_run_info(run_dir) == {"final_eval_episodes": 1}  # kept by the rewrite
    assert runner.load_config(run_dir)[1].num_iterations == 3

    train_cli._final_eval(run_dir, 1)
    summaries = sorted((run_dir / "eval").glob("*.json"))
    speeds = sorted(json.loads(p.read_text())["command"]["forward_speed"] for p in summaries)
    assert speeds == [0.5, 0.75, 1.0] and all("_n1_" in p.name for p in summaries)


def test_a_second_evaluation_in_one_process_reuses_the_compiled_rollout(finished, tmp_path):
    """The world's environment and its compiled rollout are kept for the
    process, the policy's parameters passed in: another policy of the same
    network is evaluated without compiling again, and still by its own
    parameters."""
    from quadteam import evaluate as ev

    other = tmp_path / "other"
    train_cli.main([*TINY, "--num_iterations", "1", "--run-dir", str(other)])
    ec = ev.EvalConfig(episodes=2, backend="mujoco")

    def speed(run):
        s = ev.evaluate(run, ec, video=False, trajectory=False, out_dir=tmp_path / "ev")
        return s["mean_forward_speed"]

    first = speed(finished)
    programs = {k: v[1] for k, v in ev._ROLLOUTS.items()}
    second = speed(other)
    assert {k: v[1] for k, v in ev._ROLLOUTS.items()} == programs  # the same objects, no new one
    assert second != first  # its own policy, not the compiled-in first one
    assert speed(finished) == first


# --- runs committed under results/ ----------------------------------------------


def _committed(finished, tmp_path, monkeypatch, policy: bool = True) -> Path:
    """``finished`` as a run committed under a repository's results/ (its
    MANIFEST.json beside), that repository's runs/ the scratch space."""

    results = tmp_path / "repo" / "results"
    run = results / "team-S0"
    shutil.copytree(finished, run, ignore=shutil.ignore_patterns("checkpoints", "tb", ".lock"))
    if not policy:
        (run / "policy.npz").unlink()
    (results / "MANIFEST.json").write_text("{}\n")
    monkeypatch.setattr(rundir, "COMMITTED_DIR", results)
    monkeypatch.setattr(rundir, "SCRATCH_DIR", tmp_path / "repo" / "runs" / "results")
    return run


def test_a_committed_run_is_evaluated_beside_it(finished, tmp_path, monkeypatch, capsys):
    """A newcomer's `train.evaluate results/RUN` rewrote a tracked summary of
    the same name; compare and export wrote into results/ too.  Now what they
    make of a committed run goes under runs/results/RUN unless --out says."""
    from quadteam import play
    from train import export as export_cli

    run = _committed(finished, tmp_path, monkeypatch)
    scratch = tmp_path / "repo" / "runs" / "results" / "team-S0"
    tracked = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    rollout = ["--episodes", "2", "--backend", "mujoco"]
    summary = evaluate_cli.main([str(run), *rollout, "--no-video"])
    assert Path(summary["out_dir"]) == scratch / "eval"
    assert "is committed: writing to" in capsys.readouterr().out
    sweep_cli.main([str(run), *rollout, "--payload-mass", "8", "--name", "grid"])
    assert (scratch / "sweep" / "grid.json").is_file() and any((scratch / "eval").glob("*.npz"))
    assert f"(--out {run} writes beside it)" in capsys.readouterr().out  # sweep's DIR: the run
    rows, _ = compare_cli.main([str(run), *rollout, "--out", str(tmp_path / "cmp" / "fig")])
    assert Path(rows[0]["eval_dir"]) == scratch / "eval"
    export_cli.main([str(run)])
    assert play.export_dir(run) == scratch / "onnx"
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == tracked
    # Asked for by name, the run's own eval/ is written.
    evaluate_cli.main([str(run), *rollout, "--no-video", "--out", str(run / "eval")])
    assert any((run / "eval").glob("*.json"))


def test_refused_evaluations_and_sweeps_leave_no_folder(finished, tmp_path, monkeypatch,
                                                        capsys):  # fmt: skip
    """`train.sweep runs/typo` said it was no run but left runs/typo/sweep/;
    a bad --scenario left an empty --out folder; a committed run without its
    policy was told to train to its end, after 20 s of building."""
    with pytest.raises(SystemExit, match="typo is not a run directory: it does not exist"):
        sweep_cli.main([str(tmp_path / "typo"), "--episodes", "1"])
    assert not (tmp_path / "typo").exists()
    with pytest.raises(SystemExit, match="error: .*curv"):
        evaluate_cli.main([str(finished), "--scenario", "curv", "--out", str(tmp_path / "x")])
    with pytest.raises(SystemExit, match="error: .*curv"):
        sweep_cli.main([str(finished), "--scenario", "curv", "--out", str(tmp_path / "y")])
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
    run = _committed(finished, tmp_path, monkeypatch, policy=False)
    capsys.readouterr()
    with pytest.raises(SystemExit, match="committed run keeps its summaries only"):
        evaluate_cli.main([str(run), "--episodes", "1"])
    assert "evaluating" not in capsys.readouterr().out  # said before any building


def test_metrics_lines_keep_every_float32_and_every_wall_clock():
    """A metrics line writes float32 values in their shortest decimal and
    loses none of them; a float that is no float32 keeps all its digits."""
    rng = np.random.default_rng(0)
    drawn = rng.standard_normal(200) * 10.0 ** rng.integers(-8, 8, 200)
    single = [float(v) for v in drawn.astype(np.float32)]
    row = {"iteration": 7, "loss/total": single[0], "hist": single,
           "perf/wall_s": 6617.470123456789, "nan": float("nan"), "flag": True,
           "huge": 1e300, "inf": float("inf")}  # fmt: skip
    line = rundir.metrics_line(row)
    back = json.loads(line)
    assert back["iteration"] == 7 and back["flag"] is True and np.isnan(back["nan"])
    np.testing.assert_array_equal(np.float32(back["hist"]), np.float32(single))
    assert back["perf/wall_s"] == 6617.470123456789
    assert back["huge"] == 1e300 and back["inf"] == float("inf")
    assert len(line) < 0.7 * len(json.dumps(row))  # what the shortest decimals save
