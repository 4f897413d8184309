"""A small cooperative task with the TeamEnv contract, for trainer tests.

Four point agents on a plane share one reward: minus the mean distance of
each agent to its own target.  Each agent sees every agent's position and
target (ego first, as TeamEnv orders rows) and moves by its 2-D action.
It compiles in a second and is learnable in a few PPO iterations, so the
trainer's tests can show learning on a CPU; the real environment's training
is shown on a GPU run (see the trainer's issue).
"""

import jax
import jax.numpy as jp

from quadteam.env import State
from quadteam.observations import cyclic_order


class PointTeam:
    def __init__(self, num_agents=4, episode_length=20):
        self.num_agents = num_agents
        self.action_size = 2
        self.observation_size = 4 * num_agents
        self.episode_length = episode_length
        angles = 2 * jp.pi * jp.arange(num_agents) / num_agents
        self.targets = jp.stack([jp.cos(angles), jp.sin(angles)], -1)  # [A, 2]
        # The rest of quadteam.contract.TrainableEnv: no terrain levels.
        self.num_levels = 1
        self.curriculum = None
        self.metric_aggregation = {"reward/distance": "mean"}

    def set_level(self, state, level):
        return state  # one level only

    def _obs(self, pos):
        blocks = jp.concatenate([pos, self.targets], -1)  # [A, 4]
        return blocks[cyclic_order(self.num_agents)].reshape(self.num_agents, -1)

    def _reward(self, pos):
        return -jp.mean(jp.linalg.norm(pos - self.targets, axis=-1))

    def reset(self, rng):
        rng, key = jax.random.split(rng)
        pos = jax.random.uniform(key, (self.num_agents, 2), minval=-1.5, maxval=1.5)
        info = {"rng": rng, "step": jp.zeros((), jp.int32), "truncation": jp.zeros(())}
        return State(
            pos, self._obs(pos), jp.zeros(()), jp.zeros(()), {"reward/distance": jp.zeros(())}, info
        )

    def step(self, state, action):
        pos = state.data + 0.1 * jp.clip(action, -1.0, 1.0)
        step = state.info["step"] + 1
        done = (step >= self.episode_length).astype(jp.float32)
        reward = self._reward(pos)
        fresh = self.reset(state.info["rng"])
        pos_next = jp.where(done > 0, fresh.data, pos)
        info = {
            "rng": fresh.info["rng"],
            "step": jp.where(done > 0, 0, step),
            "truncation": done,
        }
        return State(pos_next, self._obs(pos_next), reward, done, {"reward/distance": reward}, info)

    def state_to_checkpoint(self, state):
        return {
            "data": state.data,
            "obs": state.obs,
            "reward": state.reward,
            "done": state.done,
            "metrics": state.metrics,
            "info": state.info,
        }

    def state_from_checkpoint(self, tree):
        return State(
            tree["data"], tree["obs"], tree["reward"], tree["done"], tree["metrics"], tree["info"]
        )
