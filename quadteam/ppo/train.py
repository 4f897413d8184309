"""Multi-tree PPO: one jitted training iteration, composed of small pure steps.

``make_train(env, cfg)`` returns ``(init, iteration)``.  ``init(key)`` builds
the :class:`TrainState`; ``iteration(state) -> (state, metrics)`` is one
jitted PPO iteration:

1. fixed terrain curriculum: every ``curriculum_every`` iterations zScale
   rises one level (Section III-C), from the next episode on;
2. rollout: ``unroll_length`` steps of every environment (``lax.scan``);
3. GAE with the shared reward and each learner's own value;
4. ``num_epochs`` epochs of ``num_minibatches`` minibatch Adam steps, the
   gradient clipped per parameter tree (each agent's own norm under the
   decentralized layout, so no agent's gradient scales another's);
5. the observation statistics absorb the rollout (after the update, so the
   update's log-probabilities match the ones the policy acted with).

Data parallelism: the environment batch is sharded over every device (of
every process, in a distributed run: :mod:`quadteam.distributed`) and the
parameters are replicated; minibatches are cut within each device's share,
so only gradients cross devices.  The rollout runs per device
(``jax.shard_map``): each device steps its own environments, so MuJoCo C's
host callback sees its own process's share (under the global sharding XLA
would gather the batch to one device, which across processes is wrong).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jp
import numpy as np
import optax
from flax import struct
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from quadteam import contract, distributed
from quadteam.networks import (
    LAYOUT_REGISTRY,
    TeamNetworks,
    gaussian_entropy,
    gaussian_log_prob,
    make_networks,
    make_policy,
)
from quadteam.normalizer import RunningStats, init_stats, preprocessor, update_stats
from quadteam.ppo import losses
from quadteam.ppo.rollout import EpisodeStats, init_episode_stats, rollout
from quadteam.train_config import LR_BOUNDS, LR_SCHEDULES, TrainConfig  # noqa: F401 (re-exported)


def adapt_learning_rate(lr: jax.Array, approx_kl: jax.Array, desired_kl: float) -> jax.Array:
    """rsl_rl's adaptive rule: one minibatch's step of the learning rate."""
    lr = jp.where(approx_kl > 2.0 * desired_kl, lr / 1.5, lr)
    # rsl_rl's guard: a KL of exactly 0 (a step that changed nothing, or a
    # degenerate minibatch) is no evidence that the rate is too small.
    lr = jp.where((approx_kl < 0.5 * desired_kl) & (approx_kl > 0.0), lr * 1.5, lr)
    return jp.clip(lr, *LR_BOUNDS)


def std_ceiling(iteration: jax.Array, cfg: TrainConfig) -> jax.Array:
    """The noise schedule's ceiling on the policy's std at ``iteration`` (``[]``).

    ``inf`` before ``std_anneal_start`` (and always when ``std_anneal_to`` is
    0); then geometric from ``network.init_std`` to ``std_anneal_to``, reached
    at ``std_anneal_end``.  For example init_std 0.5, to 0.1, start 0.5, end
    0.9, 1000 iterations: inf up to 500, 0.5 at 500, sqrt(0.05) = 0.224 at
    700, 0.1 from 900 on.
    """
    if cfg.std_anneal_to <= 0:
        return jp.asarray(jp.inf, jp.float32)
    start = cfg.std_anneal_start * cfg.num_iterations
    end = cfg.std_anneal_end * cfg.num_iterations
    frac = jp.clip((iteration - start) / max(end - start, 1e-9), 0.0, 1.0)
    lo, hi = jp.log(cfg.std_anneal_to), jp.log(cfg.network.init_std)
    return jp.where(iteration < start, jp.inf, jp.exp(hi + frac * (lo - hi)))


def cap_std(params: dict, ceiling: jax.Array) -> dict:
    """``params`` with the policy's ``log_std`` held at or under ``log(ceiling)``."""
    policy = params["policy"]
    log_std = jp.minimum(policy["log_std"], jp.log(ceiling))
    return {**params, "policy": {**policy, "log_std": log_std}}


@struct.dataclass
class TrainState:
    """Everything training needs to continue: what a checkpoint holds."""

    params: dict
    opt_state: Any
    normalizer: RunningStats
    env_state: Any
    episodes: EpisodeStats
    key: jax.Array
    iteration: jax.Array  # [] int32


def mesh_for(num_envs: int) -> Mesh:
    """A 1-D mesh over every device (of every process), which must divide the batch."""
    devices = jax.devices()
    if num_envs % len(devices):
        where = (f"{len(devices)} devices of {jax.process_count()} processes"
                 if distributed.is_multiprocess() else f"{len(devices)} local devices")  # fmt: skip
        raise ValueError(f"num_envs={num_envs} must be a multiple of the {where}")
    return Mesh(np.array(devices), ("batch",))


def _placeable(x):
    """``x`` as ``jax.device_put`` takes it onto a sharding that spans processes:
    a host array (a typed PRNG key as its key data, wrapped again after)."""
    spread = distributed.is_multiprocess() and isinstance(x, jax.Array)
    if not spread or not x.is_fully_addressable:
        return x, None  # (an array that spans processes is placed already)
    if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
        return np.asarray(jax.random.key_data(x)), jax.random.key_impl(x)
    return np.asarray(x), None


def _check_batch_fits(env: Any, num_envs: int, num_devices: int) -> None:
    """A ValueError where the physics cannot hold the batch: Warp's contact
    buffers are sized up front, and belong to the whole batch."""
    max_batch = getattr(getattr(env, "physics", None), "max_batch", None)
    if max_batch is None:
        return
    if num_envs > max_batch:
        raise ValueError(
            f"num_envs={num_envs} is more than the {max_batch} environments the "
            f"{env.backend} physics has contact buffers for (quadteam.physics.WARP_MAX_ENVS); "
            "use backend mjx for a larger batch"
        )
    if num_devices > 1:
        raise ValueError(
            f"the {env.backend} physics trains on one device ({num_devices} here): its contact "
            "buffers belong to the whole batch; use backend mjx to split a batch over devices"
        )


def clip_grads(grads: dict, max_norm: float, per_tree_axis: bool) -> tuple[dict, jax.Array]:
    """Clips by global norm; with ``per_tree_axis`` each slice of the leading axis alone.

    Returns the clipped gradients and the norm(s) before clipping.
    """
    leaves = jax.tree.leaves(grads)
    if per_tree_axis:
        sq = sum(jp.sum(jp.square(g.reshape(g.shape[0], -1)), axis=1) for g in leaves)
    else:
        sq = sum(jp.sum(jp.square(g)) for g in leaves)
    norm = jp.sqrt(sq)
    scale = jp.minimum(1.0, max_norm / (norm + 1e-6))

    def apply(g):
        s = scale.reshape((-1,) + (1,) * (g.ndim - 1)) if per_tree_axis else scale
        return g * s

    return jax.tree.map(apply, grads), norm


class Trainer(NamedTuple):
    """What :func:`make_train` builds."""

    init: Callable[[jax.Array], TrainState]
    """``init(key)``: a fresh, sharded training state."""
    iteration: Callable[[TrainState], tuple[TrainState, dict]]
    """One jitted PPO iteration (donates its input)."""
    shard: Callable[[TrainState], TrainState]
    """Places a state: environments split over devices, the rest replicated."""
    nets: TeamNetworks
    init_opt: Callable[[dict], Any]
    """The optimizer's fresh state for a parameter tree."""
    cfg: TrainConfig | None = None
    """The config it was built from: with the environment, all that decides
    ``iteration``'s program (:func:`iteration_key`)."""


# TrainConfig fields the jitted iteration never reads: they steer the host's
# loop (checkpoints, logging) or only ``init``.
_HOST_ONLY_FIELDS = ("seed", "checkpoint_every", "keep_checkpoints", "log_every",
                     "random_initial_step")  # fmt: skip


def iteration_key(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` with the fields that do not change the iteration's program
    cleared: two configs of one key build the same program for one
    environment.  ``num_iterations`` enters it only through the noise
    schedule (:func:`std_ceiling`)."""
    cleared = {f: getattr(TrainConfig, f) for f in _HOST_ONLY_FIELDS}
    # The rate's value is the optimizer state's (inject_hyperparams), set at
    # init; the program reads it from there under either schedule.
    cleared["learning_rate"] = TrainConfig.learning_rate
    if cfg.std_anneal_to <= 0:
        cleared["num_iterations"] = TrainConfig.num_iterations
    return dataclasses.replace(cfg, **cleared)


# What a resume may change: the fields that steer the updates from here on.
# The others fix the state a checkpoint holds (its shapes, its key, its
# statistics) or act only at the start, so a changed value would be ignored
# or would not fit.
RESUMABLE = frozenset(
    {
        "num_epochs", "num_minibatches", "num_iterations", "discount", "gae_lambda",
        "learning_rate", "learning_rate_schedule", "desired_kl", "clip_epsilon",
        "vf_coefficient", "entropy_cost", "max_grad_norm", "reward_scaling",
        "curriculum_every", "checkpoint_every", "keep_checkpoints", "log_every",
        "value_warmup_iterations", "value_warmup_learning_rate",
        "std_anneal_to", "std_anneal_start", "std_anneal_end",
    }
)  # fmt: skip


def fixed_changes(recorded: TrainConfig, cfg: TrainConfig) -> list[str]:
    """The fields ``cfg`` changes from the run's ``recorded`` config that a
    resume may not change (not in :data:`RESUMABLE`), in field order."""
    return [
        f.name for f in dataclasses.fields(TrainConfig)
        if f.name not in RESUMABLE and getattr(recorded, f.name) != getattr(cfg, f.name)
    ]  # fmt: skip


def make_train(env: Any, cfg: TrainConfig) -> Trainer:
    """Builds the PPO trainer of ``cfg`` for ``env`` (see the module docstring)."""
    nets = make_networks(env, cfg)
    # The rate lives in the optimizer state, so the adaptive schedule can move
    # it inside the jitted iteration and checkpoints carry it.
    optimizer = optax.inject_hyperparams(optax.adam)(learning_rate=cfg.learning_rate)
    mesh = mesh_for(cfg.num_envs)
    num_devices = mesh.devices.size
    _check_batch_fits(env, cfg.num_envs, num_devices)
    samples_per_device = _samples_per_device(cfg, num_devices)
    place = _Placement(mesh)

    def fresh_learners(key: jax.Array):
        # One program, not op by op: run eagerly, the vmapped flax init and
        # Adam's state dispatched ~70 small compiles (jitted: 0.4 s less of a
        # 17 s CLI run on 2 cores).
        params = nets.init(key)
        return params, optimizer.init(params)

    def init(key: jax.Array) -> TrainState:
        key, key_params, key_envs = jax.random.split(key, 3)
        params, opt_state = jax.jit(fresh_learners)(key_params)
        env_state = jax.jit(jax.vmap(env.reset))(jax.random.split(key_envs, cfg.num_envs))
        if cfg.random_initial_step:
            env_state = _spread_episodes(env, env_state, jax.random.fold_in(key_envs, 1))
        state = TrainState(params=params, opt_state=opt_state,
                           normalizer=init_stats(nets.stats_shape), env_state=env_state,
                           episodes=init_episode_stats(cfg.num_envs), key=key,
                           iteration=jp.zeros((), jp.int32))  # fmt: skip
        return place.shard(state)

    update = _Update(nets, optimizer, cfg, samples_per_device)
    iteration = _iteration_fn(env, cfg, nets, update, _sharded_rollout(env, nets, cfg, mesh),
                              num_devices)  # fmt: skip
    # The outputs' layout pinned to the inputs' (a tree prefix), so one
    # iteration's state is the next one's input as compiled: XLA would leave an
    # empty field (``act`` of a model without actuator state) replicated, which
    # a run of several processes refuses.
    jitted = jax.jit(iteration, donate_argnums=0, out_shardings=(place.layout, place.replicated))
    return Trainer(init, jitted, place.shard, nets, optimizer.init, cfg)


def _samples_per_device(cfg: TrainConfig, num_devices: int) -> int:
    """Each device's samples an iteration, which the minibatches must divide."""
    samples = cfg.num_envs // num_devices * cfg.unroll_length
    if samples % cfg.num_minibatches:
        raise ValueError(
            f"num_envs / devices x unroll_length = {samples} must be a multiple of "
            f"num_minibatches={cfg.num_minibatches}"
        )
    return samples


class _Placement:
    """Where a :class:`TrainState` lives on ``mesh``: the environments split over
    its devices, the rest replicated."""

    WHOLE = ("params", "opt_state", "normalizer", "key", "iteration")
    SPLIT = ("env_state", "episodes")

    def __init__(self, mesh: Mesh):
        self.batch = NamedSharding(mesh, PartitionSpec("batch"))
        self.replicated = NamedSharding(mesh, PartitionSpec())
        self.layout = TrainState(**{f: self.replicated for f in self.WHOLE},
                                 **{f: self.batch for f in self.SPLIT})  # fmt: skip

    def shard(self, state: TrainState) -> TrainState:
        """``state`` placed (host arrays and arrays of one process alike)."""

        def put(x, sharding):
            host, impl = _placeable(x)
            out = jax.device_put(host, sharding)
            return out if impl is None else jax.random.wrap_key_data(out, impl=impl)

        fields = {f: jax.tree.map(lambda x: put(x, self.replicated), getattr(state, f))
                  for f in self.WHOLE}  # fmt: skip
        fields.update({f: jax.tree.map(lambda x: put(x, self.batch), getattr(state, f))
                       for f in self.SPLIT})  # fmt: skip
        return state.replace(**fields)


def _sharded_rollout(env: Any, nets: TeamNetworks, cfg: TrainConfig, mesh: Mesh) -> Callable:
    """``unroll_length`` steps of every environment, each device stepping its own
    share: ``(params, stats, env_state, episodes, key) -> (env_state, episodes,
    traj, finished)``."""
    num_devices = mesh.devices.size

    def device_rollout(params, stats, env_state, episodes, key):
        # One device's share of the batch; each device draws its own noise.
        if num_devices > 1:
            key = jax.random.fold_in(key, jax.lax.axis_index("batch"))
        policy = make_policy(nets, params, preprocessor(stats, cfg.normalize_observations))
        return rollout(env, policy, env_state, episodes, key, cfg.unroll_length)

    batch, whole, time_batch = PartitionSpec("batch"), PartitionSpec(), PartitionSpec(None, "batch")
    return jax.shard_map(
        device_rollout, mesh=mesh, in_specs=(whole, whole, batch, batch, whole),
        out_specs=(batch, batch, time_batch, time_batch),
        # MuJoCo C's pure_callback returns values with no record of the axis
        # they vary over, which the check would refuse in the scan's carry.
        check_vma=False,
    )  # fmt: skip


class _Update:
    """PPO's update of one iteration's data: ``num_epochs`` epochs of
    ``num_minibatches`` Adam steps on the clipped loss, minibatches cut within
    each device's share."""

    def __init__(self, nets: TeamNetworks, optimizer, cfg: TrainConfig, samples_per_device: int):
        self.nets, self.optimizer, self.cfg = nets, optimizer, cfg
        self.samples_per_device = samples_per_device
        self.per_agent_clip = LAYOUT_REGISTRY[cfg.layout].per_agent_trees

    def __call__(self, params, opt_state, stats, data, warming, key):
        """``data`` leaves ``[D, N_d, ...]``; returns the new parameters, the
        optimizer's state and the steps' metrics ``[epochs, minibatches]``."""
        (params, opt_state, _), metrics = jax.lax.scan(
            lambda c, k: self.epoch(c, k, data, warming),
            (params, opt_state, stats),
            jax.random.split(key, self.cfg.num_epochs),
        )
        return params, opt_state, metrics

    def epoch(self, carry, key, data, warming):
        # Shuffle within each device's share.
        perm = jax.random.permutation(key, self.samples_per_device)
        size = self.samples_per_device // self.cfg.num_minibatches

        def minibatch(i):
            idx = jax.lax.dynamic_slice_in_dim(perm, i * size, size)
            return jax.tree.map(lambda x: x[:, idx].reshape(-1, *x.shape[2:]), data)

        return jax.lax.scan(lambda c, i: self.sgd_step(c, minibatch(i), warming), carry,
                            jp.arange(self.cfg.num_minibatches))  # fmt: skip

    def loss(self, params, stats, batch):
        cfg, nets = self.cfg, self.nets
        obs_n = preprocessor(stats, cfg.normalize_observations)(batch["obs"])
        mean, std = nets.policy(params, obs_n)
        x = losses.LossInputs(
            log_prob=nets.group(gaussian_log_prob(mean, std, batch["action"])),
            behaviour_log_prob=batch["log_prob"],
            advantages=batch["advantages"],
            values=nets.value(params, obs_n),
            value_targets=batch["targets"],
            entropy=nets.group(gaussian_entropy(std)),
        )
        return losses.ppo_loss(x, cfg.clip_epsilon, cfg.vf_coefficient, cfg.entropy_cost)

    def sgd_step(self, carry, batch, warming):
        params, opt_state, stats = carry
        cfg = self.cfg
        grads, metrics = jax.grad(self.loss, has_aux=True)(params, stats, batch)
        if cfg.learning_rate_schedule == "adaptive":
            # From the KL of the policy that acted to the current one.
            old = opt_state.hyperparams["learning_rate"]
            lr = adapt_learning_rate(old, metrics["loss/approx_kl"], cfg.desired_kl)
            lr = jp.where(warming, old, lr)
            hyper = {**opt_state.hyperparams, "learning_rate": lr}
            opt_state = opt_state._replace(hyperparams=hyper)
        grads, norm = clip_grads(grads, cfg.max_grad_norm, self.per_agent_clip)
        updates, opt_state = self.optimizer.update(grads, opt_state, params)
        if cfg.value_warmup_iterations:
            updates = self.warming_up(updates, opt_state, warming)
        params = optax.apply_updates(params, updates)
        metrics["loss/grad_norm"] = jp.mean(norm)
        metrics["optimizer/learning_rate"] = opt_state.hyperparams["learning_rate"]
        return (params, opt_state, stats), metrics

    def warming_up(self, updates, opt_state, warming):
        """The critic's warm-up: the policy holds still while the critic fits.
        Adam still sees the policy's gradients, so its moments are warm (not
        zero under a worn-off bias correction, which would make the first real
        steps several times too large) when the warm-up ends."""
        held = jax.tree.map(lambda u: jp.where(warming, 0.0, u), updates["policy"])
        updates = {**updates, "policy": held}
        rate = self.cfg.value_warmup_learning_rate
        if rate > 0:
            # Adam's step is linear in its rate: rescaling the update is Adam
            # at the warm-up's rate, its moments untouched.
            ratio = rate / opt_state.hyperparams["learning_rate"]
            value = jax.tree.map(lambda u: jp.where(warming, u * ratio, u), updates["value"])
            updates = {**updates, "value": value}
        return updates


def _iteration_fn(env, cfg: TrainConfig, nets: TeamNetworks, update: _Update,
                  sharded_rollout: Callable, num_devices: int) -> Callable:  # fmt: skip
    """One PPO iteration, ``state -> (state, metrics)``, not yet jitted."""
    num_levels = env.num_levels  # the environment's contract: quadteam.contract.TrainableEnv
    schedule = env.curriculum  # None for an environment without terrain levels
    if schedule is not None and not schedule.is_scheduled(cfg.curriculum_every):
        schedule = None

    def to_device_major(x):
        # [T, B, ...] -> [D, (B/D) * T, ...]: each device's samples stay on it.
        x = jp.swapaxes(x, 0, 1)  # [B, T, ...]
        return x.reshape(num_devices, update.samples_per_device, *x.shape[2:])

    def iteration(state: TrainState) -> tuple[TrainState, dict]:
        key, key_roll, key_sgd = jax.random.split(state.key, 3)
        env_state = state.env_state
        if schedule is not None:  # the fixed curriculum: a level per iteration
            level = schedule.scheduled_level(state.iteration, cfg.curriculum_every)
            env_state = jax.vmap(env.set_level, in_axes=(0, None))(env_state, level)
        stats = state.normalizer
        # The noise schedule: the policy acts, and is updated, under this
        # iteration's ceiling on its std (a no-op when it is off).
        ceiling = std_ceiling(state.iteration, cfg)
        state = state.replace(params=cap_std(state.params, ceiling))
        env_state, episodes, traj, finished = sharded_rollout(
            state.params, stats, env_state, state.episodes, key_roll
        )
        data, values, targets = _ppo_data(nets, cfg, state.params, stats, traj, env_state)
        warming = state.iteration < cfg.value_warmup_iterations
        params, opt_state, sgd_metrics = update(
            state.params, state.opt_state, stats, jax.tree.map(to_device_major, data), warming,
            key_sgd,
        )  # fmt: skip
        normalizer = state.normalizer
        if cfg.normalize_observations:
            normalizer = update_stats(normalizer, traj.obs.reshape(-1, *nets.stats_shape))

        metrics = {k: jp.mean(v) for k, v in sgd_metrics.items()}
        metrics.update(_rollout_metrics(traj, finished, env_state, num_levels,
                                        env.metric_aggregation))  # fmt: skip
        metrics["loss/explained_variance"] = losses.explained_variance(values, targets)
        metrics["policy/std"] = jp.mean(jp.exp(state.params["policy"]["log_std"]))
        metrics["policy/std_ceiling"] = jp.minimum(ceiling, 1e9)  # JSON has no inf
        new_state = TrainState(
            params=cap_std(params, std_ceiling(state.iteration + 1, cfg)),
            opt_state=opt_state, normalizer=normalizer, env_state=env_state,
            episodes=episodes, key=key, iteration=state.iteration + 1,
        )  # fmt: skip
        return new_state, metrics

    return iteration


def _ppo_data(nets: TeamNetworks, cfg: TrainConfig, params, stats, traj, env_state):
    """The rollout as PPO's samples (``[T, B, ...]`` leaves: observation, action,
    its log-probability, GAE advantages and value targets under the shared
    reward and each learner's own value), with the values and targets."""
    prep = preprocessor(stats, cfg.normalize_observations)
    values = nets.value(params, prep(traj.obs))  # [T, B, G]
    bootstrap = nets.value(params, prep(env_state.obs))  # [B, G]
    termination = traj.done * (1.0 - traj.truncation)
    targets, advantages = losses.compute_gae(
        traj.truncation, termination, traj.reward * cfg.reward_scaling, values, bootstrap,
        cfg.gae_lambda, cfg.discount,
    )  # fmt: skip
    data = {"obs": traj.obs, "action": traj.action, "log_prob": traj.log_prob,
            "advantages": advantages, "targets": targets}  # fmt: skip
    return data, values, targets


def _spread_episodes(env: Any, env_state: Any, key: jax.Array) -> Any:
    """Random step counts in [0, episode_length) for a batch of fresh episodes."""
    length = env.episode_length
    info = getattr(env_state, "info", None)
    if not isinstance(info, dict) or "step" not in info:
        return env_state  # an environment without episode clocks
    step = jax.random.randint(key, info["step"].shape, 0, length, dtype=info["step"].dtype)
    return env_state.replace(info={**info, "step": step})


def _rollout_metrics(
    traj, finished, env_state, num_levels: int, aggregation
) -> dict[str, jax.Array]:  # fmt: skip
    """The iteration's metrics: the trainer's episode statistics, then every
    metric the environment declares, aggregated as it declares
    (:func:`quadteam.contract.aggregate`)."""
    done = traj.done
    n_done = jp.sum(done)
    out = {
        "episode/return": jp.sum(finished["finished_return"] * done) / jp.maximum(n_done, 1),
        "episode/length": jp.sum(finished["finished_length"] * done) / jp.maximum(n_done, 1),
        "episode/count": n_done,
        "reward/total": jp.mean(traj.reward),
    }
    clash = sorted(set(out) & set(aggregation))
    if clash:
        raise ValueError(f"the environment's metrics {clash} are names the trainer computes")
    out.update(contract.aggregate(traj.metrics, done, aggregation))
    levels = env_state.info.get("level") if isinstance(env_state.info, dict) else None
    if levels is not None:
        hist = jp.sum(jax.nn.one_hot(levels, num_levels), axis=0)
        out["curriculum/level_mean"] = jp.mean(levels.astype(jp.float32))
        out["curriculum/level_max"] = jp.max(levels).astype(jp.float32)
        out["curriculum/level_hist"] = hist
    return out
