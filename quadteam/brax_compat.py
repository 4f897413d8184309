"""The team seen as one brax agent, for brax's stock PPO (a throughput baseline).

``SingleAgentView(env)`` has brax's ``Env`` interface: a 196-number
observation (row 0, the canonical team order) and one 48-wide action (all
four robots' joint targets).  The team environment resets itself and marks
truncation, so brax needs no episode or auto-reset wrapper:
``wrap_env_fn=vmap_only`` batches it and nothing more.
"""

from __future__ import annotations

# MJX first, through quadteam's quiet import: brax imports it too, and would
# print its two "Failed to import warp" lines.
import quadteam.mjx_import  # noqa: F401

# isort: split
import contextlib
import time
from typing import Any

import jax
import jax.numpy as jp
import numpy as np
from brax.envs.base import State as BraxState
from brax.envs.wrappers.training import VmapWrapper
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from quadteam.env import TeamEnv


class SingleAgentView:
    """brax ``Env`` interface over :class:`TeamEnv`; the team state rides in ``pipeline_state``."""

    def __init__(self, env: TeamEnv):
        if env.config.observation != "paper":  # row 0 must be the whole team's
            raise ValueError(f"brax's PPO reads observation row 0 for the team: it needs the "
                             f"paper observation, not {env.config.observation}")  # fmt: skip
        self.env = env
        self.observation_size = env.observation_size
        self.action_size = env.num_agents * env.action_size
        self.backend = "mjx"

    @property
    def unwrapped(self):
        return self

    def _wrap(self, state) -> BraxState:
        return BraxState(
            pipeline_state=state,
            obs=state.obs[0],
            reward=state.reward,
            done=state.done,
            metrics={},
            # brax's acting loop reads these three; its episode-metric
            # logging is off (log_training_metrics=False), so none are kept.
            info={
                "truncation": state.info["truncation"],
                "episode_done": state.done,
                "episode_metrics": {"reward": state.reward},
            },
        )

    def reset(self, rng: jax.Array) -> BraxState:
        return self._wrap(self.env.reset(rng))

    def step(self, state: BraxState, action: jax.Array) -> BraxState:
        action = action.reshape(self.env.num_agents, self.env.action_size)
        return self._wrap(self.env.step(state.pipeline_state, action))


def vmap_only(env: Any, **_: Any) -> VmapWrapper:
    """``wrap_env_fn`` for brax's ``ppo.train``: batching only."""
    return VmapWrapper(env)


@contextlib.contextmanager
def _device_put_replicated_shim():
    """brax 0.14.2's PPO calls ``jax.device_put_replicated``, gone from jax 0.10
    (google/brax#671).  For the baseline's duration only, put back JAX's own
    suggested drop-in: stack along a new device axis, sharded over it."""
    if hasattr(jax, "device_put_replicated") and _works(jax.device_put_replicated):
        yield
        return

    def device_put_replicated(x, devices):
        mesh = Mesh(np.array(devices), ("d",))
        sharding = NamedSharding(mesh, PartitionSpec("d"))
        return jax.tree.map(lambda y: jax.device_put(jp.stack([y] * len(devices)), sharding), x)

    jax.device_put_replicated = device_put_replicated
    try:
        yield
    finally:
        del jax.device_put_replicated


def _works(fn) -> bool:
    try:
        fn(jp.zeros(()), jax.local_devices()[:1])
        return True
    except AttributeError:
        return False


def measure_brax_ppo(
    env: TeamEnv,
    num_envs: int,
    unroll_length: int,
    num_minibatches: int,
    iterations: int,
    hidden: tuple[int, ...] = (128, 256, 256),
) -> dict:
    """Env steps/s of brax's ``ppo.train`` on the same env, batch and unroll.

    brax reports ``training/sps`` per evaluation epoch; the first two epochs
    compile (their input shardings differ), the last one's figure is clean.
    """
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    batch_size = num_envs // num_minibatches  # one unroll of every env per update
    per_iteration = num_envs * unroll_length
    sps: list[float] = []

    def progress(_, metrics):
        if "training/sps" in metrics:
            sps.append(float(metrics["training/sps"]))

    t0 = time.perf_counter()
    with _device_put_replicated_shim():
        ppo.train(
            environment=SingleAgentView(env),
            num_timesteps=per_iteration * iterations,
            wrap_env_fn=vmap_only,
            episode_length=env.config.episode_length,
            num_envs=num_envs,
            batch_size=batch_size,
            unroll_length=unroll_length,
            num_minibatches=num_minibatches,
            num_updates_per_batch=4,
            discounting=0.996,
            learning_rate=5e-4,
            num_evals=4,
            run_evals=False,
            network_factory=lambda *a, **k: ppo_networks.make_ppo_networks(
                *a, **k, policy_hidden_layer_sizes=hidden, value_hidden_layer_sizes=hidden
            ),
            progress_fn=progress,
        )
    return {
        "num_envs": num_envs,
        "unroll_length": unroll_length,
        "wall_s": time.perf_counter() - t0,
        "env_steps_per_s": sps[-1] if sps else float("nan"),
        "sps_per_epoch": sps,
    }
