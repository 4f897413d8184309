"""The reward library: Table III of the paper as pure functions.

``from quadteam import rewards`` and call any term on plain arrays.  ``A`` is
the agent axis, ``F`` the feet of one agent (4), ``K`` joints, ``H`` a history.

Per-agent terms return ``[A]``; the team's one shared scalar reward averages
a per-agent term over agents (:func:`team_mean`) so that an exp term stays in
[0, 1] whatever the team size.  Cost terms are sums, as Table III writes them
(``sum_k``, ``sum_i,j``), and are <= 0.

How the paper's text is read (Appendix B has evident typos):

* r_s: "0.01 r_aq" is r_aa (angle adjust) and "5e-7 c_l" is c_t (torque).
* r_c: the second "r_vr" (0.045) is r_yr (yaw rate): the text under it says
  r_yr "encourages payload's yaw rate tracking", and r_vr already has 0.04.
* r_t is added to r_s: the terrain scenario tracks a forward velocity
  (Fig. 6) and r_t holds only terrain costs.
* Slip: "discourages a slipping motion during stance period", so the sum
  runs over feet in contact (legged_gym's feet-slip term), not all feet.
* Foot clearance: ``-(0.1 + h_tr - h_foot)^2 ||v_foot||`` with the planar
  foot speed: a foot moving sideways near the ground is penalised, one
  standing still is not.
* Yaw rate r_yr compares the commanded yaw rate with the 12-long history of
  the payload's yaw rate (Table III's psi_dot_H); angle adjust r_aa takes the
  history of the payload's yaw error from its commanded heading (psi_H), which
  for straight motion is its yaw.

The sharpness constants delta are not given in the paper; the defaults below
are ours (:class:`Sharpness`).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jp

from quadteam.checks import POSITIVE, validate
from quadteam.targets import wrap_angle

# --- Table III terms -------------------------------------------------------
#
# Shapes are checked when a term is traced (free under jit): a mismatch that
# NumPy broadcasting would silently accept (``[4, 1]`` against ``[4, 2]``,
# ``[4]`` against ``[4, 1]``) raises a ValueError naming the argument.


def safe_norm(x: jp.ndarray, axis: int = -1) -> jp.ndarray:
    """``||x||`` over ``axis`` whose gradient is 0, not NaN, where ``x`` is 0.

    ``jp.linalg.norm``'s gradient at a zero error is 0/0: one team that tracks
    a target exactly would put NaN into every parameter.
    """
    sq = jp.sum(jp.square(x), axis=axis)
    pos = sq > 0
    return jp.where(pos, jp.sqrt(jp.where(pos, sq, 1.0)), 0.0)


def _shape(x) -> tuple[int, ...]:
    return tuple(jp.shape(x))


def _same(term: str, a_name: str, a, b_name: str, b, last: int | None = None) -> None:
    sa, sb = _shape(a), _shape(b)
    if sa != sb or (last is not None and (not sa or sa[-1] != last)):
        want = f"equal shapes [..., {last}]" if last is not None else "equal shapes"
        raise ValueError(f"rewards.{term}: {a_name} {sa} and {b_name} {sb} need {want}")


def _leading(term: str, lead_name: str, lead, full_name: str, full, tail: int = 1) -> None:
    """``lead``'s shape must be ``full``'s without its last ``tail`` axes."""
    sl, sf = _shape(lead), _shape(full)
    if len(sf) < tail or sl != sf[: len(sf) - tail]:
        raise ValueError(
            f"rewards.{term}: {lead_name} {sl} must have the shape of {full_name} {sf} "
            f"without its last {'axis' if tail == 1 else f'{tail} axes'}"
        )


def vertex_track(target_xy: jp.ndarray, agent_xy: jp.ndarray, delta: float) -> jp.ndarray:
    """r_vr = exp(-delta ||P_vertex - P||); ``[A, 2]`` each -> ``[A]``."""
    _same("vertex_track", "target_xy", target_xy, "agent_xy", agent_xy, last=2)
    return jp.exp(-delta * safe_norm(target_xy - agent_xy))


def linear_velocity(target_v: jp.ndarray, agent_v: jp.ndarray, delta: float) -> jp.ndarray:
    """r_lv = exp(-delta ||v_hat - v||); ``[A, 2]`` each -> ``[A]``."""
    _same("linear_velocity", "target_v", target_v, "agent_v", agent_v, last=2)
    return jp.exp(-delta * safe_norm(target_v - agent_v))


def yaw_align(payload_yaw: jp.ndarray, agent_yaw: jp.ndarray, delta: float) -> jp.ndarray:
    """r_ya = exp(-delta |psi_p - psi|), angle difference wrapped; ``[]``, ``[A]`` -> ``[A]``."""
    _leading("yaw_align", "payload_yaw", payload_yaw, "agent_yaw", agent_yaw)
    return jp.exp(-delta * jp.abs(wrap_angle(jp.expand_dims(payload_yaw, -1) - agent_yaw)))


def yaw_rate(target_rate: jp.ndarray, rate_history: jp.ndarray, delta: float) -> jp.ndarray:
    """r_yr = exp(-delta ||psi_dot_hat - psi_dot_H||); ``[]``, ``[H]`` -> ``[]``."""
    _leading("yaw_rate", "target_rate", target_rate, "rate_history", rate_history)
    return jp.exp(-delta * safe_norm(jp.expand_dims(target_rate, -1) - rate_history))


def angle_adjust(yaw_history: jp.ndarray, delta: float) -> jp.ndarray:
    """r_aa = exp(-delta ||psi_H||); ``[H]`` -> ``[]``."""
    if not _shape(yaw_history):
        raise ValueError("rewards.angle_adjust: yaw_history needs a history axis [..., H]")
    return jp.exp(-delta * safe_norm(yaw_history))


def height(target_h: jp.ndarray, agent_h: jp.ndarray, delta: float) -> jp.ndarray:
    """r_h = exp(-delta |h_hat - h|); ``[A]`` each -> ``[A]``."""
    _same("height", "target_h", target_h, "agent_h", agent_h)
    return jp.exp(-delta * jp.abs(target_h - agent_h))


def torque(tau: jp.ndarray) -> jp.ndarray:
    """c_t = -sum_k tau_k^2 over every joint of the team; ``[..., K]`` -> ``[]``."""
    return -jp.sum(jp.square(tau))


def foot_clearance(
    foot_height: jp.ndarray,
    terrain_height: jp.ndarray,
    foot_velocity: jp.ndarray,
    clearance: float = 0.1,
) -> jp.ndarray:
    """c_clr = -sum_ij (clearance + h_tr - h_foot)^2 ||v_foot_xy||.

    Args:
      foot_height: ``[A, F]`` world z of each foot.
      terrain_height: ``[A, F]`` terrain height under each foot.
      foot_velocity: ``[A, F, 3]`` world velocity of each foot (x-y used).
      clearance: wanted swing height above terrain (Table III: 0.1 m).
    """
    _same("foot_clearance", "foot_height", foot_height, "terrain_height", terrain_height)
    _leading("foot_clearance", "foot_height", foot_height, "foot_velocity", foot_velocity)
    speed = safe_norm(foot_velocity[..., :2])
    return -jp.sum(jp.square(clearance + terrain_height - foot_height) * speed)


def slip(foot_velocity: jp.ndarray, contact: jp.ndarray) -> jp.ndarray:
    """c_slp = -sum_ij ||v_foot|| over feet in contact; ``[A, F, 3]``, ``[A, F]`` -> ``[]``."""
    _leading("slip", "contact", contact, "foot_velocity", foot_velocity)
    return -jp.sum(contact * safe_norm(foot_velocity))


def irregular_pitch(pitch: jp.ndarray) -> jp.ndarray:
    """c_pc = -sum_i phi_i^2; ``[A]`` -> ``[]``."""
    return -jp.sum(jp.square(pitch))


def team_mean(per_agent: jp.ndarray) -> jp.ndarray:
    """One shared value from a per-agent term: the mean over the agent axis."""
    return jp.mean(per_agent, axis=-1)


# --- Weights and sharpness -------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Sharpness:
    """The delta of each exp term (Table III); the paper gives no values."""

    vertex_track: float = 1.0
    """Per metre of vertex error: 0.5 m off gives 0.61."""
    linear_velocity: float = 2.0
    """Per m/s of velocity error: 0.25 m/s off gives 0.61."""
    yaw_align: float = 2.0
    """Per radian of yaw misalignment."""
    yaw_rate: float = 1.0
    """Per rad/s of the 12-long yaw-rate history's error norm."""
    angle_adjust: float = 1.0
    """Per radian of the 12-long yaw-error history's norm."""
    height: float = 10.0
    """Per metre of height error: 0.05 m off gives 0.61."""

    def __post_init__(self):
        # NaN gave a finite junk reward under jit; a negative value made the
        # exp terms grow without bound (1e6) instead of decay with the error.
        validate(self, {f.name: POSITIVE for f in dataclasses.fields(self)})


@dataclasses.dataclass(frozen=True)
class Weights:
    """A scenario's weight of each term; zero leaves the term out of the sum."""

    vertex_track: float = 0.0
    linear_velocity: float = 0.0
    yaw_align: float = 0.0
    yaw_rate: float = 0.0
    angle_adjust: float = 0.0
    height: float = 0.0
    torque: float = 0.0
    foot_clearance: float = 0.0
    slip: float = 0.0
    irregular_pitch: float = 0.0

    def __post_init__(self):
        validate(self)  # finite numbers; a negative weight is allowed (it flips a term)

    def __add__(self, other: Weights) -> Weights:
        return Weights(
            **{
                f.name: getattr(self, f.name) + getattr(other, f.name)
                for f in dataclasses.fields(self)
            }
        )

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)


TERM_NAMES = tuple(f.name for f in dataclasses.fields(Weights))

# Appendix B, read as the module docstring says.
STRAIGHT = Weights(
    vertex_track=0.05,
    linear_velocity=0.15,
    yaw_align=0.02,
    angle_adjust=0.01,
    height=0.05,
    torque=5e-7,
)
CURVE = Weights(
    vertex_track=0.04,
    linear_velocity=0.15,
    yaw_align=0.05,
    yaw_rate=0.045,
    height=0.06,
    torque=5e-7,
)
TERRAIN_COSTS = Weights(foot_clearance=0.04, slip=0.005, irregular_pitch=0.1)
TERRAIN = STRAIGHT + TERRAIN_COSTS


# --- The shared reward -----------------------------------------------------


def reward_terms(
    *,
    vertex_target: jp.ndarray,
    agent_xy: jp.ndarray,
    velocity_target: jp.ndarray,
    agent_velocity: jp.ndarray,
    payload_yaw: jp.ndarray,
    agent_yaw: jp.ndarray,
    yaw_rate_target: jp.ndarray,
    yaw_rate_history: jp.ndarray,
    yaw_error_history: jp.ndarray,
    height_target: jp.ndarray,
    agent_height: jp.ndarray,
    joint_torque: jp.ndarray,
    foot_height: jp.ndarray,
    foot_terrain_height: jp.ndarray,
    foot_velocity: jp.ndarray,
    foot_contact: jp.ndarray,
    agent_pitch: jp.ndarray,
    sharpness: Sharpness,
) -> dict[str, jp.ndarray]:
    """Every Table III term as one team scalar, keyed by :data:`TERM_NAMES`.

    Shapes: ``agent_*`` and targets ``[A]`` or ``[A, 2]``; ``payload_yaw`` and
    ``yaw_rate_target`` ``[]``; histories ``[H]``; ``joint_torque [A, K]``;
    feet ``[A, F]`` (``foot_velocity [A, F, 3]``).
    """
    s = sharpness
    return {
        "vertex_track": team_mean(vertex_track(vertex_target, agent_xy, s.vertex_track)),
        "linear_velocity": team_mean(
            linear_velocity(velocity_target, agent_velocity, s.linear_velocity)
        ),
        "yaw_align": team_mean(yaw_align(payload_yaw, agent_yaw, s.yaw_align)),
        "yaw_rate": yaw_rate(yaw_rate_target, yaw_rate_history, s.yaw_rate),
        "angle_adjust": angle_adjust(yaw_error_history, s.angle_adjust),
        "height": team_mean(height(height_target, agent_height, s.height)),
        "torque": torque(joint_torque),
        "foot_clearance": foot_clearance(foot_height, foot_terrain_height, foot_velocity),
        "slip": slip(foot_velocity, foot_contact),
        "irregular_pitch": irregular_pitch(agent_pitch),
    }


def combine(terms: dict[str, jp.ndarray], weights: Weights) -> jp.ndarray:
    """The weighted sum: one shared scalar reward (terms with weight 0 skipped)."""
    total = jp.zeros(())
    for name, w in weights.as_dict().items():
        if w != 0.0:
            total = total + w * terms[name]
    return total


def r_s(terms: dict[str, jp.ndarray], weights: Weights = STRAIGHT) -> jp.ndarray:
    """Straight motion, Appendix B-1."""
    return combine(terms, weights)


def r_c(terms: dict[str, jp.ndarray], weights: Weights = CURVE) -> jp.ndarray:
    """Curve motion, Appendix B-2."""
    return combine(terms, weights)


def r_t(terms: dict[str, jp.ndarray], weights: Weights = TERRAIN_COSTS) -> jp.ndarray:
    """Challenging-terrain costs, Appendix B-3 (added to r_s in the terrain scenario)."""
    return combine(terms, weights)
