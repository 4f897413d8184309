"""A run directory survives kills, Ctrl-C, two writers and torn files.

Real training processes (``python -m train.train``) are killed, interrupted
and raced here, on the smallest run that still trains: the straight
scenario on MuJoCo C, four environments, a 32x32 network.
"""

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from quadteam import results
from quadteam.evaluate import _tag
from quadteam.fileio import atomic_path, atomic_savez_compressed, atomic_write_text
from quadteam.ppo import runner
from train import train as train_cli

ROOT = Path(__file__).resolve().parent.parent
TINY = [
    "--config", "cpu", "--scenario", "straight", "--backend", "mujoco",
    "--num_envs", "4", "--unroll_length", "5", "--num_minibatches", "2", "--num_epochs", "1",
    "--hidden", "32,32", "--no-progress", "--final-eval", "0", "--std_anneal_to", "0",
]  # fmt: skip
ENV = {
    **os.environ,
    "PYTHONPATH": str(ROOT),
    "XLA_FLAGS": os.environ["XLA_FLAGS"],  # the suite's (conftest.py)
}


def _start(*args) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "train.train", *args],
        cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def _sigkill(proc: subprocess.Popen) -> None:
    """SIGKILL now (no handler runs), then reap the process and its pipes."""
    try:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        proc.kill()
        proc.communicate()


# Only a guard against a hung child, far past what a loaded 2-core machine
# takes: no test here measures how fast anything is.
HANG_S = 1800.0


def _wait_for(cond, proc: subprocess.Popen, timeout: float = HANG_S, poll: float = 0.02):
    end = time.monotonic() + timeout
    while not cond():
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"training exited early ({proc.returncode}):\n{out}\n{err}")
        if time.monotonic() > end:
            proc.kill()
            pytest.fail("training did not get there in time")
        time.sleep(poll)


def _iterations(run_dir: Path) -> list[int]:
    return [r["iteration"] for r in runner.read_metrics(run_dir)]


def _checkpoints(run_dir: Path) -> list[int]:
    d = run_dir / "checkpoints"
    return sorted(int(p.name) for p in d.iterdir() if p.name.isdigit()) if d.is_dir() else []


def _assert_policy_loads(run_dir: Path) -> None:
    with np.load(run_dir / "policy.npz") as f:
        assert "normalizer/mean" in f.files
        for k in f.files:
            f[k]  # every member decompresses


# The helper alone, without the package (whose import brings in JAX): a quick child.
CHILD = """
import importlib.util, sys, numpy as np
spec = importlib.util.spec_from_file_location("fileio", sys.argv[2])
fileio = importlib.util.module_from_spec(spec)
spec.loader.exec_module(fileio)
atomic_savez_compressed = fileio.atomic_savez_compressed
path = sys.argv[1]
print("ready", flush=True)
i = 1
while True:
    atomic_savez_compressed(path, a=np.random.default_rng(i).random(1_500_000), version=i)
    i += 1
"""


def test_atomic_write_keeps_the_previous_file_under_sigkill(tmp_path):
    """A child rewrites a large .npz in a loop and is SIGKILLed at random moments."""
    path = tmp_path / "policy.npz"
    atomic_savez_compressed(path, a=np.zeros(3), version=0)
    rng = random.Random(0)
    mid_write = 0
    for _ in range(8):
        child = subprocess.Popen(
            [sys.executable, "-c", CHILD, str(path), str(ROOT / "quadteam" / "fileio.py")],
            cwd=ROOT,
            env=ENV,
            stdout=subprocess.PIPE,
        )
        while (line := child.stdout.readline()) and line.strip() != b"ready":
            pass  # import chatter
        assert line.strip() == b"ready"
        time.sleep(rng.uniform(0.05, 0.6))
        child.send_signal(signal.SIGKILL)
        child.wait()
        with np.load(path) as f:  # always whole: the old version or a new one
            v = int(f["version"])
            if v:
                np.testing.assert_array_equal(f["a"], np.random.default_rng(v).random(1_500_000))
        strays = list(tmp_path.glob(".policy.npz.*.tmp"))
        mid_write += bool(strays)  # killed while writing: the temporary file is left
        for s in strays:
            s.unlink()
    assert mid_write > 0, "no kill landed during a write; the test proved nothing"
    assert [p.name for p in tmp_path.iterdir()] == ["policy.npz"]


def test_atomic_text_replaces_whole(tmp_path):
    path = tmp_path / "config.json"
    atomic_write_text(path, "old\n")
    atomic_write_text(path, "new\n")
    assert path.read_text() == "new\n"
    assert [p.name for p in tmp_path.iterdir()] == ["config.json"]
    with pytest.raises(RuntimeError):  # a failed write leaves the old file, no temp
        with atomic_path(path) as tmp:
            tmp.write_text("half")
            raise RuntimeError("disk full")
    assert path.read_text() == "new\n"
    assert [p.name for p in tmp_path.iterdir()] == ["config.json"]


def test_second_writer_is_refused_then_kill_and_resume_has_no_duplicate_rows(tmp_path):
    run_dir = tmp_path / "run"
    proc = _start(*TINY, "--num_iterations", "100000", "--checkpoint_every", "20",
                  "--run-dir", str(run_dir))  # fmt: skip
    try:
        _wait_for(lambda: (run_dir / "config.json").exists(), proc)
        config_before = (run_dir / "config.json").stat().st_mtime_ns
        for argv in (
            [*TINY, "--num_iterations", "3", "--run-dir", str(run_dir)],
            ["--resume", str(run_dir), "--no-progress"],
        ):
            with pytest.raises(SystemExit, match=r"error: .*run.* is in use by another training"):
                train_cli.main(argv)
        assert (run_dir / "config.json").stat().st_mtime_ns == config_before  # untouched
        # Killed between checkpoints: metrics.jsonl holds rows past the latest one.
        # Past checkpoint 20, well before 40 (0.3 s at most from here).
        _wait_for(lambda: _checkpoints(run_dir) and max(_iterations(run_dir) or [0]) >= 23, proc)
        time.sleep(random.Random(1).uniform(0, 0.3))
    finally:
        _sigkill(proc)
    latest = _checkpoints(run_dir)[-1]
    before = _iterations(run_dir)
    assert max(before) > latest, (before, latest)
    _assert_policy_loads(run_dir)
    # Resuming needs no clean-up: the kernel dropped the dead run's lock.
    train_cli.main(["--resume", str(run_dir), "--num_iterations", str(latest + 3), "--no-progress"])
    after = _iterations(run_dir)
    assert after == list(range(1, latest + 4)), after


SIGNALS = {"SIGINT": signal.SIGINT, "SIGTERM": signal.SIGTERM}


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    """One training per signal, run side by side (their start-up is most of the time)."""
    root = tmp_path_factory.mktemp("signals")
    procs = {
        name: (
            _start(
                *TINY,
                "--num_iterations",
                "100000",
                "--checkpoint_every",
                "100000",
                "--run-dir",
                str(root / name),
            ),  # fmt: skip
            root / name,
        )
        for name in SIGNALS
    }
    done = {}
    try:
        for name, (proc, run_dir) in procs.items():
            _wait_for(lambda run_dir=run_dir: len(_iterations(run_dir)) >= 3, proc)
            proc.send_signal(SIGNALS[name])
        for name, (proc, run_dir) in procs.items():
            out, err = proc.communicate(timeout=HANG_S)
            done[name] = (proc.returncode, out, err, run_dir)
    finally:
        for proc, _ in procs.values():
            proc.kill()
    return done


@pytest.mark.parametrize("name", list(SIGNALS))
def test_a_signal_stops_with_a_checkpoint_and_the_resume_command(interrupted, name):
    returncode, out, err, run_dir = interrupted[name]
    assert returncode == 128 + SIGNALS[name], (returncode, out, err)
    assert "Traceback" not in err, err
    stopped = _iterations(run_dir)[-1]
    assert _checkpoints(run_dir) == [stopped], (out, err)  # none before: checkpoint_every is huge
    assert f"python -m train.train --resume {run_dir}" in err
    assert f"checkpoint {stopped}" in err
    _assert_policy_loads(run_dir)
    # The directory is free again.
    runner.claim(run_dir).close()


def test_signal_handlers_are_restored(tmp_path):
    """In-process: the handlers in place before training are back after it."""
    sentinel = lambda signum, frame: None  # noqa: E731
    previous = signal.signal(signal.SIGTERM, sentinel)
    try:
        with runner._StopOnSignal() as stop:
            assert signal.getsignal(signal.SIGTERM) == stop._handle
        assert signal.getsignal(signal.SIGTERM) is sentinel
    finally:
        signal.signal(signal.SIGTERM, previous)


def test_a_torn_last_metrics_line_is_skipped(tmp_path):
    rows = [{"iteration": 1, "env_steps": 20}, {"iteration": 2, "env_steps": 40}]
    text = "".join(json.dumps(r) + "\n" for r in rows)
    (tmp_path / "metrics.jsonl").write_text(text + '{"iteration": 3, "env_st')
    m = results.load_metrics(tmp_path)
    np.testing.assert_array_equal(m["iteration"], [1, 2])
    assert runner.read_metrics(tmp_path) == rows
    runner.truncate_metrics(tmp_path, 1)  # as a resume from checkpoint 1 does
    assert (tmp_path / "metrics.jsonl").read_text() == json.dumps(rows[0]) + "\n"
    # Only the last line can be torn: a bad line before it is damage, and said so.
    (tmp_path / "metrics.jsonl").write_text('{"iter\n' + text)
    with pytest.raises(ValueError, match="line 1"):
        results.load_metrics(tmp_path)


def test_gzipped_metrics_read_alike_and_a_resume_unpacks_them(three_checkpoints, tmp_path):
    import gzip
    import shutil

    run_dir = tmp_path / "run"
    shutil.copytree(three_checkpoints, run_dir)
    plain = run_dir / "metrics.jsonl"
    rows, loaded = runner.read_metrics(run_dir), results.load_metrics(run_dir)
    (run_dir / "metrics.jsonl.gz").write_bytes(gzip.compress(plain.read_bytes()))
    with pytest.raises(ValueError, match="both metrics.jsonl and metrics.jsonl.gz"):
        runner.read_metrics(run_dir)  # two copies could disagree: neither is picked silently
    plain.unlink()  # a finished run as kept in the repository
    assert runner.read_metrics(run_dir) == rows
    assert results.load_metrics(run_dir).keys() == loaded.keys()
    np.testing.assert_array_equal(results.load_metrics(run_dir)["env_steps"], loaded["env_steps"])
    with pytest.raises(SystemExit, match=r"already holds a run \(metrics.jsonl.gz\)"):
        train_cli.main([*TINY, "--num_iterations", "1", "--run-dir", str(run_dir)])
    train_cli.main(["--resume", str(run_dir), "--num_iterations", "4", "--no-progress"])
    assert not (run_dir / "metrics.jsonl.gz").exists()  # unpacked, then appended to
    assert [r["env_steps"] for r in runner.read_metrics(run_dir)] == [20 * i for i in range(1, 5)]


def _damaged_gzip(how: str) -> bytes:
    import gzip

    data = bytearray(gzip.compress(b"".join(b'{"iteration": %d}\n' % i for i in range(200))))
    if how == "header":
        return b"not gzip at all"
    if how == "truncated":
        return bytes(data[: len(data) // 2])
    data[len(data) // 2] ^= 0xFF  # inside the deflate stream: zlib's own error
    return bytes(data)


@pytest.mark.parametrize("how", ["header", "truncated", "flipped"])
def test_a_damaged_gzipped_metrics_file_is_named(tmp_path, how):
    (tmp_path / "metrics.jsonl.gz").write_bytes(_damaged_gzip(how))
    with pytest.raises(ValueError, match="metrics.jsonl.gz: not readable as gzipped"):
        results.load_metrics(tmp_path)


def test_a_resume_killed_while_unpacking_resumes_and_differing_copies_refuse_it(
    three_checkpoints, tmp_path
):
    import gzip
    import shutil

    run_dir = tmp_path / "run"
    shutil.copytree(three_checkpoints, run_dir)
    plain = run_dir / "metrics.jsonl"
    lines = plain.read_text().splitlines(keepends=True)
    (run_dir / "metrics.jsonl.gz").write_bytes(gzip.compress("".join(lines).encode()))
    before = (run_dir / "config.json").read_text()
    plain.write_text(lines[1])  # not a prefix of the archive: which to keep is the user's call
    with pytest.raises(SystemExit, match="both metrics.jsonl and metrics.jsonl.gz and they differ"):
        train_cli.main(["--resume", str(run_dir), "--num_iterations", "4", "--no-progress"])
    assert (run_dir / "config.json").read_text() == before  # refused before anything was written
    plain.write_text("".join(lines[:2]))  # unpacked to checkpoint 2, killed before the archive went
    train_cli.main(["--resume", str(run_dir), "--num_iterations", "4", "--no-progress"])
    assert not (run_dir / "metrics.jsonl.gz").exists()
    assert [r["env_steps"] for r in runner.read_metrics(run_dir)] == [20 * i for i in range(1, 5)]


def test_a_fresh_run_refuses_a_directory_with_only_checkpoints(tmp_path):
    run_dir = tmp_path / "run"
    (run_dir / "checkpoints" / "7").mkdir(parents=True)
    with pytest.raises(SystemExit, match=r"error: .*already holds a run \(checkpoints/\)"):
        train_cli.main([*TINY, "--num_iterations", "1", "--run-dir", str(run_dir)])
    assert not (run_dir / "config.json").exists()  # refused before writing anything


@pytest.mark.parametrize(
    "text, value",
    [("1", True), ("0", False), ("true", True), ("False", False), ("YES", True),
     ("no", False), ("On", True), ("off", False)],
)  # fmt: skip
def test_boolean_flags_take_the_usual_spellings(text, value):
    parser = train_cli.build_parser()
    args = parser.parse_args(["--normalize_observations", text, "--random_initial_step", text])
    assert args.normalize_observations is value and args.random_initial_step is value


@pytest.mark.parametrize("flag", ["--normalize_observations", "--random_initial_step"])
@pytest.mark.parametrize("text", ["maybe", "2", "", "tru"])
def test_other_boolean_spellings_are_refused_by_name(flag, text, capsys):
    with pytest.raises(SystemExit):
        train_cli.build_parser().parse_args([flag, text])
    err = capsys.readouterr().err
    # argparse names the flag by both its spellings (--random-initial-step/--random_initial_step)
    assert f"argument {flag.replace('_', '-')}/{flag}" in err and "not a boolean" in err


def test_evaluations_with_another_seed_or_episode_count_are_kept_apart():
    summary = {
        "scenario": "straight", "payload_mass": 8.0, "zscale": 0.0, "backend": "mujoco",
        "deterministic": True, "episodes": 16, "seed": 0,
        "command": {"forward_speed": 0.75, "yaw_rate": 0.0},
    }  # fmt: skip
    tags = {
        _tag(summary),
        _tag({**summary, "seed": 1}),
        _tag({**summary, "episodes": 4}),
        _tag({**summary, "deterministic": False}),
    }
    assert len(tags) == 4


# --- damaged checkpoints ---------------------------------------------------


def _largest_data_file(step_dir: Path) -> Path:
    files = [p for p in step_dir.rglob("*") if p.is_file() and p.name != "quadteam.sha256.json"]
    return max(files, key=lambda p: p.stat().st_size)


@pytest.fixture(scope="module")
def three_checkpoints(tmp_path_factory):
    """A tiny run with checkpoints 1, 2 and 3, copied fresh for each test."""
    run_dir = tmp_path_factory.mktemp("ckpt") / "run"
    train_cli.main([*TINY, "--num_iterations", "3", "--checkpoint_every", "1",
                    "--run-dir", str(run_dir)])  # fmt: skip
    assert _checkpoints(run_dir) == [1, 2, 3]
    return run_dir


@pytest.mark.parametrize("damage", ["truncate", "flip"])
def test_a_damaged_checkpoint_is_set_aside_and_the_run_resumes_from_an_intact_one(
    three_checkpoints, tmp_path, damage, capsys
):
    import shutil

    run_dir = tmp_path / "run"
    shutil.copytree(three_checkpoints, run_dir)
    victim = _largest_data_file(run_dir / "checkpoints" / "3")
    data = bytearray(victim.read_bytes())
    if damage == "truncate":
        victim.write_bytes(data[: len(data) // 2])
    else:
        data[len(data) // 2] ^= 0x10
        victim.write_bytes(bytes(data))
    train_cli.main(["--resume", str(run_dir), "--num_iterations", "4", "--no-progress"])
    out = capsys.readouterr().out
    assert "warning: checkpoint 3 is damaged" in out, out
    assert "does not match its SHA-256" in out, out
    assert (run_dir / "checkpoints-damaged" / "3").is_dir()  # kept, not deleted
    # Resumed from 2: iterations 3 and 4 were trained again, each logged once.
    assert _iterations(run_dir) == [1, 2, 3, 4]
    assert _checkpoints(run_dir)[-1] == 4
    _assert_policy_loads(run_dir)


def test_intact_checkpoints_verify_and_carry_a_digest_of_every_file(three_checkpoints):
    from quadteam.ppo import checkpoint

    for step in (1, 2, 3):
        step_dir = three_checkpoints / "checkpoints" / str(step)
        assert checkpoint.verify(step_dir) is None
        recorded = json.loads((step_dir / checkpoint.DIGEST_FILE).read_text())
        assert set(recorded) == set(checkpoint.digests(step_dir)) and len(recorded) > 3


# --- resume with changed flags ---------------------------------------------


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--num_envs", "8"], "--num_envs 8 cannot change on --resume .*num_envs=4"),
        (["--unroll_length", "10"], "--unroll_length 10 cannot change"),
        (["--layout", "centralized"], "--layout centralized cannot change"),
        (["--policy", "centralized"], "--layout centralized cannot change"),
        (["--seed", "3"], "--seed 3 cannot change"),
        (["--env", "payload_mass=10"], "--env cannot change on --resume"),
        (["--scenario", "curve"], "--scenario cannot change"),
        (["--hidden", "64,64"], "--hidden cannot change"),
        (["--config", "gpu"], "--config cannot change"),
        (["--init-std", "0.3"], "--init-std cannot change"),
    ],
)
def test_resume_refuses_a_change_it_cannot_apply_naming_it(three_checkpoints, flags, message):
    before = (three_checkpoints / "config.json").read_text()
    with pytest.raises(SystemExit, match=f"error: {message}"):
        train_cli.main(["--resume", str(three_checkpoints), *flags, "--no-progress"])
    assert (three_checkpoints / "config.json").read_text() == before


def test_resume_applies_a_safe_change_and_records_it(three_checkpoints, tmp_path, capsys):
    import shutil

    run_dir = tmp_path / "run"
    shutil.copytree(three_checkpoints, run_dir)
    # --num_envs as recorded is no change: accepted.
    argv = ["--resume", str(run_dir), "--num_iterations", "4", "--learning_rate", "1e-4"]
    train_cli.main([*argv, "--num_envs", "4", "--no-progress"])
    assert "resume: learning_rate changes to 0.0001" in capsys.readouterr().out
    cfg = json.loads((run_dir / "config.json").read_text())["train"]
    assert cfg["learning_rate"] == 1e-4 and cfg["num_iterations"] == 4
    rows = runner.read_metrics(run_dir)
    assert [r["env_steps"] for r in rows] == [20 * i for i in range(1, 5)]


# --- messages --------------------------------------------------------------


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--learning_rate", "-1e-3"], "learning_rate=-0.001 must be positive"),
        (["--hidden", "128,abc"], "--hidden '128,abc': expected layer widths"),
        (["--num_envs", "6", "--unroll_length", "5", "--num_minibatches", "4"],
         "num_minibatches=4 must divide num_envs x unroll_length = 30"),
        (["--env", "payload_mass=heavy"], "scene.payload_mass='heavy' must be a finite number"),
        (["--env", "forward_speed=1"], "command.forward_speed=1 must be a list of 2"),
        (["--env", "num_agents=2.5"], "scene.num_agents=2.5 must be an integer"),
        (["--env", "payload_size=4,4"], r"scene.payload_size=\(4, 4\) must be a list of 3"),
        (["--config", "train"], "--config train: no such config file"),
    ],
)  # fmt: skip
def test_bad_command_lines_end_in_one_line_naming_the_value(tmp_path, argv, message):
    run_dir = tmp_path / "run"
    with pytest.raises(SystemExit, match=f"error: {message}"):
        train_cli.main([*TINY, *argv, "--num_iterations", "1", "--run-dir", str(run_dir)])
    assert not run_dir.exists()  # refused before the directory is made


def test_a_config_toml_with_a_mistyped_value_is_refused_by_name(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[train]\nnum_envs = "four"\n')
    with pytest.raises(SystemExit, match="error: num_envs='four' must be an integer"):
        train_cli.main(["--config", str(bad), "--run-dir", str(tmp_path / "run")])
    bad.write_text("[train\n")
    with pytest.raises(SystemExit, match=f"error: --config {bad}: not valid TOML"):
        train_cli.main(["--config", str(bad), "--run-dir", str(tmp_path / "run")])


def test_a_broken_config_json_is_named(tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "config.json").write_text('{"scenario": {')
    with pytest.raises(SystemExit, match=r"error: .*config.json is not a usable run config"):
        train_cli.main(["--resume", str(run_dir)])


# --- the reward library ----------------------------------------------------


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda r, jp: r.vertex_track(jp.zeros((4, 2)), jp.zeros((4, 1)), 1.0), "vertex_track"),
        (lambda r, jp: r.linear_velocity(jp.zeros((4, 3)), jp.zeros((4, 3)), 1.0),
         "linear_velocity"),
        (lambda r, jp: r.height(jp.zeros(4), jp.zeros((4, 1)), 1.0), "height"),
        (lambda r, jp: r.yaw_align(jp.zeros(4), jp.zeros(4), 1.0), "yaw_align"),
        (lambda r, jp: r.yaw_rate(jp.zeros(2), jp.zeros(12), 1.0), "yaw_rate"),
        (lambda r, jp: r.angle_adjust(jp.zeros(()), 1.0), "angle_adjust"),
        (lambda r, jp: r.slip(jp.zeros((4, 4, 3)), jp.zeros((4, 1))), "slip"),
        (lambda r, jp: r.foot_clearance(jp.zeros((4, 4)), jp.zeros(4), jp.zeros((4, 4, 3))),
         "foot_clearance"),
    ],
)  # fmt: skip
def test_reward_terms_refuse_mismatched_shapes_by_name(call, message):
    import jax.numpy as jp

    from quadteam import rewards

    with pytest.raises(ValueError, match=f"rewards.{message}"):
        call(rewards, jp)


def test_reward_gradients_are_finite_at_zero_error():
    import jax
    import jax.numpy as jp

    from quadteam import rewards

    z2, z = jp.zeros((4, 2)), jp.zeros(12)
    grads = [
        jax.grad(lambda x: rewards.vertex_track(x, z2, 1.0).sum())(z2),
        jax.grad(lambda x: rewards.linear_velocity(x, z2, 1.0).sum())(z2),
        jax.grad(lambda x: rewards.yaw_rate(jp.zeros(()), x, 1.0))(z),
        jax.grad(lambda x: rewards.angle_adjust(x, 1.0))(z),
        jax.grad(lambda v: rewards.slip(v, jp.ones((4, 4))))(jp.zeros((4, 4, 3))),
    ]
    assert all(bool(jp.all(jp.isfinite(g))) for g in grads)
    x = jp.array([[3.0, 4.0]] * 4)  # away from zero the norm is the norm
    assert jp.allclose(rewards.safe_norm(x), 5.0)


def test_sigkill_during_a_checkpoint_save_resumes_from_the_previous_one(tmp_path):
    run_dir = tmp_path / "run"
    ckpt = run_dir / "checkpoints"
    proc = _start(*TINY, "--num_iterations", "100000", "--checkpoint_every", "1",
                  "--keep_checkpoints", "2", "--run-dir", str(run_dir))  # fmt: skip

    def saving() -> bool:  # orbax writes into a temporary directory, then renames it
        try:
            return any("tmp" in p.name for p in ckpt.iterdir()) and len(_checkpoints(run_dir)) > 1
        except FileNotFoundError:
            return False

    try:
        _wait_for(saving, proc, poll=0.001)
    finally:
        _sigkill(proc)
    latest = _checkpoints(run_dir)[-1]
    train_cli.main(["--resume", str(run_dir), "--num_iterations", str(latest + 2), "--no-progress"])
    assert _iterations(run_dir) == list(range(1, latest + 3))
    _assert_policy_loads(run_dir)


def test_a_second_run_in_one_process_reuses_the_compiled_iteration(tmp_path):
    """The CLI keeps the environment of an equal config and the runner the
    compiled iteration of the same program for it: a second in-process run
    (a notebook, a chain, this suite) does not compile again.  (That the
    reused program computes the same is test_runner's resumed-equals-whole.)"""
    from quadteam.ppo import runner

    train_cli.main([*TINY, "--num_iterations", "1", "--run-dir", str(tmp_path / "a")])
    before = dict(runner._COMPILED)
    train_cli.main([*TINY, "--num_iterations", "2", "--run-dir", str(tmp_path / "b")])
    assert runner._COMPILED.keys() == before.keys()
    assert all(runner._COMPILED[k][1] is before[k][1] for k in before)
    # Another program (a wider network) is compiled anew.
    train_cli.main([*TINY, "--hidden", "16,16", "--num_iterations", "1",
                    "--run-dir", str(tmp_path / "c")])  # fmt: skip
    assert len(runner._COMPILED.keys() - before.keys()) == 1
