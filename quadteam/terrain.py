"""Terrain: fractal Brownian motion heightfields, zScale level buffers, height lookup.

Section III-C of the paper trains on FBM hills whose roughness, zScale, rises
by 0.05 per curriculum step.  Here zScale is the terrain's peak-to-valley
height in metres: level ``l`` has zScale ``l * zscale_step`` and level 0 is
flat.  Every level holds ``variants`` terrains drawn from different seeds, so
a team does not learn one hill by heart.

Generation is host NumPy, done once; the buffers live on the device as one
array ``[L, V, nrow, ncol]`` and each environment of a batch reads its own
``(level, variant)`` slice.  :func:`height_at` is the pure-JAX lookup of the
surface MuJoCo collides with (same triangles), used for the terrain height
under each agent (h_tr of Eq. 3) and under each foot (foot clearance).

Grid convention (MuJoCo's): row ``r`` runs along y, column ``c`` along x;
``heights[r, c]`` is the height at ``x = x0 + c * dx``, ``y = y0 + r * dy``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from quadteam.arrays import Array, namespace
from quadteam.checks import NON_NEGATIVE, POSITIVE, at_least, between, one_of, require, validate
from quadteam.curriculum import RULES

CURRICULA = RULES  # quadteam/curriculum.py holds both rules


_TERRAIN_RULES = {
    "zscale_step": POSITIVE,
    "zscale_max": NON_NEGATIVE,
    "frequency": POSITIVE,
    "octaves": at_least(1),
    "lacunarity": (lambda v: v > 1, "must exceed 1"),
    "gain": between(0, 1, open=True),
    "variants": at_least(1),
    "seed": NON_NEGATIVE,
    "curriculum": one_of(CURRICULA),
    "promote_fraction": POSITIVE,
    "demote_fraction": NON_NEGATIVE,
}


@dataclasses.dataclass(frozen=True)
class TerrainConfig:
    """The terrain curriculum's levels and the FBM that makes them."""

    zscale_step: float = 0.05
    """zScale added per level (paper: +0.05 per update)."""
    zscale_max: float = 0.0
    """Largest zScale held; 0 keeps only the flat level."""
    frequency: float = 0.2
    """FBM base frequency in cycles per metre (hills ~5 m across)."""
    octaves: int = 4
    """FBM octaves."""
    lacunarity: float = 2.0
    """Frequency ratio between octaves."""
    gain: float = 0.5
    """Amplitude ratio between octaves."""
    variants: int = 2
    """Terrains per level, from different seeds."""
    seed: int = 0
    """Seed of the whole stack: same seed, same terrains."""
    initial_level: int = 0
    """Level an environment starts at."""
    curriculum: str = "fixed"
    """How an environment's level changes: ``fixed`` (the trainer raises every
    environment's level on a schedule, Section III-C) or ``adaptive`` (at each
    reset, promote an environment whose team covered ``promote_fraction`` of
    the commanded distance, demote one that covered less than
    ``demote_fraction``, as legged_gym does)."""
    promote_fraction: float = 0.8
    """Adaptive curriculum: fraction of the commanded distance that promotes."""
    demote_fraction: float = 0.5
    """Adaptive curriculum: fraction of the commanded distance below which to demote."""

    def __post_init__(self):
        validate(self, _TERRAIN_RULES)
        require(
            self.demote_fraction < self.promote_fraction,
            "demote_fraction",
            self.demote_fraction,
            f"must be below promote_fraction={self.promote_fraction}",
        )
        require(
            0 <= self.initial_level < self.num_levels,
            "initial_level",
            self.initial_level,
            f"must lie in [0, {self.num_levels - 1}] (levels run to zscale_max / zscale_step)",
        )

    @property
    def num_levels(self) -> int:
        return int(np.floor(self.zscale_max / self.zscale_step + 1e-9)) + 1

    @property
    def zscales(self) -> np.ndarray:
        """zScale of each level, [L]: 0, 0.05, 0.10, ..."""
        return self.zscale_step * np.arange(self.num_levels)


def fbm_noise(
    shape: tuple[int, int],
    resolution: float,
    frequency: float,
    octaves: int,
    lacunarity: float,
    gain: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Fractal Brownian motion of value noise on a grid, normalized to [0, 1].

    Each octave is a lattice of uniform random values, spacing
    ``1 / (frequency * lacunarity**o)`` metres, interpolated with a quintic
    fade; octave ``o`` is weighted ``gain**o``.  Returns ``[nrow, ncol]``.
    """
    nrow, ncol = shape
    ys = np.arange(nrow) * resolution
    xs = np.arange(ncol) * resolution
    total = np.zeros(shape)
    for o in range(octaves):
        f = frequency * lacunarity**o
        gx, gy = xs * f, ys * f
        lattice = rng.uniform(-1.0, 1.0, size=(int(gy[-1]) + 2, int(gx[-1]) + 2))
        ix, iy = np.floor(gx).astype(int), np.floor(gy).astype(int)
        tx, ty = _fade(gx - ix), _fade(gy - iy)
        v00 = lattice[np.ix_(iy, ix)]
        v01 = lattice[np.ix_(iy, ix + 1)]
        v10 = lattice[np.ix_(iy + 1, ix)]
        v11 = lattice[np.ix_(iy + 1, ix + 1)]
        top = v00 + (v01 - v00) * tx[None, :]
        bottom = v10 + (v11 - v10) * tx[None, :]
        total += gain**o * (top + (bottom - top) * ty[:, None])
    span = total.max() - total.min()
    return (total - total.min()) / span if span > 0 else np.zeros(shape)


def _fade(t: np.ndarray) -> np.ndarray:
    return t * t * t * (t * (6 * t - 15) + 10)


def level_buffers(cfg: TerrainConfig, shape: tuple[int, int], resolution: float) -> np.ndarray:
    """Heights of every (level, variant), ``[L, V, nrow, ncol]`` float32, metres.

    Level ``l`` is FBM noise scaled to peak-to-valley ``zscales[l]``; level 0
    is flat.  Deterministic in ``cfg.seed``.
    """
    out = np.zeros((cfg.num_levels, cfg.variants, *shape), dtype=np.float32)
    for level, zscale in enumerate(cfg.zscales):
        if zscale == 0:
            continue
        for v in range(cfg.variants):
            rng = np.random.default_rng([cfg.seed, level, v])
            noise = fbm_noise(
                shape, resolution, cfg.frequency, cfg.octaves, cfg.lacunarity, cfg.gain, rng
            )
            out[level, v] = zscale * noise
    return out


def spawn_lift(
    heights: Array, root_xy: Array, footprints: Array, origin: tuple[float, float],
    resolution: float,
) -> Array:  # fmt: skip
    """``[A]``: how far above its flat-ground pose each robot of a new episode
    stands: at the highest terrain under any of its feet (``footprints``,
    :func:`quadteam.scene.foot_footprints`), or under its trunk where that is
    higher.  The uphill feet touch, the downhill ones hang.  At the terrain
    under the trunk alone, at zScale 0.5 every robot started with a foot
    5-37 mm inside the hills, and MuJoCo C held such a foot between the
    heightfield's prisms' side faces (opposite horizontal contact normals)
    while MJX pushed it out: most falls on MuJoCo C (lab log 46).  On a plane
    every height is 0 and so is the lift."""
    xp = namespace(heights, root_xy)
    ground = height_at(heights, root_xy, origin, resolution)  # [A]
    under_feet = height_at(heights, footprints, origin, resolution)  # [A, 4, 5]
    return xp.maximum(ground, under_feet.max(axis=(-2, -1)))


def height_at(heights: Array, xy: Array, origin: tuple[float, float], resolution: float) -> Array:
    """Terrain height under points, on MuJoCo's triangulated heightfield surface.

    Args:
      heights: ``[nrow, ncol]`` grid heights (metres).
      xy: ``[..., 2]`` world positions.
      origin: world (x, y) of grid point ``[0, 0]`` (the heightfield's lower corner).
      resolution: grid spacing (metres), equal along x and y.

    Returns:
      ``[...]`` heights.  Each grid cell is split along the diagonal from
      ``(c, r)`` to ``(c+1, r+1)``, as MuJoCo does; points off the grid take
      the nearest edge cell's plane, clamped to that cell.
    """
    jp = namespace(heights, xy)
    nrow, ncol = heights.shape
    gx = (xy[..., 0] - origin[0]) / resolution
    gy = (xy[..., 1] - origin[1]) / resolution
    c = jp.clip(jp.floor(gx), 0, ncol - 2).astype(jp.int32)
    r = jp.clip(jp.floor(gy), 0, nrow - 2).astype(jp.int32)
    fx = jp.clip(gx - c, 0.0, 1.0)
    fy = jp.clip(gy - r, 0.0, 1.0)
    z00 = heights[r, c]
    z10 = heights[r, c + 1]  # one step along x
    z01 = heights[r + 1, c]  # one step along y
    z11 = heights[r + 1, c + 1]
    upper = z00 + fx * (z11 - z01) + fy * (z01 - z00)  # triangle (0,0) (1,1) (0,1)
    lower = z00 + fx * (z10 - z00) + fy * (z11 - z10)  # triangle (0,0) (1,0) (1,1)
    return jp.where(fy > fx, upper, lower)
