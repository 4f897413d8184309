"""Running observation statistics (mean and variance), merged batch by batch."""

from __future__ import annotations

import jax
import jax.numpy as jp
from flax import struct


@struct.dataclass
class RunningStats:
    """Mean and variance of observations over everything seen so far.

    Shapes are the observation's trailing shape (``[A, O]`` for the team), so
    each observation row keeps its own statistics.
    """

    count: jax.Array  # []
    mean: jax.Array
    var: jax.Array


def init_stats(shape: tuple[int, ...]) -> RunningStats:
    return RunningStats(jp.zeros(()), jp.zeros(shape), jp.ones(shape))


def update_stats(stats: RunningStats, batch: jax.Array) -> RunningStats:
    """Merges ``batch [N, ...]`` into the statistics (Chan et al.'s parallel update)."""
    n = batch.shape[0]
    b_mean = jp.mean(batch, axis=0)
    b_var = jp.var(batch, axis=0)
    total = stats.count + n
    delta = b_mean - stats.mean
    mean = stats.mean + delta * (n / total)
    m2 = stats.var * stats.count + b_var * n + jp.square(delta) * stats.count * n / total
    return RunningStats(total, mean, m2 / total)


def normalize(stats: RunningStats, x: jax.Array, clip: float = 10.0) -> jax.Array:
    """``(x - mean) / std``, clipped to ``[-clip, clip]``; ``x [..., *shape]``."""
    return jp.clip((x - stats.mean) / jp.sqrt(stats.var + 1e-6), -clip, clip)


def preprocessor(stats: RunningStats, enabled: bool = True):
    """``obs -> network input``: :func:`normalize` with ``stats``, or the identity."""
    if enabled:
        return lambda obs: normalize(stats, obs)
    return lambda obs: obs
