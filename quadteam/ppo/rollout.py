"""Acting in the batched environment: a ``lax.scan`` of policy and ``env.step``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jp
from flax import struct


@struct.dataclass
class Transition:
    """One step of a batch; in a rollout every field gains a leading ``T``."""

    obs: jax.Array  # [B, A, O] observation the action was chosen from
    action: jax.Array  # [B, A, act]
    log_prob: jax.Array  # [B, G] behaviour log-probability
    reward: jax.Array  # [B]
    done: jax.Array  # [B]
    truncation: jax.Array  # [B]
    metrics: dict[str, jax.Array]  # each [B]


@struct.dataclass
class EpisodeStats:
    """Running return and length of each environment's current episode, ``[B]``."""

    ret: jax.Array
    length: jax.Array


def init_episode_stats(batch: int) -> EpisodeStats:
    return EpisodeStats(jp.zeros(batch), jp.zeros(batch))


def rollout(
    env: Any,
    policy: Callable[[jax.Array, jax.Array], tuple[jax.Array, jax.Array]],
    env_state: Any,
    episodes: EpisodeStats,
    key: jax.Array,
    unroll_length: int,
) -> tuple[Any, EpisodeStats, Transition, dict[str, jax.Array]]:
    """Steps the batch ``unroll_length`` times with ``policy`` (see :func:`make_policy`).

    Returns the final env state, the episode counters, the transitions
    (``[T, B, ...]``) and the returns/lengths of the episodes that finished
    (``finished_return``/``finished_length`` ``[T, B]``, valid where ``done``).
    """
    step_batch = jax.vmap(env.step)

    def one_step(carry, key):
        state, ep = carry
        action, log_prob = policy(state.obs, key)
        nxt = step_batch(state, action)
        ret = ep.ret + nxt.reward
        length = ep.length + 1
        finished = {"finished_return": ret, "finished_length": length}
        keep = 1.0 - nxt.done
        ep = EpisodeStats(ret * keep, length * keep)
        tr = Transition(
            obs=state.obs,
            action=action,
            log_prob=log_prob,
            reward=nxt.reward,
            done=nxt.done,
            truncation=nxt.info["truncation"],
            metrics=nxt.metrics,
        )
        return (nxt, ep), (tr, finished)

    (env_state, episodes), (traj, finished) = jax.lax.scan(
        one_step, (env_state, episodes), jax.random.split(key, unroll_length)
    )
    return env_state, episodes, traj, finished
