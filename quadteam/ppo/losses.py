"""GAE and the PPO loss: pure functions, shapes in the docstrings.

``T`` is time, ``B`` environments, ``G`` learners (agents under the
decentralized and shared layouts, one under centralized).  Every agent
learns from the one shared reward (Section III-B): the reward ``[T, B]`` is
broadcast over ``G``, and each learner has its own value and its own PPO
ratio.  The loss sums the learners' losses, so the gradient that reaches a
learner's parameters is the gradient of that learner's loss alone.

Conventions follow brax's ``training/agents/ppo/losses.py`` (and agree with
it numerically: tests/test_ppo_losses.py): truncated steps are masked out of
the advantage rather than bootstrapped, the value loss is
``vf_coefficient * 0.5 * mean(err^2)``, and advantages are normalized over
the minibatch (here per learner).
"""

from __future__ import annotations

import jax
import jax.numpy as jp
from flax import struct


def compute_gae(
    truncation: jax.Array,
    termination: jax.Array,
    rewards: jax.Array,
    values: jax.Array,
    bootstrap_value: jax.Array,
    lambda_: float,
    discount: float,
) -> tuple[jax.Array, jax.Array]:
    """Generalized advantage estimation for several learners sharing a reward.

    Args:
      truncation: ``[T, B]`` 1 where the episode was cut by the time limit.
      termination: ``[T, B]`` 1 where the episode ended (fall, drop), 0 on truncation.
      rewards: ``[T, B]`` shared reward.
      values: ``[T, B, G]`` value of each learner at each step.
      bootstrap_value: ``[B, G]`` value after the last step.
      lambda_: GAE lambda (Table I: 0.95).
      discount: gamma (Table I: 0.996).

    Returns:
      ``(value_targets, advantages)``, each ``[T, B, G]``, without gradient.
    """
    trunc = (1.0 - truncation)[..., None]
    cont = (1.0 - termination)[..., None]
    rewards = rewards[..., None]
    values_next = jp.concatenate([values[1:], bootstrap_value[None]], axis=0)
    deltas = (rewards + discount * cont * values_next - values) * trunc

    def backward(acc, xs):
        delta, c, t = xs
        acc = delta + discount * c * t * lambda_ * acc
        return acc, acc

    _, vs_minus_v = jax.lax.scan(
        backward, jp.zeros_like(bootstrap_value), (deltas, cont, trunc), reverse=True
    )
    vs = vs_minus_v + values
    vs_next = jp.concatenate([vs[1:], bootstrap_value[None]], axis=0)
    advantages = (rewards + discount * cont * vs_next - values) * trunc
    return jax.lax.stop_gradient(vs), jax.lax.stop_gradient(advantages)


@struct.dataclass
class LossInputs:
    """One minibatch, every field ``[N, G]`` (N flattened time x environments)."""

    log_prob: jax.Array  # under the current parameters
    behaviour_log_prob: jax.Array  # under the parameters that acted
    advantages: jax.Array
    values: jax.Array  # current value predictions
    value_targets: jax.Array
    entropy: jax.Array  # of the current policy


def ppo_loss(
    x: LossInputs,
    clip_epsilon: float,
    vf_coefficient: float,
    entropy_cost: float,
    normalize_advantage: bool = True,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Clipped-surrogate PPO loss, summed over learners.

    Returns the scalar loss and per-term metrics (each averaged over learners).
    """
    adv = x.advantages
    if normalize_advantage:
        adv = (adv - adv.mean(axis=0)) / (adv.std(axis=0) + 1e-8)
    ratio = jp.exp(x.log_prob - x.behaviour_log_prob)
    surrogate = jp.minimum(ratio * adv, jp.clip(ratio, 1 - clip_epsilon, 1 + clip_epsilon) * adv)
    policy_loss = -jp.mean(surrogate, axis=0)  # [G]
    value_loss = vf_coefficient * 0.5 * jp.mean(jp.square(x.value_targets - x.values), axis=0)
    entropy = jp.mean(x.entropy, axis=0)
    entropy_loss = -entropy_cost * entropy
    total = jp.sum(policy_loss + value_loss + entropy_loss)
    clipped = jp.mean((jp.abs(ratio - 1.0) > clip_epsilon).astype(jp.float32))
    # Low-variance KL(old || new) estimate (Schulman's k3).
    log_r = x.log_prob - x.behaviour_log_prob
    approx_kl = jp.mean(jp.exp(log_r) - 1.0 - log_r)
    return total, {
        "loss/total": total,
        "loss/policy": jp.mean(policy_loss),
        "loss/value": jp.mean(value_loss),
        "loss/entropy": jp.mean(entropy_loss),
        "loss/approx_kl": approx_kl,
        "loss/clip_fraction": clipped,
        "policy/entropy": jp.mean(entropy),
    }


def explained_variance(values: jax.Array, targets: jax.Array) -> jax.Array:
    """1 - Var[target - value] / Var[target]: 1 is a perfect critic, 0 a constant one."""
    return 1.0 - jp.var(targets - values) / (jp.var(targets) + 1e-8)
