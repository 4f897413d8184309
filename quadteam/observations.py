"""The observation vector of Section II-B, index by index, in one place.

For four agents it has 196 numbers: a 46-number block per agent and a
12-number payload block.  Every agent's network reads the whole vector
(Section III-B).  Row ``i`` of the environment's ``obs [A, 196]`` lists agent
``i``'s block first, then the other agents in cyclic order (``i+1, i+2, ...``),
then the payload: each network sees itself in the same place, and row 0 is
the canonical team order (agent 0, 1, 2, 3), which the centralized baseline
reads.

Agent block (:data:`AGENT_LAYOUT`, offsets within the block):

====  =====  ===============================================================
 idx  name   meaning
====  =====  ===============================================================
 0    h      trunk height above the terrain beneath it (m)
 1-3  theta  trunk orientation: roll, pitch, yaw (rad, ZYX Euler, world)
 4-15 q      joint positions minus the standing pose (rad), LF RF LH RH x
             HAA HFE KFE
16-27 qd     joint velocities (rad/s)
28-30 v      trunk linear velocity, trunk frame (m/s)
31-33 omega  trunk angular velocity, trunk frame (rad/s)
34-37 I      contact state of the four feet (1 touching terrain, else 0)
38-39 p_R    agent position in the payload frame, x-y (m)
 40   h_tgt  target height above the terrain, Eq. 3 (m)
41-42 v_tgt  target velocity (Appendix A) in the agent's heading frame (m/s)
 43   e_v    linear velocity tracking difference ||v_tgt - v||, x-y, world
 44   e_w    yaw-rate tracking difference, commanded minus actual (rad/s)
 45   s_vr   distance from the agent's CoM to its vertex, x-y (m)
====  =====  ===============================================================

Payload block (:data:`PAYLOAD_LAYOUT`): p (3, world, relative to the spawn
point), theta (3, roll pitch yaw), v (3, world), omega (3, world).

Under ``observation = "scan"`` (beyond the paper; legged_gym's
``measured_heights``) row ``i`` is the paper's row, unchanged, with robot
``i``'s own terrain height scan appended at its end (:class:`ScanConfig`,
:func:`scan_rows`): ``A*46 + 12 + K`` numbers, 208 for four robots on the
default grid.

=========  =====  ==========================================================
 idx       name   meaning
=========  =====  ==========================================================
 A*46+12   scan   terrain height at K points of a grid in the robot's heading
 ... +K-1         frame (x ahead, y left; point k is ``(x[k // len(y)],
                  y[k % len(y)])``) minus the terrain height beneath its
                  trunk (m), clipped to +-1 m; 0 everywhere on flat ground
=========  =====  ==========================================================
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from quadteam import spatial, targets
from quadteam.arrays import Array, namespace
from quadteam.checks import validate

AGENT_LAYOUT: tuple[tuple[str, int], ...] = (
    ("h", 1),
    ("theta", 3),
    ("q", 12),
    ("qd", 12),
    ("v", 3),
    ("omega", 3),
    ("contact", 4),
    ("p_R", 2),
    ("h_tgt", 1),
    ("v_tgt", 2),
    ("e_v", 1),
    ("e_w", 1),
    ("s_vr", 1),
)
PAYLOAD_LAYOUT: tuple[tuple[str, int], ...] = (("p", 3), ("theta", 3), ("v", 3), ("omega", 3))
AGENT_SIZE = sum(n for _, n in AGENT_LAYOUT)  # 46
PAYLOAD_SIZE = sum(n for _, n in PAYLOAD_LAYOUT)  # 12


OBSERVATIONS = ("paper", "local", "scan")
"""``ScenarioConfig.observation``: the paper's team-wide vector, each robot's
own, or the paper's with each robot's terrain height scan appended."""


def observation_size(num_agents: int, mode: str = "paper", scan: ScanConfig | None = None) -> int:
    """Length of the vector each agent reads: 196 for four agents (the paper's),
    :data:`LOCAL_SIZE` for any team (``local``), the paper's plus the K points
    of ``scan`` (default :class:`ScanConfig`'s 12) under ``scan``."""
    if mode == "local":
        return LOCAL_SIZE
    if mode not in ("paper", "scan"):
        raise ValueError(
            f"observation={mode!r} is unknown; choose one of {', '.join(OBSERVATIONS)}"
        )
    paper = num_agents * AGENT_SIZE + PAYLOAD_SIZE
    return paper + (scan or ScanConfig()).size if mode == "scan" else paper


def slices(layout: tuple[tuple[str, int], ...]) -> dict[str, slice]:
    """Name -> slice within a block."""
    out, start = {}, 0
    for name, n in layout:
        out[name] = slice(start, start + n)
        start += n
    return out


AGENT_SLICES = slices(AGENT_LAYOUT)
PAYLOAD_SLICES = slices(PAYLOAD_LAYOUT)


def agent_index(num_agents: int, row: int, agent: int, name: str) -> slice:
    """Where ``agent``'s ``name`` sits in observation row ``row`` (cyclic order)."""
    position = (agent - row) % num_agents
    s = AGENT_SLICES[name]
    base = position * AGENT_SIZE
    return slice(base + s.start, base + s.stop)


def payload_index(num_agents: int, name: str) -> slice:
    """Where the payload's ``name`` sits in every observation row."""
    s = PAYLOAD_SLICES[name]
    base = num_agents * AGENT_SIZE
    return slice(base + s.start, base + s.stop)


def agent_block(**fields: Array) -> Array:
    """Concatenates per-agent fields in :data:`AGENT_LAYOUT` order: ``[A, 46]``.

    Each field is ``[A]`` or ``[A, n]`` with ``n`` as in the layout.
    """
    jp = namespace(*fields.values())
    parts = []
    for name, n in AGENT_LAYOUT:
        x = fields[name]
        x = x[:, None] if x.ndim == 1 else x
        if x.shape[-1] != n:
            raise ValueError(f"observation field {name} has width {x.shape[-1]}, expected {n}")
        parts.append(x)
    return jp.concatenate(parts, axis=-1)


def payload_block(**fields: Array) -> Array:
    """Concatenates payload fields in :data:`PAYLOAD_LAYOUT` order: ``[12]``."""
    jp = namespace(*fields.values())
    return jp.concatenate([fields[name] for name, _ in PAYLOAD_LAYOUT])


# Which observation fields each ObsNoiseConfig value perturbs.
NOISE_FIELDS = {
    "joint_pos": ("q",), "joint_vel": ("qd",), "base_euler": ("theta",),
    "base_angvel": ("omega",), "base_vel": ("v",),
}  # fmt: skip


def noise_scales(noise) -> tuple[np.ndarray, np.ndarray]:
    """Half-widths of the uniform sensor noise (:class:`quadteam.config.ObsNoiseConfig`)
    for one agent block ``[46]`` and the payload block ``[12]``."""
    agent = np.zeros(AGENT_SIZE, np.float32)
    for key, names in NOISE_FIELDS.items():
        for name in names:
            agent[AGENT_SLICES[name]] = getattr(noise, key)
    return agent, np.full(PAYLOAD_SIZE, noise.payload, np.float32)


def cyclic_order(num_agents: int) -> np.ndarray:
    """``[A, A]``: row i lists agents i, i+1, ... (mod A)."""
    a = np.arange(num_agents)
    return (a[:, None] + a[None, :]) % num_agents


def assemble(agent_blocks: Array, payload: Array) -> Array:
    """Every agent's observation, ``[A, A*46 + 12]``, from ``[A, 46]`` and ``[12]``."""
    jp = namespace(agent_blocks, payload)
    num_agents = agent_blocks.shape[0]
    team = agent_blocks[cyclic_order(num_agents)].reshape(num_agents, -1)
    return jp.concatenate([team, jp.broadcast_to(payload, (num_agents, payload.shape[0]))], -1)


def blocks(
    kin, command: Array, tgt: dict, standing: Array, frame_yaw: Array | None = None
) -> tuple[Array, Array]:
    """Section II-B's observation of one step, before it is assembled per row.

    Args:
      kin: :class:`quadteam.readings.Readings` of the step.
      command: ``[3]`` (forward, lateral, yaw rate).
      tgt: the step's :func:`quadteam.targets.team_targets`.
      standing: ``[12]`` the standing pose the joint angles are read against.
      frame_yaw: ``[]`` or None (the paper's world frame): the yaw of the frame
        the world-frame fields are read in (:data:`FRAMES`' ``command``).

    Returns:
      ``([A, 46], [12])``: every agent's block and the payload's;
      :func:`assemble` makes the rows each network reads.
    """
    jp = namespace(kin.agent_pos, command, standing)
    payload_xy, payload_yaw = kin.payload_pos[:2], kin.payload_euler[2]
    agent_xy = kin.agent_pos[:, :2]
    to_payload = targets.rot_z(-payload_yaw)
    agent_heading = targets.rot_z(-kin.agent_euler[:, 2])  # [A, 2, 2]
    world_yaw_rate = spatial.to_world(kin.agent_rot, kin.agent_angvel)[:, 2]
    agent = agent_block(
        h=kin.agent_pos[:, 2] - kin.agent_terrain,
        theta=kin.agent_euler,
        q=kin.joint_pos - standing,
        qd=kin.joint_vel,
        v=spatial.to_local(kin.agent_rot, kin.agent_vel),
        omega=kin.agent_angvel,
        contact=kin.foot_contact,
        p_R=(agent_xy - payload_xy) @ to_payload.T,
        h_tgt=tgt["height"] - kin.agent_terrain,
        v_tgt=jp.einsum("aij,aj->ai", agent_heading, tgt["velocity"]),
        e_v=jp.linalg.norm(tgt["velocity"] - kin.agent_vel[:, :2], axis=-1),
        e_w=command[2] - world_yaw_rate,
        s_vr=jp.linalg.norm(tgt["vertex"] - agent_xy, axis=-1),
    )
    payload = payload_block(
        p=kin.payload_pos, theta=kin.payload_euler, v=kin.payload_vel, omega=kin.payload_angvel
    )
    if frame_yaw is None:
        return agent, payload
    return in_frame(agent, payload, frame_yaw)


FRAMES = ("world", "command")
"""``ScenarioConfig.observation_frame``: where the observation's world-frame
fields (every robot's and the payload's yaw; the payload's position,
velocity and angular velocity) are read.  ``world`` is the paper's;
``command`` is the frame of the commanded heading (the integral of the
commanded yaw rate since the episode began, ``info["heading"]``), which
turns with the command (beyond the paper): a team tracking a turn reads
the yaws and velocities a team walking straight reads (the yaws are then
the heading errors r_aa counts), where in the world frame they drift
further from them the longer it turns.  The payload's position from its
spawn point stays a point on the arc, turned.  The two frames give the
same numbers while the yaw-rate command is 0."""


def in_frame(agent: Array, payload: Array, frame_yaw: Array) -> tuple[Array, Array]:
    """The blocks of :func:`blocks` with their world-frame fields read in the
    frame of yaw ``frame_yaw`` (``[]``): the yaws less it (wrapped), the
    payload's x-y position, velocity and angular velocity turned by minus it.
    Roll and pitch (ZYX Euler) and the z components do not change; at a
    heading of 0 nothing does (the very numbers, not a rounding of them)."""
    jp = namespace(agent, payload, frame_yaw)
    agent_in, payload_in = agent, payload

    def less(angle):  # wrapped only where it leaves [-pi, pi): exact at a heading of 0
        d = angle - frame_yaw
        return jp.where((d >= -jp.pi) & (d < jp.pi), d, targets.wrap_angle(d))

    yaw = AGENT_SLICES["theta"].start + 2
    agent = jp.concatenate([agent[:, :yaw], less(agent[:, yaw : yaw + 1]), agent[:, yaw + 1 :]], -1)
    parts = []
    for name, _ in PAYLOAD_LAYOUT:
        x = payload[PAYLOAD_SLICES[name]]
        if name == "theta":
            x = jp.concatenate([x[:2], less(x[2:])])
        else:  # p, v, omega: x-y turned, z as it is
            x = _in_frame_xy(x, frame_yaw)
        parts.append(x)
    unturned = frame_yaw == 0
    return (jp.where(unturned, agent_in, agent),
            jp.where(unturned, payload_in, jp.concatenate(parts)))  # fmt: skip


def turn_xy(xy: Array, frame_yaw: Array) -> Array:
    """World x-y vectors ``[N, 2]`` read in the frame of yaw ``frame_yaw``, written
    out element by element (no matrix product a GPU might round in TF32)."""
    jp = namespace(xy, frame_yaw)
    c, s = jp.cos(frame_yaw), jp.sin(frame_yaw)
    return jp.stack([c * xy[:, 0] + s * xy[:, 1], c * xy[:, 1] - s * xy[:, 0]], -1)


# --- The local observation: one robot's own view, the same size for any team --
#
# ``observation = "local"`` (beyond the paper; decMBC and decPLM's setting):
# a robot reads its own block (:data:`AGENT_LAYOUT`, whose targets are its
# own vertex's), where its vertex and the payload are seen from its own
# trunk, and its two neighbours on the payload's perimeter (the vertices
# before and after its own, counter-clockwise: :func:`quadteam.scene.
# vertex_offsets`) as relative positions and velocities.  Nothing in it
# counts or orders the team, so one network reads it for any N (2-8; with
# two robots both neighbours are the other one).  "Heading frame": rotated
# by minus the robot's own yaw, x ahead and y to its left.

NEIGHBOUR_LAYOUT: tuple[tuple[str, int], ...] = (
    ("p", 2),  # its trunk minus mine, x-y, my heading frame (m)
    ("v", 2),  # its trunk velocity minus mine, x-y, my heading frame (m/s)
    ("yaw", 1),  # its yaw minus mine, wrapped (rad)
    ("s_vr", 1),  # its distance to its own vertex (m)
)
NEIGHBOURS = ("prev", "next")
LOCAL_LAYOUT: tuple[tuple[str, int], ...] = (
    *AGENT_LAYOUT,
    ("vertex", 2),  # my vertex minus my trunk, x-y, heading frame (m)
    ("payload_p", 3),  # payload centre minus my trunk: x-y heading frame, z (m)
    ("payload_theta", 3),  # payload roll, pitch, and yaw minus mine (rad)
    ("payload_v", 3),  # payload velocity: x-y heading frame, z (m/s)
    ("payload_omega", 3),  # payload angular velocity, world or command frame (rad/s)
    *((f"{n}_{name}", k) for n in NEIGHBOURS for name, k in NEIGHBOUR_LAYOUT),
)
LOCAL_SLICES = slices(LOCAL_LAYOUT)
LOCAL_SIZE = sum(n for _, n in LOCAL_LAYOUT)  # 72


def local_rows(agent_blocks: Array, kin, tgt: dict, frame_yaw: Array | None = None) -> Array:
    """Every robot's local observation, ``[A, LOCAL_SIZE]``, from its paper block
    ``[A, 46]`` (of :func:`blocks`, noise included, in the frame of
    ``frame_yaw``) and the step's readings.  Of what it adds only the payload's
    angular velocity is a world-frame field; ``frame_yaw`` turns it too."""
    jp = namespace(agent_blocks, kin.agent_pos)
    num_agents = agent_blocks.shape[0]
    yaw = kin.agent_euler[:, 2]
    heading = targets.rot_z(-yaw)  # [A, 2, 2]

    def mine(xy):  # [A, 2] world -> each robot's heading frame
        return jp.einsum("aij,aj->ai", heading, xy)

    xy, vel = kin.agent_pos[:, :2], kin.agent_vel[:, :2]
    d = kin.payload_pos[None, :] - kin.agent_pos
    payload_v = jp.broadcast_to(kin.payload_vel, (num_agents, 3))
    s_vr = agent_blocks[:, AGENT_SLICES["s_vr"]]
    parts = [
        agent_blocks,
        mine(tgt["vertex"] - xy),
        mine(d[:, :2]), d[:, 2:],
        jp.broadcast_to(kin.payload_euler[:2], (num_agents, 2)),
        targets.wrap_angle(kin.payload_euler[2] - yaw)[:, None],
        mine(payload_v[:, :2]), payload_v[:, 2:],
        jp.broadcast_to(_in_frame_xy(kin.payload_angvel, frame_yaw), (num_agents, 3)),
    ]  # fmt: skip
    agents = np.arange(num_agents)
    for shift in (-1, 1):  # prev, next
        j = (agents + shift) % num_agents
        parts += [mine(xy[j] - xy), mine(vel[j] - vel),
                  targets.wrap_angle(yaw[j] - yaw)[:, None], s_vr[j]]  # fmt: skip
    return jp.concatenate(parts, axis=-1)


def _in_frame_xy(v: Array, frame_yaw: Array | None) -> Array:
    """A world vector ``[3]`` with its x-y read in the frame of ``frame_yaw`` (None: as it is)."""
    if frame_yaw is None:
        return v
    jp = namespace(v, frame_yaw)
    return jp.where(frame_yaw == 0, v, jp.concatenate([turn_xy(v[None, :2], frame_yaw)[0], v[2:]]))


def local_noise_scales(noise) -> np.ndarray:
    """Half-widths of the sensor noise for one local row ``[LOCAL_SIZE]``: the
    robot's own block as in the paper's; what it sees of the payload and of
    its neighbours: positions with the payload's noise (``noise.payload``),
    angles with ``base_euler``, velocities with ``base_vel`` and the payload's
    angular velocity with ``base_angvel``."""
    agent, _ = noise_scales(noise)
    row = np.zeros(LOCAL_SIZE, np.float32)
    row[:AGENT_SIZE] = agent
    for name, _n in LOCAL_LAYOUT[len(AGENT_LAYOUT) :]:
        if name == "payload_omega":
            scale = noise.base_angvel
        elif name.endswith("_v"):
            scale = noise.base_vel
        elif name.endswith(("_yaw", "_theta")):
            scale = noise.base_euler
        else:
            scale = noise.payload
        row[LOCAL_SLICES[name]] = scale
    return row


# --- The terrain height scan: what lies ahead of each robot's feet ----------
#
# ``observation = "scan"``: blind on rough ground, the terrain team fell in
# 11-16 of 64 starts at zScale 0.5, each fall a robot tipping at 1-4 s.
# legged_gym's standard remedy is a grid of terrain heights around the
# trunk, read in the robot's heading frame (its yaw alone: a scan does not
# pitch with the trunk) and relative to the ground beneath it, so a robot
# sees the step it is about to walk onto and not where on the map it is.

SCAN_CLIP = 1.0
"""The scan's values are clipped to +-this (m): what lies further above or
below is a wall or a drop to a walking robot either way."""
SCAN_MIN_VAR = 1e-4
"""(1 cm)^2: the least variance :func:`scan_variance` gives a scan point, so
that on a plane the sensor noise alone (+-2 cm at the reference) is not
magnified into the normalizer's clip."""
SCAN_REACH = 2.0  # a grid point further than this from the trunk (m) is no robot's scan


def _grid_axis(v: tuple[float, ...]) -> bool:
    """1-16 offsets, increasing (no point twice), each within reach."""
    return 0 < len(v) <= 16 and all(abs(p) <= SCAN_REACH for p in v) and list(v) == sorted(set(v))


_GRID_AXIS = (_grid_axis, f"needs 1-16 increasing offsets within +-{SCAN_REACH} m")


@dataclasses.dataclass(frozen=True)
class ScanConfig:
    """The grid of the terrain height scan (``ScenarioConfig.scan``; read only
    under ``observation = "scan"``): offsets from the trunk in the robot's
    heading frame, every ``x`` with every ``y``, K = len(x) * len(y) points.
    The default, 12 points from 0.3 m behind to 0.6 m ahead and 0.25 m to
    either side, covers the ground under the feet of an ANYmal-sized robot
    (Table II: a 0.55 m stance) and one stride ahead of them."""

    x: tuple[float, ...] = (-0.3, 0.0, 0.3, 0.6)
    """Offsets ahead of the trunk (m; negative: behind)."""
    y: tuple[float, ...] = (-0.25, 0.0, 0.25)
    """Offsets to the robot's left (m; negative: right)."""

    def __post_init__(self):
        validate(self, {"x": _GRID_AXIS, "y": _GRID_AXIS})

    @property
    def size(self) -> int:
        """K: the scan's numbers per robot."""
        return len(self.x) * len(self.y)

    def points(self) -> np.ndarray:
        """``[K, 2]`` (x, y) of the grid, heading frame; point k is
        ``(x[k // len(y)], y[k % len(y)])``."""
        gx, gy = np.meshgrid(np.asarray(self.x), np.asarray(self.y), indexing="ij")
        return np.stack([gx.ravel(), gy.ravel()], axis=-1).astype(np.float32)


def scan_rows(kin, terrain_under: Callable[[Array], Array], points: np.ndarray) -> Array:
    """Every robot's terrain height scan, ``[A, K]`` (m).

    Args:
      kin: :class:`quadteam.readings.Readings` of the step (trunk positions,
        yaws and the terrain beneath each trunk).
      terrain_under: terrain height under world points ``[..., 2]`` of the
        episode's terrain (``TeamWorld.terrain_height`` on its heights).
      points: ``[K, 2]`` the grid in the heading frame (:meth:`ScanConfig.points`).

    Returns:
      The terrain height at each grid point, rotated by the robot's yaw about
      its trunk, minus the height beneath the trunk, clipped to
      +-:data:`SCAN_CLIP`; NumPy or JAX as the readings are.
    """
    jp = namespace(kin.agent_pos)
    heading = targets.rot_z(kin.agent_euler[:, 2])  # [A, 2, 2]: heading frame -> world
    world = kin.agent_pos[:, None, :2] + jp.einsum("aij,kj->aki", heading, points)  # [A, K, 2]
    rise = terrain_under(world) - kin.agent_terrain[:, None]
    return jp.clip(rise, -SCAN_CLIP, SCAN_CLIP)


def scan_variance(heights: np.ndarray, origin, resolution: float, points: np.ndarray,
                  samples: int = 4096, seed: int = 0) -> np.ndarray:  # fmt: skip
    """``[K]`` the variance of each scan point over terrains ``heights [V, nrow,
    ncol]``: robots placed uniformly on the map (kept the grid's reach from its
    edges) at uniform yaws, the terrain seen at the grid's points minus the
    ground beneath them, clipped as :func:`scan_rows` clips (NumPy), and at
    least :data:`SCAN_MIN_VAR` (a plane's, or the sensor noise's, scale).
    What a widened warm start gives the normalizer for the scan, so
    the new inputs reach the network at the scale of every other one from its
    first update, rather than under-scaled until the running statistics,
    weighed by the source's many samples, catch up."""
    from quadteam import terrain

    rng = np.random.default_rng(seed)
    num, nrow, ncol = heights.shape
    reach = float(np.max(np.linalg.norm(points, axis=-1)))
    lo = np.asarray(origin, np.float64) + reach
    hi = np.asarray(origin, np.float64) + (np.asarray([ncol, nrow]) - 1) * resolution - reach
    xy = rng.uniform(lo, np.maximum(hi, lo), size=(samples, 2))
    yaw = rng.uniform(-np.pi, np.pi, size=samples)
    which = rng.integers(0, num, size=samples)
    c, s_ = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    at = xy[:, None, :] + np.stack([c * points[:, 0] - s_ * points[:, 1],
                                    s_ * points[:, 0] + c * points[:, 1]], -1)  # fmt: skip
    rises = np.empty((samples, len(points)))
    for v in range(num):
        mine = which == v
        ground = terrain.height_at(heights[v], xy[mine], origin, resolution)
        rises[mine] = terrain.height_at(heights[v], at[mine], origin, resolution) - ground[:, None]
    var = np.clip(rises, -SCAN_CLIP, SCAN_CLIP).var(axis=0)
    return np.maximum(var, SCAN_MIN_VAR).astype(np.float32)


def scan_noise_scale(noise) -> float:
    """Half-width of the scan's sensor noise (m): ``noise.payload``, the noise
    config's one scale of a position in metres (the local view's positions of
    the payload and the neighbours take it too); the trunk's own height has
    none to reuse."""
    return noise.payload
