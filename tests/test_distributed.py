"""Training over several processes (quadteam.distributed): two processes on this
machine, one CPU device each, against one process of two devices."""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from quadteam import distributed
from quadteam.ppo import runner

ROOT = Path(__file__).resolve().parent.parent
# The real team (MuJoCo C, whose host callback must see each process's own
# share of the batch), as small as a run goes: 2 environments, 4 steps.
TINY = ["--config", "quick", "--num-envs", "2", "--unroll-length", "4", "--num-minibatches", "2",
        "--checkpoint-every", "1", "--final-eval", "0", "--no-progress"]  # fmt: skip


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _env(devices: int = 1) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT)  # this checkout's quadteam, wherever the venv points
    if devices > 1:
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") +
                            f" --xla_force_host_platform_device_count={devices}")  # fmt: skip
    return env


def _train(*args) -> list[str]:
    """The command of a new tiny run, or of a resume (which keeps the run's config)."""
    start = ["--no-progress"] if "--resume" in args else TINY
    return [sys.executable, "-m", "train.train", *start, *map(str, args)]


def _start_pair(args, port: int, log_dir: Path) -> list[tuple[subprocess.Popen, Path]]:
    procs = []
    for i in range(2):
        log = log_dir / f"process{i}.log"
        cmd = _train(*args, "--coordinator", f"localhost:{port}", "--num-processes", 2,
                     "--process-id", i, "--heartbeat-timeout", 30)  # fmt: skip
        with log.open("w") as f:
            procs.append((subprocess.Popen(cmd, cwd=ROOT, env=_env(), stdout=f,
                                           stderr=subprocess.STDOUT), log))  # fmt: skip
    return procs


def _wait_all(procs, limit_s: float = 900) -> list[str]:
    """Each process's output once all have ended (the limit only guards a hang)."""
    out = []
    for p, log in procs:
        try:
            p.wait(timeout=limit_s)
        except subprocess.TimeoutExpired:
            for q, _ in procs:
                q.kill()
            pytest.fail(f"a process hung:\n{log.read_text()[-3000:]}")
        out.append(log.read_text())
    for (p, _), text in zip(procs, out, strict=True):
        assert p.returncode == 0, text[-3000:]
    return out


def _wait_for_a_checkpoint(run: Path, procs) -> None:
    """Until the pair's run holds an intact checkpoint (one to keep)."""
    while runner.latest_intact_checkpoint(run) is None:
        if any(p.poll() is not None for p, _ in procs):
            pytest.fail("a process ended early:\n" +
                        "\n".join(log.read_text()[-2000:] for _, log in procs))  # fmt: skip
        time.sleep(0.5)


def _policy(run_dir: Path) -> dict:
    with np.load(run_dir / "policy.npz") as z:
        return {k: z[k] for k in z.files}


@pytest.mark.slow
def test_two_processes_train_as_one_process_of_two_devices(tmp_path):
    """Two processes (one device each) train two iterations: the same parameters
    and metrics (identical when measured; 1e-6 allowed) as one process of two
    devices; process 0 alone writes and prints.  (A stopped two-process run
    resumed on two processes also ended identical, by hand: lab log 20; the
    suite leaves that pair of launches out for its time on CI.)"""
    two, one = tmp_path / "two", tmp_path / "one"
    # All three processes at once: each spends much of its time starting up
    # on one core, so side by side the test takes about half as long.
    pair = _start_pair(["--run-dir", two, "--num-iterations", 2], _free_port(), tmp_path)
    with (tmp_path / "alone.log").open("w") as f:
        cmd = _train("--run-dir", one, "--num-iterations", 2)
        alone = subprocess.Popen(cmd, cwd=ROOT, env=_env(devices=2), stdout=f,
                                 stderr=subprocess.STDOUT)  # fmt: skip
    first = _wait_all([*pair, (alone, tmp_path / "alone.log")])
    assert "process 1 of 2" in first[1] and "run directory" not in first[1]
    assert "run directory" in first[0]

    a, b = _policy(two), _policy(one)
    assert int(a["iteration"]) == int(b["iteration"]) == 2
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-6, err_msg=k)
    # One metrics writer: a line per iteration, the numbers of the one-process run.
    rows = [[json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()]
            for d in (two, one)]  # fmt: skip
    assert [r["iteration"] for r in rows[0]] == [1, 2]
    for ra, rb in zip(*rows, strict=True):
        for k in ("reward/total", "loss/total", "payload/forward_speed"):
            assert ra[k] == pytest.approx(rb[k], abs=1e-6), k
    assert sorted(p.name for p in (two / "checkpoints").iterdir()) == ["1", "2"]


@pytest.mark.slow
def test_a_killed_process_stops_the_other_with_one_line(tmp_path):
    """SIGKILL on process 1 mid-run: process 0 does not wait on it forever; it
    stops with one line saying what is gone and what it keeps, and its
    checkpoints resume."""
    run = tmp_path / "run"
    procs = _start_pair(["--run-dir", run, "--num-iterations", 100000], _free_port(), tmp_path)
    try:
        _wait_for_a_checkpoint(run, procs)
        procs[1][0].send_signal(signal.SIGKILL)
        survivor, log = procs[0]
        survivor.wait(timeout=600)  # a guard against a hang, far above the seconds it takes
    finally:
        for p, _ in procs:
            if p.poll() is None:
                p.kill()
    text = log.read_text()
    assert survivor.returncode not in (0, None), text[-3000:]
    line = next((ln for ln in text.splitlines() if ln.startswith("error: ")), None)
    assert line is not None, text[-3000:]
    assert "another process of this distributed run is gone" in line, line
    assert f"resume with --resume {run}" in line
    assert "Traceback" not in text
    # What it keeps is whole: the newest checkpoint passes its digests.
    assert runner.latest_intact_checkpoint(run) is not None


@pytest.mark.slow
def test_a_full_disk_on_process_0_stops_both_with_its_line(tmp_path):
    """Process 0 alone writes: when its disk fills mid-run, the other process
    stops too, with process 0's line (what failed, what is kept), not as a
    peer gone."""
    from test_faults_files import _fill, _tmpfs

    with _tmpfs(tmp_path / "small", "8m") as disk:
        run = disk / "run"
        args = ["--run-dir", run, "--num-iterations", 100000, "--hidden", "32,32"]
        procs = _start_pair(args, _free_port(), tmp_path)
        try:
            _wait_for_a_checkpoint(run, procs)
            _fill(disk)
            for p, _ in procs:
                p.wait(timeout=600)  # a guard against a hang, far above the seconds it takes
        finally:
            for p, _ in procs:
                if p.poll() is None:
                    p.kill()
        errors = _error_lines(procs)
        assert errors[0].startswith("error: could not write"), errors
        assert "No space left on device" in errors[0] and "Kept: checkpoint" in errors[0]
        assert errors[1] == errors[0].replace("error: ", "error: process 0 ", 1), errors


@pytest.mark.slow
def test_a_run_process_0_cannot_claim_stops_both_at_once_with_its_line(tmp_path):
    """Process 0 alone claims the run directory: where another training holds
    it, the other process stops too, with process 0's line, not later (once it
    has built and compiled) as a peer gone."""
    from quadteam import rundir

    run = tmp_path / "run"
    held = rundir.claim(run)  # another training's, in this test's process
    procs = []
    try:
        procs = _start_pair(["--run-dir", run, "--num-iterations", 2], _free_port(), tmp_path)
        for p, _ in procs:
            p.wait(timeout=600)  # a guard against a hang, far above the seconds it takes
    finally:
        held.close()
        for p, _ in procs:
            if p.poll() is None:
                p.kill()
    errors = _error_lines(procs)
    assert errors[0] == (f"error: {run} is in use by another training (pid {os.getpid()}); "
                         "wait for it or choose another --run-dir"), errors  # fmt: skip
    assert errors[1] == errors[0].replace("error: ", "error: process 0 ", 1), errors
    assert sorted(p.name for p in run.iterdir()) == [rundir.LOCK_FILE]  # nothing written


def _error_lines(procs) -> list[str]:
    """Each ended process's ``error:`` line; each failed, with no traceback."""
    texts = [log.read_text() for _, log in procs]
    for (p, _), text in zip(procs, texts, strict=True):
        assert p.returncode not in (0, None), text[-3000:]
        assert "Traceback" not in text, text[-3000:]
    return [next((ln for ln in t.splitlines() if ln.startswith("error: ")), t[-2000:])
            for t in texts]  # fmt: skip


def test_flags_out_of_range_are_refused_before_jax_starts():
    from train import train

    for flags, match in [
        (["--num-processes", "2", "--process-id", "2"], "below --num-processes 2"),
        (["--num-processes", "0"], "at least 1"),
        (["--process-id", "-1"], ">= 0"),
        (["--coordinator", "nohost"], "HOST:PORT"),
        (["--heartbeat-timeout", "0"], "at least 1 second"),
    ]:
        with pytest.raises(SystemExit, match=match):
            train.main(["--config", "quick", *flags])


def test_a_process_knows_it_is_one_of_several():
    assert not distributed.wanted(False, {})
    assert distributed.wanted(True, {})
    assert distributed.wanted(False, {"JAX_COORDINATOR_ADDRESS": "10.0.0.1:1234"})
    # srun with several tasks, not an allocation's one-task shell
    assert distributed.wanted(False, {"SLURM_STEP_ID": "0", "SLURM_STEP_NUM_TASKS": "4"})
    assert not distributed.wanted(False, {"SLURM_STEP_ID": "0", "SLURM_STEP_NUM_TASKS": "1"})
    assert not distributed.wanted(False, {"SLURM_NTASKS": "4"})


def test_alone_the_collectives_are_the_values_themselves():
    assert distributed.any_process(True) is True
    assert distributed.any_process(False, True) == (False, True)
    assert distributed.broadcast_text("runs/x") == "runs/x"
    distributed.check_same("the config", "anything")  # nothing to disagree with
    tree = distributed.to_host({"a": np.arange(3.0)})
    assert isinstance(tree["a"], np.ndarray)


def test_importing_the_training_command_starts_no_jax_backend():
    """jax.distributed.initialize must come before JAX starts a backend: the
    command's imports may not start one (a default argument that resolved
    the physics did)."""
    code = ("import jax._src.xla_bridge as xb\n"
            "import train.train\n"
            "assert not xb._backends, 'a JAX backend started at import'\n")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=_env(),
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]


def test_a_collective_that_fails_before_training_is_one_line():
    """A peer gone while the processes compare their configs (or share the run's
    name) ends in one line, not JAX's many; a disagreement in its own line."""
    import jax

    from train import train

    def gone(*_):
        raise jax.errors.JaxRuntimeError("UNAVAILABLE: Connection closed by peer\n  at ...")

    def differ(*_):
        raise RuntimeError("the processes disagree on the run's config: process(es) [1] ...")

    with pytest.raises(SystemExit) as e:
        train._before_training(gone, "the run's config", "x")
    assert str(e.value) == (
        "error: another process of this distributed run is gone, or failed (UNAVAILABLE: "
        "Connection closed by peer; its own log says why); nothing was trained"
    )
    with pytest.raises(SystemExit, match=r"^error: the processes disagree on the run's config"):
        train._before_training(differ)

    def gloo(*_):  # gloo's allgather inside a jitted program, a peer killed (jax 0.10)
        raise ValueError("UNKNOWN: Gloo AllGather failed: [external/gloo/gloo/transport/"
                         "tcp/pair.cc:538] Read error [127.0.0.1]:38623: Connection reset "
                         "by peer")  # fmt: skip

    with pytest.raises(SystemExit, match=r"^error: another process of this distributed run is "
                       r"gone, or failed \(UNKNOWN: Gloo AllGather failed: .*Connection reset "
                       r"by peer; its own log says why\); nothing was trained$"):  # fmt: skip
        train._before_training(gloo)

    def bad_value(*_):  # any other ValueError is not a peer gone: raised as it is
        raise ValueError("shapes (3,) and (4,) differ")

    with pytest.raises(ValueError, match="shapes"):
        train._before_training(bad_value)
    assert not distributed.collective_failed(ValueError("shapes (3,) and (4,) differ"))
    assert not distributed.collective_failed(KeyError("UNAVAILABLE"))
    # A path or name in another error's text is no peer gone; the project's own
    # errors never are.
    assert not distributed.collective_failed(ValueError("cannot read runs/gloo-test/x.json"))
    assert not distributed.collective_failed(ValueError("UNAVAILABLE in the message's middle"))
    from quadteam.ppo.runner import WarmStartMismatch

    assert not distributed.collective_failed(WarmStartMismatch("UNAVAILABLE: runs/gloo"))
    assert distributed.collective_failed(ValueError("UNAVAILABLE: Connection closed by peer"))
    assert distributed.collective_failed(ValueError("DEADLINE_EXCEEDED: barrier timed out"))
    assert train._before_training(distributed.broadcast_text, "runs/x") == "runs/x"


def test_alone_a_failure_on_process_0_is_raised_as_it_is(tmp_path):
    """Alone, the agreement is no collective: process 0's own error, converted
    to the one line a failed write before the loop gives."""
    import errno as errno_

    def full(*_):
        raise OSError(errno_.ENOSPC, "No space left on device", str(tmp_path / "config.json"))

    with pytest.raises(runner.RunStorageError, match=r"config\.json\); nothing was trained$"):
        runner._on_primary(tmp_path, full)
    assert runner._on_primary(tmp_path, lambda x: x + 1, 1) == 2
    runner._agree(None)  # nothing failed: nothing raised


def test_a_peer_gone_before_any_checkpoint_says_there_is_nothing_to_resume(tmp_path):
    import jax

    e = jax.errors.JaxRuntimeError("UNAVAILABLE: Connection reset by peer\n  at ...")
    lost = str(runner._process_lost(e, None, tmp_path))
    assert lost.endswith("stopped before any checkpoint was kept: start the run again on "
                         "every host"), lost  # fmt: skip
    assert "--resume" not in lost
