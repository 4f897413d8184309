"""The terrain curriculum, both of its rules in one place (Section III-C).

Levels index the zScale-ordered heightfield buffers (:mod:`quadteam.terrain`):
level ``l`` has zScale ``l * zscale_step``, level 0 is flat.

* ``fixed`` (the paper): every environment's level rises by one every
  ``every`` training iterations, from ``initial_level`` up to the last level.
  The paper's "after every 200 time steps" is read as 200 iterations
  (``TrainConfig.curriculum_every``): 200 control steps is half an episode.
* ``adaptive`` (legged_gym): at each reset an environment whose team covered
  at least ``promote_fraction`` of the commanded distance moves up a level,
  one that covered less than ``demote_fraction`` moves down.

The environment holds a :class:`Curriculum` (``env.curriculum``) and
consults it at every reset; the trainer asks it only for the fixed rule's
level of an iteration.
"""

from __future__ import annotations

import dataclasses

from quadteam.arrays import Array, namespace

RULES = ("fixed", "adaptive")


@dataclasses.dataclass(frozen=True)
class Curriculum:
    """One environment's curriculum: its rule and its levels."""

    rule: str
    num_levels: int
    initial_level: int = 0
    promote_fraction: float = 0.8
    demote_fraction: float = 0.5

    @classmethod
    def from_terrain(cls, terrain_cfg, num_levels: int) -> Curriculum:
        """The curriculum a :class:`~quadteam.terrain.TerrainConfig` describes."""
        return cls(
            rule=terrain_cfg.curriculum,
            num_levels=num_levels,
            initial_level=terrain_cfg.initial_level,
            promote_fraction=terrain_cfg.promote_fraction,
            demote_fraction=terrain_cfg.demote_fraction,
        )

    def is_scheduled(self, every: int) -> bool:
        """Whether the trainer sets levels by iteration (the fixed rule, with levels to climb)."""
        return self.rule == "fixed" and self.num_levels > 1 and every > 0

    def scheduled_level(self, iteration: Array, every: int) -> Array:
        """The fixed rule's level for training ``iteration`` (0-based)."""
        jp = namespace(iteration)
        return jp.minimum(self.initial_level + iteration // every, self.num_levels - 1)

    def level_after(
        self,
        level: Array,
        next_level: Array,
        distance: Array,
        commanded_distance: Array,
    ) -> Array:
        """The level of the episode that follows one that just ended.

        ``next_level`` is what :meth:`quadteam.env.TeamEnv.set_level` asked
        for (the fixed rule's); the adaptive rule decides from the ended
        episode's ``distance`` against its ``commanded_distance``.
        """
        if self.rule == "adaptive":
            return adaptive_level(
                level,
                distance,
                commanded_distance,
                self.num_levels,
                self.promote_fraction,
                self.demote_fraction,
            )
        return next_level


def adaptive_level(
    level: Array,
    distance: Array,
    commanded_distance: Array,
    num_levels: int,
    promote_fraction: float,
    demote_fraction: float,
) -> Array:
    """The next level of an environment whose episode just ended (legged_gym's rule).

    Promote when the team covered at least ``promote_fraction`` of the
    commanded distance, demote when it covered less than ``demote_fraction``;
    levels stay in ``[0, num_levels - 1]``.  All arguments ``[...]``.
    """
    jp = namespace(level, distance, commanded_distance)
    up = distance >= promote_fraction * commanded_distance
    down = distance < demote_fraction * commanded_distance
    step = jp.where(up, 1, jp.where(down, -1, 0))
    return jp.clip(level + step, 0, num_levels - 1).astype(jp.asarray(level).dtype)
