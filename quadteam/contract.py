"""What the trainer may use of an environment, and of a physics backend, written down.

:class:`TrainableEnv` is Brax's ``Env`` interface (``reset(rng) -> State``,
``step(state, action) -> State``, one environment, ``vmap`` for a batch)
plus what a team's trainer needs: the agent axis and sizes, the terrain
levels and their curriculum, the episode length, checkpoint
(de)serialisation, and the metrics ``step`` reports with how each is
aggregated over an iteration (:data:`AGGREGATIONS`).  The trainer reads an
environment through this alone, logs every declared metric, and refuses a
metric the environment did not declare (nothing is dropped by its name).
:class:`TeamEnv <quadteam.env.TeamEnv>` and the tests' toy team satisfy it
(a test checks both).

:class:`Physics` is the seam of :mod:`quadteam.physics`: what the
environment asks of MJX or MuJoCo C.  Its data is whatever the backend
carries from one control step to the next (``mjx.Data``, or
:class:`quadteam.physics.PhysicsData`); the environment reads it only through
:func:`quadteam.readings.read` (``qpos``, ``qvel``, ``sensordata``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

from quadteam.arrays import Array

AGGREGATIONS = {
    "mean": "the mean over every environment and step of the iteration",
    "sum": "the sum over the iteration (an event: how many episodes ended so)",
    "done_mean": "the mean over the steps that ended an episode (the finished "
    "episode's value; 0 where none ended)",
}
"""How a declared metric becomes the iteration's one number."""


@runtime_checkable
class TrainableEnv(Protocol):
    """An environment the team trainer (:func:`quadteam.ppo.train.make_train`) can train on."""

    num_agents: int
    observation_size: int
    action_size: int
    num_levels: int
    """Terrain levels (1: none); ``state.info["level"]`` holds each environment's."""
    episode_length: int
    """Control steps before truncation (``state.info["step"]`` counts them)."""

    @property
    def curriculum(self) -> Any | None:
        """The terrain curriculum (:class:`quadteam.curriculum.Curriculum`), or None."""

    @property
    def metric_aggregation(self) -> Mapping[str, str]:
        """Every key of ``state.metrics`` and how the trainer aggregates it
        (a key of :data:`AGGREGATIONS`)."""

    def reset(self, rng: Array) -> Any: ...

    def step(self, state: Any, action: Array) -> Any: ...

    def set_level(self, state: Any, level: Array) -> Any: ...

    def state_to_checkpoint(self, state: Any) -> dict: ...

    def state_from_checkpoint(self, tree: dict) -> Any: ...


@runtime_checkable
class Physics(Protocol):
    """A physics backend: advances one environment's (or a batch's) state by one
    control step at fixed controls."""

    name: str
    """``mjx`` or ``mujoco``."""

    def make_data(self) -> Any:
        """The state of a fresh episode's physics, before the reset places the team."""

    def step(self, data: Any, level: Array, variant: Array, params: Array | None = None) -> Any:
        """``data`` after ``n_substeps`` physics steps on terrain ``(level, variant)``;
        ``params``: one environment's randomized model values, or None."""


def aggregate(metrics: Mapping[str, Array], done: Array, how: Mapping[str, str]) -> dict:
    """The iteration's number of each metric (``[T, B]`` arrays), as ``how`` declares.

    A metric ``step`` reported but did not declare, or one declared and not
    reported, is an error at trace time, naming it.
    """
    import jax.numpy as jp

    undeclared = sorted(set(metrics) - set(how))
    missing = sorted(set(how) - set(metrics))
    if undeclared or missing:
        raise ValueError(
            f"the environment's metrics do not match its metric_aggregation: "
            f"undeclared {undeclared}, declared but not reported {missing}"
        )
    n_done = jp.maximum(jp.sum(done), 1)
    out = {}
    for name, v in metrics.items():
        rule = how[name]
        if rule == "mean":
            out[name] = jp.mean(v)
        elif rule == "sum":
            out[name] = jp.sum(v)
        elif rule == "done_mean":
            out[name] = jp.sum(v * done) / n_done
        else:
            raise ValueError(f"metric {name}: unknown aggregation {rule!r} "
                             f"(one of {', '.join(AGGREGATIONS)})")  # fmt: skip
    return out
