"""Policy and value networks, and the three ways to lay them over the team.

Table I: MLPs of [128, 256, 256] units with LeakyReLU; a Gaussian policy
whose mean is the MLP's output and whose standard deviation is a learned,
state-independent parameter per action dimension.

A *layout* decides how networks map onto agents (Section III-B), with one
code path for all three:

* ``decentralized`` (the paper's method): one policy tree and one value tree
  per agent, stacked on a leading agent axis ``A`` and applied with
  ``jax.vmap``; agent ``i``'s networks read observation row ``i``.
* ``centralized`` (the paper's baseline): one network reads row 0 (the
  canonical team order) and outputs all ``A * 12`` joint targets; one value.
* ``shared``: one tree applied to every agent, with the agent's one-hot
  index appended to its observation (JaxMARL / Mava parameter sharing).
* ``pooled`` (beyond the paper): one policy for every robot, with no index,
  and a critic that sees the team through a mean over the robots of an
  encoding of each one's observation (Deep Sets; MAPPO's centralised critic
  made permutation-invariant).  Nothing in its parameters or its observation
  statistics counts the robots, so with the ``local`` observation
  (:mod:`quadteam.observations`) one parameter set runs any team size.

Every layout returns actions as ``[..., A, 12]`` and values as ``[..., G]``,
where ``G`` is the number of *learners*: ``A`` for decentralized and shared
(each agent's own value and PPO ratio), 1 for centralized.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jp

from quadteam.choices import LAYOUTS
from quadteam.train_config import NetworkConfig  # noqa: F401 (its home before; read there)


@dataclasses.dataclass(frozen=True)
class Layout:
    """How networks map onto the agents: three switches, one code path.

    A new layout is one row of :data:`LAYOUT_REGISTRY`; nothing else branches
    on a layout's name.
    """

    name: str
    doc: str
    per_agent_trees: bool = False
    """One policy and one value tree per agent, stacked on a leading axis
    ``A`` and ``vmap``ped (each clipped by its own gradient norm)."""
    joint: bool = False
    """One network for the team: reads observation row 0 (the canonical team
    order), outputs every agent's actions; one learner (one value, one ratio)."""
    agent_id: bool = False
    """The agent's one-hot index is appended to its observation."""
    pooled_critic: bool = False
    """Each robot's value reads its own observation and the mean over the team
    of an encoding of every robot's (:data:`POOL_WIDTH` numbers)."""

    @property
    def any_team(self) -> bool:
        """Parameters and observation statistics of one size for every team:
        one tree, no agent index, one row of statistics for all robots."""
        return not (self.per_agent_trees or self.joint or self.agent_id)

    def num_learners(self, num_agents: int) -> int:
        """``G``: values and PPO ratios per environment."""
        return 1 if self.joint else num_agents


LAYOUT_REGISTRY: dict[str, Layout] = {
    layout.name: layout
    for layout in (
        Layout("decentralized", "the paper's method: a policy and a value per agent",
               per_agent_trees=True),
        Layout("centralized", "the paper's baseline: one network, 196 in, 48 out", joint=True),
        Layout("shared", "one tree for every agent, its one-hot index appended (JaxMARL / "
               "Mava parameter sharing)", agent_id=True),
        Layout("pooled", "one policy for every robot, no index; a critic over the team's "
               "mean-pooled encoding (any team size with the local observation)",
               pooled_critic=True),
    )
}  # fmt: skip
if tuple(LAYOUT_REGISTRY) != LAYOUTS:  # the names the CLIs offer without importing this
    raise ImportError(f"quadteam.choices.LAYOUTS {LAYOUTS} must name {tuple(LAYOUT_REGISTRY)}")
POOL_WIDTH = 64  # the pooled critic's per-robot encoding


class MLP(nn.Module):
    """Dense layers with LeakyReLU between them; linear output."""

    hidden: Sequence[int]
    out: int
    out_scale: float = 1.0

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden:
            x = nn.leaky_relu(nn.Dense(width, kernel_init=nn.initializers.orthogonal(2**0.5))(x))
        return nn.Dense(self.out, kernel_init=nn.initializers.orthogonal(self.out_scale))(x)


class TeamNetworks:
    """Policy and value networks of one layout.

    Params are ``{"policy": {"mlp": ..., "log_std": ...}, "value": {"mlp": ...}}``;
    under ``decentralized`` every leaf has a leading axis ``A``.
    """

    def __init__(
        self, layout: str, num_agents: int, obs_size: int, action_size: int, cfg: NetworkConfig
    ):
        if layout not in LAYOUT_REGISTRY:
            raise ValueError(f"layout={layout!r} is unknown; choose one of {', '.join(LAYOUTS)}")
        self.layout = LAYOUT_REGISTRY[layout]
        self.num_agents = num_agents
        self.obs_size = obs_size
        self.action_size = action_size
        self.cfg = cfg
        self.num_groups = self.layout.num_learners(num_agents)
        out = action_size * (num_agents if self.layout.joint else 1)
        self._policy = MLP(cfg.hidden, out, out_scale=0.01)
        self._value = MLP(cfg.hidden, 1, out_scale=1.0)
        self._encoder = MLP(cfg.hidden[:1], POOL_WIDTH)
        self._in_size = obs_size + (num_agents if self.layout.agent_id else 0)
        self._out = out

    @property
    def stats_shape(self) -> tuple[int, ...]:
        """Shape of the observation statistics: one row per robot (each row its
        own), or one row for every robot under an any-team layout."""
        if self.layout.any_team:
            return (self.obs_size,)
        return (self.num_agents, self.obs_size)

    # --- parameters ---------------------------------------------------------

    def init(self, key: jax.Array) -> dict:
        if self.layout.per_agent_trees:
            return jax.vmap(self._init_one)(jax.random.split(key, self.num_agents))
        return self._init_one(key)

    def _init_one(self, key: jax.Array) -> dict:
        key_pi, key_v = jax.random.split(key)
        x = jp.zeros((self._in_size,))
        log_std = jp.full((self._out,), jp.log(self.cfg.init_std))
        value = {"mlp": self._value.init(key_v, x)}
        if self.layout.pooled_critic:
            key_v, key_e = jax.random.split(key_v)
            value = {
                "mlp": self._value.init(key_v, jp.zeros((self._in_size + POOL_WIDTH,))),
                "encoder": self._encoder.init(key_e, x),
            }
        return {"policy": {"mlp": self._policy.init(key_pi, x), "log_std": log_std},
                "value": value}  # fmt: skip

    # --- forward ------------------------------------------------------------

    def _inputs(self, obs: jax.Array) -> jax.Array:
        """Observation ``[..., A, O]`` -> network input ``[..., A, I]`` or ``[..., I]``."""
        if self.layout.joint:
            return obs[..., 0, :]
        if self.layout.agent_id:
            eye = jp.broadcast_to(jp.eye(self.num_agents), (*obs.shape[:-1], self.num_agents))
            return jp.concatenate([obs, eye], axis=-1)
        return obs

    def _apply(self, module: nn.Module, params: dict, x: jax.Array) -> jax.Array:
        if self.layout.per_agent_trees:
            # The agent axis of params meets the agent axis (-2) of x.
            return jax.vmap(module.apply, in_axes=(0, x.ndim - 2), out_axes=x.ndim - 2)(params, x)
        return module.apply(params, x)

    def policy(self, params: dict, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Gaussian mean and std, each ``[..., A, action_size]``."""
        p = params["policy"]
        mean = self._apply(self._policy, p["mlp"], self._inputs(obs))
        log_std = p["log_std"]  # [A, out] (per-agent trees) or [out]
        if self.layout.joint:
            shape = (*mean.shape[:-1], self.num_agents, self.action_size)
            mean = mean.reshape(shape)
            log_std = log_std.reshape(self.num_agents, self.action_size)
        return mean, jp.broadcast_to(jp.exp(log_std), mean.shape)

    def value(self, params: dict, obs: jax.Array) -> jax.Array:
        """State value of each learner, ``[..., G]``."""
        x = self._inputs(obs)
        if self.layout.pooled_critic:  # [..., A, I] -> mean over A of [..., A, POOL_WIDTH]
            team = jp.mean(self._encoder.apply(params["value"]["encoder"], x), axis=-2)
            team = jp.broadcast_to(team[..., None, :], (*x.shape[:-1], POOL_WIDTH))
            x = jp.concatenate([x, team], axis=-1)
        out = self._apply(self._value, params["value"]["mlp"], x)
        return out if self.layout.joint else out[..., 0]  # [..., 1] or [..., A]

    def group(self, per_agent: jax.Array) -> jax.Array:
        """Per-agent values ``[..., A]`` -> per-learner ``[..., G]`` (sums for centralized)."""
        if self.layout.joint:
            return jp.sum(per_agent, axis=-1, keepdims=True)
        return per_agent


def make_policy(
    nets: TeamNetworks,
    params: dict,
    preprocess: Callable[[jax.Array], jax.Array],
    deterministic: bool = False,
) -> Callable[[jax.Array, jax.Array], tuple[jax.Array, jax.Array]]:
    """``policy(obs [..., A, O], key) -> (action [..., A, act], log_prob [..., G])``.

    ``preprocess`` maps raw observations to network inputs (normalization);
    ``deterministic`` acts with the Gaussian's mean.
    """

    def policy(obs: jax.Array, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        mean, std = nets.policy(params, preprocess(obs))
        action = mean if deterministic else mean + std * jax.random.normal(key, mean.shape)
        return action, nets.group(gaussian_log_prob(mean, std, action))

    return policy


def gaussian_log_prob(mean: jax.Array, std: jax.Array, x: jax.Array) -> jax.Array:
    """Log density of a diagonal Gaussian, summed over the last axis: ``[..., n]`` -> ``[...]``."""
    z = (x - mean) / std
    return jp.sum(-0.5 * z * z - jp.log(std) - 0.5 * jp.log(2 * jp.pi), axis=-1)


def gaussian_entropy(std: jax.Array) -> jax.Array:
    """Entropy of a diagonal Gaussian, summed over the last axis."""
    return jp.sum(jp.log(std) + 0.5 * jp.log(2 * jp.pi * jp.e), axis=-1)


def gaussian_kl(mean_p, std_p, mean_q, std_q) -> jax.Array:
    """KL(p || q) of diagonal Gaussians, summed over the last axis."""
    var_p, var_q = std_p**2, std_q**2
    kl = jp.log(std_q / std_p) + (var_p + (mean_p - mean_q) ** 2) / (2 * var_q) - 0.5
    return jp.sum(kl, axis=-1)


def make_networks(env: Any, cfg) -> TeamNetworks:
    """The networks of trainer config ``cfg`` (its ``layout`` and ``network``) for ``env``."""
    return TeamNetworks(
        cfg.layout, env.num_agents, env.observation_size, env.action_size, cfg.network
    )
