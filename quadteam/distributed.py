"""Training over several processes (one per host) through JAX's distributed runtime.

``python -m train.train --distributed ...`` on every host (or automatically
under ``srun`` with several tasks, or where ``JAX_COORDINATOR_ADDRESS`` is
set) calls :func:`initialize`: ``jax.distributed.initialize`` with the
coordinator's address, the number of processes and this one's index, from
the flags or the environment as JAX reads them (SLURM, Open MPI, ...).  From
then on ``jax.devices()`` lists every process's devices and the trainer's
mesh spans them: the environment batch is split over all devices of all
processes, the parameters are replicated, and the gradients are averaged
across processes by XLA's collectives (gloo on CPUs, NCCL on GPUs).

One process, process 0 (:func:`is_primary`), owns the run directory: it
claims it, writes config.json, the metrics, the checkpoints and the policy,
and runs the end-of-run evaluation.  The others compute and write nothing.
Before a checkpoint the processes gather their shares of the environments
(:func:`to_host`: every process receives the whole state, process 0 writes
it), so a checkpoint is the same file a one-process run writes: a run
started on N processes resumes on any number of them, on a filesystem every
process sees.  A stop (Ctrl-C, SIGTERM, a time limit) is
agreed on by all processes at the end of each iteration (:func:`any_process`)
so that all of them write, or skip, the same checkpoint.

A process that dies closes its connections: the collective the others wait
in fails, and inside the training loop each of them stops with one line
(:class:`quadteam.ppo.runner.ProcessLost`) naming what process 0 keeps.  A
process that hangs, or a host cut off, stops sending heartbeats; JAX's
coordination service then ends every other process ``--heartbeat-timeout``
seconds later (100 by default) with "Terminating process because the JAX
distributed service detected fatal errors".  No process waits forever.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import re
from typing import Any

import jax
import numpy as np

# What tells a process that it is one of several without a flag.
_ENV_COORDINATOR = "JAX_COORDINATOR_ADDRESS"


@dataclasses.dataclass(frozen=True)
class Topology:
    """This process's place in a distributed run."""

    process_id: int
    num_processes: int
    coordinator: str | None
    local_devices: int
    devices: int

    def describe(self) -> str:
        return (f"process {self.process_id} of {self.num_processes} (coordinator "
                f"{self.coordinator or 'from the cluster'}): {self.local_devices} local of "
                f"{self.devices} devices")  # fmt: skip


def wanted(flag: bool, environ: dict | None = None) -> bool:
    """Whether this process is one of several: ``--distributed``, a set
    ``JAX_COORDINATOR_ADDRESS``, or a SLURM job step of several tasks."""
    env = os.environ if environ is None else environ
    if flag or env.get(_ENV_COORDINATOR):
        return True
    tasks = env.get("SLURM_STEP_NUM_TASKS") or env.get("SLURM_NTASKS")
    return "SLURM_STEP_ID" in env and tasks is not None and tasks.isdigit() and int(tasks) > 1


def check_args(coordinator: str | None, num_processes: int | None, process_id: int | None,
               heartbeat_timeout_s: int | None) -> None:  # fmt: skip
    """A ValueError for flags that cannot start a distributed run."""
    if num_processes is not None and num_processes < 1:
        raise ValueError(f"--num-processes {num_processes} must be at least 1")
    if process_id is not None:
        if process_id < 0:
            raise ValueError(f"--process-id {process_id} must be >= 0")
        if num_processes is not None and process_id >= num_processes:
            raise ValueError(
                f"--process-id {process_id} must be below --num-processes {num_processes} "
                f"(processes are numbered 0 to {num_processes - 1})"
            )
    if coordinator is not None:
        host, _, port = coordinator.rpartition(":")
        if not host or not port.isdigit():
            raise ValueError(f"--coordinator {coordinator!r}: expected HOST:PORT, e.g. "
                             "10.0.0.1:1234")  # fmt: skip
    if heartbeat_timeout_s is not None and heartbeat_timeout_s < 1:
        raise ValueError(f"--heartbeat-timeout {heartbeat_timeout_s} must be at least 1 second")


def initialize(
    coordinator: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
    heartbeat_timeout_s: int | None = None,
) -> Topology:
    """Joins the distributed run (before JAX computes anything).

    Arguments left None are read by JAX from the environment
    (``JAX_COORDINATOR_ADDRESS``; SLURM's and Open MPI's variables).  On a
    CPU the collectives go through gloo.
    """
    check_args(coordinator, num_processes, process_id, heartbeat_timeout_s)
    # XLA's CPU client has no cross-process collectives of its own.
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    kwargs: dict[str, Any] = {}
    if heartbeat_timeout_s is not None:
        kwargs["heartbeat_timeout_seconds"] = int(heartbeat_timeout_s)
    try:
        jax.distributed.initialize(coordinator, num_processes, process_id, **kwargs)
    except (ValueError, RuntimeError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise RuntimeError(
            f"could not join the distributed run ({first}); give --coordinator HOST:PORT, "
            "--num-processes N and --process-id I on every host, or run under srun"
        ) from None
    global _joined
    _joined = (jax.process_index(), jax.process_count())
    return topology(coordinator)


def topology(coordinator: str | None = None) -> Topology:
    return Topology(
        process_id=jax.process_index(),
        num_processes=jax.process_count(),
        coordinator=coordinator or os.environ.get(_ENV_COORDINATOR),
        local_devices=jax.local_device_count(),
        devices=jax.device_count(),
    )


# (process index, process count) once :func:`initialize` joined a run; kept
# after ``jax.distributed.shutdown``, which ends the collectives, not the
# process's place (process 0 still evaluates, the others still keep quiet).
_joined: tuple[int, int] | None = None


def _place() -> tuple[int, int]:
    if _joined is not None:
        return _joined
    if jax.distributed.is_initialized():  # a caller that initialized JAX itself
        return jax.process_index(), jax.process_count()
    return 0, 1  # alone; asked without starting a JAX backend


def is_multiprocess() -> bool:
    """Whether this process is one of several.  Asked outside a distributed run
    it starts no JAX backend (``--help`` and early errors stay quick, and
    print no platform warnings)."""
    return _place()[1] > 1


def process_index() -> int:
    """This process's index in the run (0 alone), asked as :func:`is_multiprocess`."""
    return _place()[0]


def is_primary() -> bool:
    """Whether this process writes the run (process 0; the only one alone)."""
    return process_index() == 0


def to_host(tree: Any) -> Any:
    """``tree`` as NumPy arrays, each whole on every process.

    Alone this is ``jax.device_get``.  Across processes an array split over
    them is gathered (a collective: every process must call this at the same
    point), and a replicated one is read from this process's own copy.
    """
    if not is_multiprocess():
        return jax.device_get(tree)
    from jax.experimental import multihost_utils

    def whole(x):
        if not isinstance(x, jax.Array) or x.is_fully_addressable:
            return np.asarray(jax.device_get(x))
        if x.is_fully_replicated:
            return np.asarray(x.addressable_data(0))
        return np.asarray(multihost_utils.process_allgather(x, tiled=True))

    return jax.tree.map(whole, tree)


# What a collective says when another process is gone: jax's JaxRuntimeError
# ("UNAVAILABLE: Connection closed by peer"), or, for gloo's collective inside
# a jitted program (process_allgather's), a ValueError: "UNKNOWN: Gloo
# AllGather failed: ... Read error ...: Connection reset by peer" (jax 0.10,
# a peer killed between two iterations).
# Read from the message's start (an XLA status code, then gloo's own words), so
# that a path or name in another error's text ("runs/gloo-test/...") is no match.
_PEER_LOST = re.compile(
    r"(UNAVAILABLE|DEADLINE_EXCEEDED): |[A-Z_]+: (Gloo |.*Connection (reset|closed) by peer)",
    re.S,
)


def collective_failed(e: BaseException) -> bool:
    """Whether ``e`` is a collective that failed, most likely because another
    process of the run is gone (the caller asks only in a distributed run).
    The project's own errors (ValueError subclasses of its modules) never are."""
    if isinstance(e, jax.errors.JaxRuntimeError):
        return True
    if type(e) is not ValueError:  # a WarmStartMismatch, MetricsUnreadable, ...
        return False
    return _PEER_LOST.match(str(e)) is not None


def any_process(*flags: bool) -> Any:
    """Whether each flag is true on any process (a collective, so also a barrier;
    alone: the flags).  One flag gives a bool, several a tuple."""
    if is_multiprocess():
        from jax.experimental import multihost_utils

        mine = np.asarray([bool(f) for f in flags], np.int32)
        every = np.asarray(multihost_utils.process_allgather(mine)).reshape(-1, len(flags))
        flags = tuple(bool(f) for f in np.any(every, axis=0))
    out = tuple(bool(f) for f in flags)
    return out[0] if len(out) == 1 else out


def broadcast_text(text: str) -> str:
    """Process 0's ``text`` on every process (alone: ``text``)."""
    if not is_multiprocess():
        return text
    from jax.experimental import multihost_utils

    data = text.encode()
    n = int(multihost_utils.broadcast_one_to_all(np.asarray(len(data), np.int32)))
    buf = np.zeros(max(n, 1), np.uint8)
    if is_primary():
        buf[:n] = np.frombuffer(data, np.uint8)
    return bytes(np.asarray(multihost_utils.broadcast_one_to_all(buf))[:n]).decode()


def check_same(what: str, text: str) -> None:
    """A RuntimeError on every process unless all of them hold the same ``text``
    (their configs, say): processes that train different things would mix
    their gradients silently."""
    if not is_multiprocess():
        return
    from jax.experimental import multihost_utils

    digest = np.frombuffer(hashlib.sha256(text.encode()).digest()[:8], np.int64)
    all_digests = np.asarray(multihost_utils.process_allgather(digest)).reshape(-1)
    differ = sorted(int(i) for i in np.nonzero(all_digests != all_digests[0])[0])
    if differ:
        raise RuntimeError(
            f"the processes disagree on {what}: process(es) {differ} differ from process 0; "
            "start every process with the same flags and config"
        )
