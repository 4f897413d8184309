"""Orbax checkpoints of the whole training state.

A checkpoint holds every parameter tree, the optimizer state, the
observation statistics, the RNG key, the iteration and the environments'
state (of ``mjx.Data`` only what the next step reads, see
``TeamEnv.state_to_checkpoint``), so a resumed run continues exactly where
it stopped.  Orbax writes each checkpoint to a temporary directory and
renames it when complete: a run killed mid-save leaves the previous
checkpoint as the latest one.

Each checkpoint also carries ``quadteam.sha256.json``: the SHA-256 of every
file orbax wrote, taken once the save is complete.  Orbax itself does not
notice a truncated data file (a 194-line tensorstore traceback) or flipped
bytes (restored silently), so before a resume :func:`set_aside_damaged`
checks each checkpoint against its digests and moves a damaged one to
``checkpoints-damaged/`` (kept, not deleted); the run resumes from the newest
intact one.  A checkpoint without digests (killed between the save and the
digest, or older than them) is trusted as orbax's own.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from quadteam import distributed
from quadteam.fileio import atomic_write_text
from quadteam.ppo.train import TrainState

DIGEST_FILE = "quadteam.sha256.json"
DAMAGED_DIR = "checkpoints-damaged"


class CheckpointError(RuntimeError):
    """A checkpoint that is missing or does not fit the run."""


def manager(directory: Path, keep: int, create: bool = True) -> ocp.CheckpointManager:
    """The run's checkpoint manager.  In a distributed run each process's
    manager acts alone (process 0 writes host arrays; the others only read,
    to resume), so orbax's barriers across processes are off."""
    extra = {}
    if distributed.is_multiprocess():
        me = distributed.process_index()
        extra["multiprocessing_options"] = ocp.options.MultiprocessingOptions(
            primary_host=me, active_processes={me}, barrier_sync_key_prefix=f"p{me}"
        )
    options = ocp.CheckpointManagerOptions(
        max_to_keep=keep, create=create, enable_async_checkpointing=False, **extra
    )
    return ocp.CheckpointManager(Path(directory).resolve(), options=options)


def _to_tree(env: Any, state: TrainState) -> dict:
    return {
        "params": state.params,
        "opt_state": state.opt_state,
        "normalizer": state.normalizer,
        "env": env.state_to_checkpoint(state.env_state),
        "episodes": state.episodes,
        "key": jax.random.key_data(state.key) if _is_typed_key(state.key) else state.key,
        "iteration": state.iteration,
    }


def _is_typed_key(key) -> bool:
    return jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)


def save(mgr: ocp.CheckpointManager | None, env: Any, state: TrainState) -> int:
    """Writes ``state`` as checkpoint ``state.iteration``.  In a distributed run
    every process calls it (each hands over its environments' share); the
    writer, process 0, passes its manager and the others None."""
    step = int(state.iteration)
    tree = _to_tree(env, state)
    if distributed.is_multiprocess():
        tree = distributed.to_host(tree)
    if mgr is None:
        return step
    with _stderr_held():
        mgr.save(step, args=ocp.args.StandardSave(tree), force=True)
        mgr.wait_until_finished()
    step_dir = Path(mgr.directory) / str(step)
    atomic_write_text(step_dir / DIGEST_FILE, json.dumps(digests(step_dir), indent=0) + "\n")
    return step


KEEP_QUIET_AFTER_FAILURE = False
"""Set by a command (``python -m train.train``): after a failed save stderr
stays held for the rest of the process, whose one error line goes to
:data:`REAL_STDERR`.  A library caller keeps its stderr."""
REAL_STDERR: int | None = None


@contextlib.contextmanager
def _stderr_held():
    """What the save writes to stderr (file descriptor 2, so C++ and its threads
    too) is held back and passed on once the save succeeds.  When it fails,
    orbax's writer threads print the one failure dozens of times, each with a
    traceback (a full disk: about 80); the caller reports it in one line instead."""
    sys.stderr.flush()
    try:
        held = tempfile.TemporaryFile()
        saved = os.dup(2)
    except OSError:  # no room even for that: save without holding anything back
        yield
        return
    os.dup2(held.fileno(), 2)
    ok = False
    try:
        yield
        ok = True
    finally:
        sys.stderr.flush()
        if not ok and KEEP_QUIET_AFTER_FAILURE:
            # A command about to exit: orbax's winding-down threads would
            # still print their echoes of the failure to stderr; it stays
            # held, and the command's one line goes to the real one.
            global REAL_STDERR
            REAL_STDERR = saved
            sys.stderr = open(os.devnull, "w")  # noqa: SIM115 - for the rest of the process
        else:
            os.dup2(saved, 2)
            os.close(saved)
            if ok:
                held.seek(0)
                text = held.read()
                if text:
                    os.write(2, text)
        held.close()


def digests(step_dir: Path) -> dict[str, str]:
    """SHA-256 of every file under ``step_dir`` but the digest file, by relative path."""
    out = {}
    for path in sorted(Path(step_dir).rglob("*")):
        if path.is_file() and path.name != DIGEST_FILE:
            h = hashlib.sha256()
            with path.open("rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
            out[str(path.relative_to(step_dir))] = h.hexdigest()
    return out


def verify(step_dir: Path) -> str | None:
    """What is wrong with checkpoint ``step_dir`` (None: intact, or no digests to check)."""
    record = Path(step_dir) / DIGEST_FILE
    if not record.exists():
        return None
    try:
        want = json.loads(record.read_text())
    except ValueError:
        return f"{DIGEST_FILE} is unreadable"
    have = digests(step_dir)
    for name, digest in want.items():
        if name not in have:
            return f"{name} is missing"
        if have[name] != digest:
            return f"{name} does not match its SHA-256"
    return None


def set_aside_damaged(directory: Path) -> list[tuple[Path, str]]:
    """Moves every damaged checkpoint of ``directory`` to ``DAMAGED_DIR`` beside it.

    Returns ``(new path, what is wrong)`` for each, newest last.
    """
    directory = Path(directory)
    if not directory.is_dir():
        return []
    moved = []
    steps = sorted((p for p in directory.iterdir() if p.is_dir() and p.name.isdigit()),
                   key=lambda p: int(p.name))  # fmt: skip
    for step_dir in steps:
        why = verify(step_dir)
        if why is None:
            continue
        dest_root = directory.parent / DAMAGED_DIR
        dest_root.mkdir(exist_ok=True)
        dest, n = dest_root / step_dir.name, 1
        while dest.exists():
            dest, n = dest_root / f"{step_dir.name}.{n}", n + 1
        shutil.move(str(step_dir), str(dest))
        moved.append((dest, why))
    return moved


class _NoItemMetadataWarning(logging.Filter):
    """Drops orbax's "Metadata file does not exist" warning: read straight
    from a checkpoint's item folder, as :func:`read_raw` does, orbax looks
    for the step's metadata inside the item and warns on every warm start,
    though the item's own metadata is all the read needs."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("Metadata file does not exist")


@contextlib.contextmanager
def _without_item_metadata_warning():
    logger, quiet = logging.getLogger("absl"), _NoItemMetadataWarning()
    logger.addFilter(quiet)
    try:
        yield
    finally:
        logger.removeFilter(quiet)


def read_raw(step_dir: Path) -> dict:
    """Checkpoint ``step_dir`` as saved, without a template: nested dicts and
    lists of arrays (a warm start reads the parts it can use from it)."""
    path = (Path(step_dir) / "default").resolve()
    with _without_item_metadata_warning(), ocp.PyTreeCheckpointer() as ckpt:
        meta = ckpt.metadata(path)
        tree = getattr(meta, "item_metadata", meta)  # the metadata's shape varies by version
        tree = getattr(tree, "tree", tree)
        # Host arrays: no device placement or sharding from the saving machine
        # (a checkpoint of another device count restores alike).
        args = jax.tree.map(lambda _: ocp.RestoreArgs(restore_type=np.ndarray), tree)
        return ckpt.restore(path, restore_args=args)


def restore(mgr: ocp.CheckpointManager, env: Any, template: TrainState) -> TrainState:
    """Restores the latest complete checkpoint onto ``template``'s structure and shardings."""
    step = mgr.latest_step()
    if step is None:
        raise CheckpointError(f"no complete checkpoint in {mgr.directory}")
    if distributed.is_multiprocess():  # host arrays: the trainer places them (its ``shard``)
        target = jax.tree.map(lambda x: np.zeros(x.shape, x.dtype), _to_tree(env, template))
    else:
        target = jax.tree.map(
            lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=getattr(x, "sharding", None)),
            _to_tree(env, template),
        )
    try:
        tree = mgr.restore(step, args=ocp.args.StandardRestore(target))
    except (ValueError, KeyError, TypeError) as e:
        raise CheckpointError(
            f"checkpoint {step} in {mgr.directory} does not fit this run's config: {e}"
        ) from e
    return TrainState(
        params=tree["params"],
        opt_state=tree["opt_state"],
        normalizer=tree["normalizer"],
        env_state=env.state_from_checkpoint(tree["env"]),
        episodes=tree["episodes"],
        key=tree["key"],
        iteration=tree["iteration"],
    )
