"""The team scene: N robots from ``envs/robot.xml`` under a payload, on a heightfield or plane.

Built with :class:`mujoco.MjSpec` from the one robot description, so the robot
is described once and attached N times (prefix ``a{i}_``).  The scene follows
Section IV-A of the paper:

* a 4 m x 4 m x 0.2 m payload (default 8 kg) resting on the robots' supports,
  each robot under one vertex of the payload (Eq. 2, Appendix A);
* friction 0.7 between payload and agents and between terrain and agents;
* restitution 0.5 (payload-agent) and 0.2 (terrain-agent), approximated with
  MuJoCo's direct stiffness/damping contact reference (negative ``solref``):
  see :func:`restitution_solref`;
* physics step 0.0025 s; the policy acts at 100 Hz (4 physics steps).

Contacts are filtered to what matters (``envs/robot.xml`` documents the
bits): feet and trunks against terrain, supports and trunks against the
payload.  The payload never collides with the terrain: a 4 m box against a
heightfield costs MJX more than the rest of the scene together, and a payload
that reaches the ground has been dropped, which the environment detects from
its height.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import mujoco
import numpy as np

from quadteam.checks import POSITIVE, at_least, between, each, require, validate

ROBOT_XML = Path(__file__).resolve().parent.parent / "envs" / "robot.xml"

LEG_NAMES = ("LF", "RF", "LH", "RH")
JOINT_NAMES = tuple(f"{leg}_{j}" for leg in LEG_NAMES for j in ("HAA", "HFE", "KFE"))
# Standing pose (radians), the action's zero: knees inward as on ANYmal.
STANDING_POSE = np.array(
    [0.0, 0.4, -0.8, 0.0, 0.4, -0.8, 0.0, -0.4, 0.8, 0.0, -0.4, 0.8], dtype=np.float64
)
# Trunk height above flat ground in the standing pose: 2 x 0.25 cos(0.4) + 0.03.
STANDING_HEIGHT = 2 * 0.25 * math.cos(0.4) + 0.03
# Top of the support above the trunk's origin (robot.xml: support at +0.1, 0.1 tall).
SUPPORT_TOP = 0.2
NUM_JOINTS = 12
MIN_AGENTS, MAX_AGENTS = 2, 8
# Support (robot.xml: two crossed capsules, +-0.15 m plus a 0.05 m radius) reach from the vertex.
SUPPORT_REACH = 0.2
LAYOUT_MARGIN = 0.1  # every support ends at least this far inside the payload's edge
MIN_ROBOT_SPACING = 0.8  # m between neighbouring vertices: a robot's length, legs included
FOOT_RADIUS = 0.03  # robot.xml foot sphere
NUM_FEET = 4
# kg: heavier, the payload outweighs the four 30 kg robots under it (Table II)
# by more than half again; no gait carries that, so it is refused, not tried.
MAX_PAYLOAD_MASS = 200.0


_SCENE_RULES = {
    "num_agents": between(MIN_AGENTS, MAX_AGENTS),
    "payload_mass": (
        lambda v: 0 < v <= MAX_PAYLOAD_MASS,
        f"must lie in (0, {MAX_PAYLOAD_MASS:g}] kg",
    ),
    "payload_size": each(POSITIVE),
    "vertex_inset": POSITIVE,
    "friction": POSITIVE,
    "restitution_payload": between(0, 1, open=True),
    "restitution_terrain": between(0, 1, open=True),
    "contact_frequency": POSITIVE,
    "timestep": POSITIVE,
    "control_dt": POSITIVE,
    "solver_iterations": at_least(1),
    "ls_iterations": at_least(1),
    "terrain_size": each(POSITIVE),
    "terrain_resolution": POSITIVE,
    "terrain_max_height": POSITIVE,
}


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """What the scene is made of.  Lengths in metres, masses in kilograms."""

    num_agents: int = 4
    """Robots in the team (paper: 4)."""
    payload_mass: float = 8.0
    """Payload mass (paper trains with 8 kg, tests 5-30 kg)."""
    payload_size: tuple[float, float, float] = (4.0, 4.0, 0.2)
    """Payload length, width, thickness (paper: 4 m x 4 m x 0.2 m)."""
    vertex_inset: float = 0.5
    """How far inside the payload's edges the robots' vertices lie: they sit on
    the rectangle ``(length/2 - inset) x (width/2 - inset)``, for N = 4 at its
    corners, (+-1.5, +-1.5) on the paper's 4 x 4 m payload (see
    :func:`vertex_offsets`).  Each robot's critical line (Eq. 3) is the circle
    through its own vertex."""
    friction: float = 0.7
    """Sliding friction, payload-agent and terrain-agent (Section IV-A)."""
    restitution_payload: float = 0.5
    """Payload-agent restitution (Section IV-A)."""
    restitution_terrain: float = 0.2
    """Terrain-agent restitution (Section IV-A)."""
    contact_frequency: float = 100.0
    """Natural frequency (rad/s) of the contact spring that carries the
    restitution: stiff enough that an 8 kg payload sinks ~1 mm, soft enough
    for the 0.0025 s step (period 63 ms = 25 steps)."""
    timestep: float = 0.0025
    """Physics step (Section IV-A)."""
    control_dt: float = 0.01
    """Policy period: 100 Hz (Section IV-A)."""
    solver_iterations: int = 4
    """Newton iterations of MuJoCo's constraint solver.  Fewer let the payload
    slide on its supports: under 2 s of swinging actions MJX with 3 drifts
    7 cm from an accurate MuJoCo C run (100 iterations), with 2 or 1 (MuJoCo
    Playground's locomotion setting) 0.7-1.7 m; with 4 it stays within 1.4 cm."""
    ls_iterations: int = 5
    """Line-search iterations of the solver (5 tracks that accurate run as
    closely as 8 did)."""
    terrain_size: tuple[float, float] = (16.0, 12.0)
    """Heightfield extent along x and y."""
    terrain_center: tuple[float, float] = (3.0, 0.0)
    """Heightfield centre: ahead of the spawn, the way the team walks."""
    terrain_resolution: float = 0.1
    """Heightfield grid spacing."""
    terrain_max_height: float = 1.0
    """Heightfield elevation scale (MuJoCo's size[2]); terrain heights are
    stored in [0, terrain_max_height]."""

    def __post_init__(self):
        validate(self, _SCENE_RULES)
        ratio = self.control_dt / self.timestep
        require(
            ratio >= 1 and abs(ratio - round(ratio)) < 1e-6,
            "control_dt",
            self.control_dt,
            f"must be a whole multiple of timestep={self.timestep}",
        )
        check_layout(self.num_agents, self.payload_size, self.vertex_inset)

    @property
    def vertices(self) -> np.ndarray:
        """Each robot's vertex p_vi in the payload frame, ``[A, 2]``."""
        return vertex_offsets(self.num_agents, self.payload_size, self.vertex_inset)

    @property
    def critical_radii(self) -> np.ndarray:
        """r_c of Eq. 3 per robot, ``[A]``: its vertex's distance from the payload centre
        ("a circle with a radius equal to the distance between the center of the
        payload and a target vertex"); one radius for the paper's square layout."""
        return np.linalg.norm(self.vertices, axis=-1)

    @property
    def n_substeps(self) -> int:
        """Physics steps per policy step."""
        return int(round(self.control_dt / self.timestep))

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(nrow, ncol) of the heightfield: rows along y, columns along x."""
        ncol = int(round(self.terrain_size[0] / self.terrain_resolution)) + 1
        nrow = int(round(self.terrain_size[1] / self.terrain_resolution)) + 1
        return nrow, ncol

    @property
    def payload_rest_height(self) -> float:
        """Payload centre height above flat ground when resting on the supports."""
        return STANDING_HEIGHT + SUPPORT_TOP + 0.5 * self.payload_size[2]


def vertex_offsets(
    num_agents: int, payload_size: tuple[float, ...], inset: float = 0.5
) -> np.ndarray:
    """Vertices p_vi in the payload frame (Eq. 2), shape [A, 2].

    The vertices lie on the rectangle of half-extents ``(hx, hy) =
    (length/2 - inset, width/2 - inset)``: agent k where the ray at angle
    45 deg + k * 360/N meets the unit square's edge, scaled by ``(hx, hy)``.
    Four agents stand at its corners, front-left, rear-left, rear-right,
    front-right: ``(+hx, +hy), (-, +), (-, -), (+, -)`` (the paper's
    (+-1.5, +-1.5) on a 4 x 4 m payload); six at the corners and the middles
    of two sides' neighbours; any N keeps the order counter-clockwise.
    """
    angles = np.pi / 4 + 2 * np.pi * np.arange(num_agents) / num_agents
    direction = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    on_square = direction / np.max(np.abs(direction), axis=-1, keepdims=True)
    half = np.array([payload_size[0] / 2 - inset, payload_size[1] / 2 - inset])
    return on_square * half


def check_layout(num_agents: int, payload_size: tuple[float, ...], inset: float) -> None:
    """A ValueError unless every support sits under the payload and robots stand apart.

    Each support (its reach ``SUPPORT_REACH`` from the vertex) must end
    ``LAYOUT_MARGIN`` inside the payload's edge, and neighbouring vertices
    must be ``MIN_ROBOT_SPACING`` apart (robots do not collide with each
    other in this scene, so nothing else would notice two standing in one place).
    """
    half = np.array(payload_size[:2]) / 2
    room = half - inset
    if np.any(room < 0):
        raise ValueError(
            f"vertex_inset={inset} is more than half of the {payload_size[0]} x "
            f"{payload_size[1]} m payload"
        )
    vertices = vertex_offsets(num_agents, payload_size, inset)
    reach = np.abs(vertices) + SUPPORT_REACH + LAYOUT_MARGIN
    if np.any(reach > half + 1e-9):
        i = int(np.argmax(np.max(reach - half, axis=-1)))
        x, y = vertices[i]
        raise ValueError(
            f"vertex_inset={inset}: robot {i}'s support at ({x:.2f}, {y:.2f}) does not sit "
            f"{LAYOUT_MARGIN} m inside the {payload_size[0]} x {payload_size[1]} m payload "
            f"(its support reaches {SUPPORT_REACH} m); raise vertex_inset to at least "
            f"{SUPPORT_REACH + LAYOUT_MARGIN}"
        )
    gaps = np.linalg.norm(vertices - np.roll(vertices, 1, axis=0), axis=-1)
    if num_agents > 1 and gaps.min() < MIN_ROBOT_SPACING:
        raise ValueError(
            f"num_agents={num_agents} on a {payload_size[0]} x {payload_size[1]} m payload "
            f"(vertex_inset={inset}) puts robots {gaps.min():.2f} m apart; they need "
            f"{MIN_ROBOT_SPACING} m: fewer robots, a larger payload or a smaller inset"
        )


def contact_restitution(zeta: float) -> float:
    """Restitution of a unilateral spring-damper contact of damping ratio ``zeta`` (< 1).

    A body meeting a spring-damper (mass-normalized: ``p'' = -w^2 p - 2 zeta w p'``
    for penetration ``p``) leaves it when the contact force ``w^2 p + 2 zeta w p'``
    falls to zero, which happens before the spring is back at rest.  With
    ``w_d = sqrt(1 - zeta^2)`` that is at phase ``theta = pi - atan2(2 zeta w_d,
    1 - 2 zeta^2)`` of the damped oscillation, and the exit speed over the
    entry speed is ``exp(-zeta theta / w_d) |cos theta - zeta / w_d sin theta|``.
    """
    wd = math.sqrt(1.0 - zeta * zeta)
    theta = math.pi - math.atan2(2.0 * zeta * wd, 1.0 - 2.0 * zeta * zeta)
    return math.exp(-zeta * theta / wd) * abs(math.cos(theta) - zeta / wd * math.sin(theta))


def restitution_solref(restitution: float, frequency: float) -> tuple[float, float]:
    """Negative MuJoCo ``solref`` (-stiffness, -damping) for a restitution.

    MuJoCo has no restitution coefficient.  With a negative solref a contact's
    reference acceleration is ``-b v - k r``: a unilateral spring-damper of
    natural frequency ``w = sqrt(k)`` and damping ratio ``zeta = b / (2 w)``.
    The damping ratio whose :func:`contact_restitution` is the asked-for
    coefficient is found by bisection.  tests/test_scene.py drops a sphere
    under MuJoCo C and under MJX and measures the bounce.
    """
    lo, hi = 0.0, 0.999  # contact_restitution falls from 1 to 0 over [0, 1)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if contact_restitution(mid) > restitution:
            lo = mid
        else:
            hi = mid
    zeta = 0.5 * (lo + hi)
    return -(frequency**2), -(2.0 * zeta * frequency)


@dataclasses.dataclass(frozen=True)
class SceneIndex:
    """Addresses into the compiled model, agent-major.  All NumPy, static."""

    num_agents: int
    trunk_body: np.ndarray  # [A]
    payload_body: int
    root_qpos: np.ndarray  # [A, 7] free joint qpos addresses
    root_qvel: np.ndarray  # [A, 6]
    joint_qpos: np.ndarray  # [A, 12]
    joint_qvel: np.ndarray  # [A, 12]
    actuators: np.ndarray  # [A, 12]
    foot_geoms: np.ndarray  # [A, 4]
    foot_vel_sensor: np.ndarray  # [A, 4, 3] sensordata addresses
    foot_pos_sensor: np.ndarray  # [A, 4, 3]
    actuator_force_sensor: np.ndarray  # [A, 12]
    payload_qpos: np.ndarray  # [7]
    payload_qvel: np.ndarray  # [6]
    terrain_geom: int
    hfield: int  # -1 where the terrain is a plane


def build_spec(
    cfg: SceneConfig, flat: bool = False, tiles: tuple[int, int] = (1, 1), atlases: int = 1
) -> mujoco.MjSpec:
    """The team scene as an editable MjSpec (robots, payload, terrain).

    The terrain is a heightfield, or with ``flat`` a plane at z = 0: the same
    ground for a scenario that never leaves level 0 of a flat curriculum, at
    a fraction of MJX's collision and solver cost (a sphere or capsule on a
    heightfield gets up to four contact slots, on a plane one or two).

    ``tiles = (nx, ny)``: a heightfield of nx x ny terrains side by side at
    the same spacing (:func:`atlas_shape`; tile ``k``'s centre at
    :func:`tile_offset`), for MuJoCo Warp, which holds one ``hfield_data``
    for every world: a world stands on its own terrain by moving the terrain
    geom so that its tile lies where the single terrain would.  Warp's
    contacts lose their precision far from a heightfield's centre (float32:
    on an atlas of 34 x 33 tiles, 540 m across, a team on a far tile fell
    through at zScale 0.5), so a larger bank is split over ``atlases``
    heightfields of ``tiles`` each: the first is the terrain geom, the others
    geoms ``terrain_1``, ... of a static body ``terrain_bank`` added last,
    ``PARKED_DEPTH`` below the ground until a world moves one under its team.
    Every address of the single scene's bodies, joints, geoms and sensors is
    the same in these.
    """
    spec = mujoco.MjSpec()
    spec.modelname = f"quadteam_{cfg.num_agents}"
    spec.option.timestep = cfg.timestep
    spec.option.iterations = cfg.solver_iterations
    spec.option.ls_iterations = cfg.ls_iterations
    spec.option.solver = mujoco.mjtSolver.mjSOL_NEWTON
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 720

    ref_terrain = restitution_solref(cfg.restitution_terrain, cfg.contact_frequency)
    ref_payload = restitution_solref(cfg.restitution_payload, cfg.contact_frequency)
    friction = [cfg.friction, 0.005, 0.0001]

    _add_terrain(spec, cfg, ref_terrain, friction, flat, tiles)
    spec.worldbody.add_light(
        pos=[0, 0, 6], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    )

    _add_robots(spec, cfg, ref_terrain, ref_payload, friction)
    _add_payload(spec, cfg, ref_payload, friction)
    _add_view(spec)
    if atlases > 1:  # last, so that no address of the scene above moves
        if flat:
            raise ValueError("a flat scene has no heightfield to repeat")
        bank = spec.worldbody.add_body(name="terrain_bank", pos=[0.0, 0.0, -PARKED_DEPTH])
        for k in range(1, atlases):
            _add_terrain(spec, cfg, ref_terrain, friction, False, tiles, f"terrain_{k}", bank)
    return spec


def _add_robots(spec: mujoco.MjSpec, cfg: SceneConfig, ref_terrain, ref_payload, friction) -> None:
    """One robot at each payload vertex, named ``a<i>_...``, with the scene's contacts."""
    xml = ROBOT_XML.read_text()
    vertices = cfg.vertices
    for i, (x, y) in enumerate(vertices):
        robot = mujoco.MjSpec.from_string(xml)
        for geom in robot.geoms:
            if geom.conaffinity & 2:  # support or trunk: touches the payload
                geom.solref = ref_payload
            if geom.conaffinity & 1:  # foot or trunk: touches the terrain
                geom.solref = ref_terrain
            if geom.conaffinity:
                geom.friction = friction
        frame = spec.worldbody.add_frame(pos=[x, y, 0.0])
        spec.attach(robot, prefix=f"a{i}_", frame=frame)


def _add_payload(spec: mujoco.MjSpec, cfg: SceneConfig, solref, friction) -> None:
    """The payload: a free box resting on the robots' supports."""
    payload = spec.worldbody.add_body(name="payload", pos=[0, 0, cfg.payload_rest_height])
    payload.add_freejoint(name="payload_root")
    half = [0.5 * s for s in cfg.payload_size]
    payload.add_geom(
        name="payload",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=half,
        mass=cfg.payload_mass,
        contype=2,
        conaffinity=0,
        friction=friction,
        solref=solref,
        rgba=[0.35, 0.45, 0.8, 0.6],
        group=1,
    )
    payload.add_site(name="payload_center")


def _add_view(spec: mujoco.MjSpec) -> None:
    """The chase camera and the sun that lights the terrain for video."""
    # Camera following the team (its centre of mass) from behind and to the
    # left, low enough to look under the 4 x 4 m payload at the robots' legs:
    # 6.6 m from the centre, 1.4 m up, looking 9 degrees down.
    spec.worldbody.add_camera(
        name="chase",
        pos=[-3.5, -5.5, 1.4],
        xyaxes=[0.844, -0.537, 0.0, 0.082, 0.128, 0.989],
        mode=mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM,
    )
    # A sun from above, so the terrain's hills show in the video.
    spec.worldbody.add_light(name="sun", pos=[0.0, 0.0, 8.0], dir=[0.3, 0.2, -1.0],
                             type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
                             diffuse=[0.6, 0.6, 0.6])  # fmt: skip


def _add_terrain(
    spec: mujoco.MjSpec, cfg: SceneConfig, solref, friction, flat: bool, tiles=(1, 1),
    name: str = "terrain", body=None,
) -> None:  # fmt: skip
    sx, sy = 0.5 * cfg.terrain_size[0], 0.5 * cfg.terrain_size[1]
    if flat:
        shape = {"type": mujoco.mjtGeom.mjGEOM_PLANE, "size": [sx, sy, 0.1]}
    else:
        nrow, ncol = atlas_shape(cfg, tiles)
        dx, dy = _spacing(cfg)  # the single terrain's: 0.5 * (n - 1) * spacing = its half size
        sx, sy = 0.5 * (ncol - 1) * dx, 0.5 * (nrow - 1) * dy
        spec.add_hfield(
            name=name,
            size=[sx, sy, cfg.terrain_max_height, 0.1],
            nrow=nrow,
            ncol=ncol,
            userdata=[0.0] * (nrow * ncol),
        )
        shape = {"type": mujoco.mjtGeom.mjGEOM_HFIELD, "hfieldname": name}
    (spec.worldbody if body is None else body).add_geom(
        name=name,
        **shape,
        pos=[cfg.terrain_center[0], cfg.terrain_center[1], 0.0],
        contype=1,
        conaffinity=0,
        friction=friction,
        solref=solref,
        rgba=[0.45, 0.5, 0.4, 1.0],
    )


def build_model(
    cfg: SceneConfig, flat: bool = False, tiles: tuple[int, int] = (1, 1), atlases: int = 1
) -> tuple[mujoco.MjModel, SceneIndex]:
    """Compiles the scene (``flat``, ``tiles`` and ``atlases``: see
    :func:`build_spec`); returns model and addresses."""
    model = build_spec(cfg, flat, tiles, atlases).compile()
    return model, scene_index(model, cfg.num_agents)


# Where the terrain geoms of a world not standing on them wait (metres below
# the ground): far enough that no bounding box of the team reaches them.
PARKED_DEPTH = 100.0


def atlas_shape(cfg: SceneConfig, tiles: tuple[int, int]) -> tuple[int, int]:
    """``(nrow, ncol)`` of a heightfield holding ``tiles = (nx, ny)`` terrains
    side by side, each ``cfg.grid_shape`` at the same spacing."""
    nrow, ncol = cfg.grid_shape
    return tiles[1] * nrow, tiles[0] * ncol


def _spacing(cfg: SceneConfig) -> tuple[float, float]:
    """The terrain grid's spacing in x and y (metres)."""
    nrow, ncol = cfg.grid_shape
    return cfg.terrain_size[0] / (ncol - 1), cfg.terrain_size[1] / (nrow - 1)


def tile_offset(cfg: SceneConfig, tiles: tuple[int, int], k: int) -> tuple[float, float]:
    """Where the centre of tile ``k`` (row-major over ``tiles = (nx, ny)``) lies
    from the centre of the heightfield that holds them (metres, x and y)."""
    nrow, ncol = cfg.grid_shape
    arow, acol = atlas_shape(cfg, tiles)
    i, j = k % tiles[0], k // tiles[0]  # column block, row block
    dx, dy = _spacing(cfg)
    return (
        (i * ncol + 0.5 * (ncol - 1)) * dx - 0.5 * (acol - 1) * dx,
        (j * nrow + 0.5 * (nrow - 1)) * dy - 0.5 * (arow - 1) * dy,
    )


def scene_index(model: mujoco.MjModel, num_agents: int) -> SceneIndex:
    """Looks up every address the environment needs, by name."""

    def jnt(name):
        return model.joint(name)

    root_qpos, root_qvel, joint_qpos, joint_qvel, acts, feet, trunks = [], [], [], [], [], [], []
    foot_vel, foot_pos, force = [], [], []

    def sensor(name):
        s = model.sensor(name)
        return s.adr[0] + np.arange(s.dim[0])

    for i in range(num_agents):
        p = f"a{i}_"
        root = jnt(p + "root")
        root_qpos.append(root.qposadr[0] + np.arange(7))
        root_qvel.append(root.dofadr[0] + np.arange(6))
        joint_qpos.append([jnt(p + n).qposadr[0] for n in JOINT_NAMES])
        joint_qvel.append([jnt(p + n).dofadr[0] for n in JOINT_NAMES])
        acts.append([model.actuator(p + n).id for n in JOINT_NAMES])
        feet.append([model.geom(f"{p}{leg}_foot").id for leg in LEG_NAMES])
        foot_vel.append([sensor(f"{p}{leg}_foot_vel") for leg in LEG_NAMES])
        foot_pos.append([sensor(f"{p}{leg}_foot_pos") for leg in LEG_NAMES])
        force.append([sensor(f"{p}{n}_frc")[0] for n in JOINT_NAMES])
        trunks.append(model.body(p + "trunk").id)
    payload = jnt("payload_root")
    return SceneIndex(
        num_agents=num_agents,
        trunk_body=np.array(trunks),
        payload_body=model.body("payload").id,
        root_qpos=np.array(root_qpos),
        root_qvel=np.array(root_qvel),
        joint_qpos=np.array(joint_qpos),
        joint_qvel=np.array(joint_qvel),
        actuators=np.array(acts),
        foot_geoms=np.array(feet),
        foot_vel_sensor=np.array(foot_vel),
        foot_pos_sensor=np.array(foot_pos),
        actuator_force_sensor=np.array(force),
        payload_qpos=payload.qposadr[0] + np.arange(7),
        payload_qvel=payload.dofadr[0] + np.arange(6),
        terrain_geom=model.geom("terrain").id,
        hfield=model.hfield("terrain").id if model.nhfield else -1,
    )


def foot_footprints(model: mujoco.MjModel, index: SceneIndex, qpos: np.ndarray) -> np.ndarray:
    """``[A, 4, 5, 2]``: where each foot of the team standing at ``qpos`` (on
    flat ground) meets the ground: its centre and four points a foot radius
    off it, the points whose highest terrain a robot's spawn clears
    (:func:`quadteam.terrain.spawn_lift`)."""
    d = mujoco.MjData(model)
    d.qpos[:] = np.asarray(qpos)
    mujoco.mj_kinematics(model, d)
    feet = d.geom_xpos[index.foot_geoms][..., :2]  # [A, 4, 2]
    r = FOOT_RADIUS
    ring = np.array([[0.0, 0.0], [r, 0.0], [-r, 0.0], [0.0, r], [0.0, -r]])
    return (feet[:, :, None, :] + ring).astype(np.float32)


def standing_qpos(model: mujoco.MjModel, index: SceneIndex, cfg: SceneConfig) -> np.ndarray:
    """qpos of the team standing on flat ground with the payload on top, [nq]."""
    qpos = np.array(model.qpos0)
    vertices = cfg.vertices
    for i in range(index.num_agents):
        qpos[index.root_qpos[i]] = [*vertices[i], STANDING_HEIGHT, 1, 0, 0, 0]
        qpos[index.joint_qpos[i]] = STANDING_POSE
    qpos[index.payload_qpos] = [0, 0, cfg.payload_rest_height, 1, 0, 0, 0]
    return qpos
