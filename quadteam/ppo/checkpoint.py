"""Orbax checkpoints of the whole training state.

A checkpoint holds every parameter tree, the optimizer state, the
observation statistics, the RNG key, the iteration and the environments'
state (of ``mjx.Data`` only what the next step reads, see
``TeamEnv.state_to_checkpoint``), so a resumed run continues exactly where
it stopped.  Orbax writes each checkpoint to a temporary directory and
renames it when complete: a run killed mid-save leaves the previous
checkpoint as the latest one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import orbax.checkpoint as ocp

from quadteam.ppo.train import TrainState


class CheckpointError(RuntimeError):
    """A checkpoint that is missing or does not fit the run."""


def manager(directory: Path, keep: int) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(
        max_to_keep=keep, create=True, enable_async_checkpointing=False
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


def save(mgr: ocp.CheckpointManager, env: Any, state: TrainState) -> int:
    step = int(state.iteration)
    mgr.save(step, args=ocp.args.StandardSave(_to_tree(env, state)), force=True)
    mgr.wait_until_finished()
    return step


def restore(mgr: ocp.CheckpointManager, env: Any, template: TrainState) -> TrainState:
    """Restores the latest complete checkpoint onto ``template``'s structure and shardings."""
    step = mgr.latest_step()
    if step is None:
        raise CheckpointError(f"no complete checkpoint in {mgr.directory}")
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
