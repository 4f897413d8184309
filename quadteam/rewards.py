"""The reward library: Table III of the paper as pure functions.

``from quadteam import rewards`` and call any term on plain arrays.  ``A`` is
the agent axis, ``F`` the feet of one agent (4), ``K`` joints, ``H`` a history.

Per-agent terms return ``[A]``; the team's one shared scalar reward averages
a per-agent term over agents (:func:`team_mean`) so that an exp term stays in
[0, 1] whatever the team size.  The paper's matrix notation also reads as one
exp of the stacked agents' error norm, ``exp(-delta ||[e_1 .. e_A]||)``:
``ScenarioConfig.reward_aggregation = "stacked"`` takes that reading.  Cost
terms are sums, as Table III writes them (``sum_k``, ``sum_i,j``), and are <= 0.

:data:`TERMS` is the registry, one row per term: :data:`TERM_NAMES`, the
fields of :class:`Weights` and :class:`Sharpness` follow from it, and
:func:`reward_terms` reads one :class:`RewardInputs` the environment builds
once per step.  Adding a term is its function and its row (and a
``RewardInputs`` field if it reads something new); the scenario files
(``envs/scenarios/*.toml``) hold the weights, and nowhere else does.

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
from collections.abc import Callable
from typing import NamedTuple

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


def vertex_error(target_xy: jp.ndarray, agent_xy: jp.ndarray) -> jp.ndarray:
    """``||P_vertex - P||``; ``[A, 2]`` each -> ``[A]``."""
    _same("vertex_track", "target_xy", target_xy, "agent_xy", agent_xy, last=2)
    return safe_norm(target_xy - agent_xy)


def velocity_error(target_v: jp.ndarray, agent_v: jp.ndarray) -> jp.ndarray:
    """``||v_hat - v||``; ``[A, 2]`` each -> ``[A]``."""
    _same("linear_velocity", "target_v", target_v, "agent_v", agent_v, last=2)
    return safe_norm(target_v - agent_v)


def yaw_error(payload_yaw: jp.ndarray, agent_yaw: jp.ndarray) -> jp.ndarray:
    """``|psi_p - psi|``, wrapped; ``[]``, ``[A]`` -> ``[A]``."""
    _leading("yaw_align", "payload_yaw", payload_yaw, "agent_yaw", agent_yaw)
    return jp.abs(wrap_angle(jp.expand_dims(payload_yaw, -1) - agent_yaw))


def yaw_rate_error(target_rate: jp.ndarray, rate_history: jp.ndarray) -> jp.ndarray:
    """``||psi_dot_hat - psi_dot_H||``; ``[]``, ``[H]`` -> ``[]``."""
    _leading("yaw_rate", "target_rate", target_rate, "rate_history", rate_history)
    return safe_norm(jp.expand_dims(target_rate, -1) - rate_history)


def heading_error(yaw_history: jp.ndarray) -> jp.ndarray:
    """``||psi_H||``; ``[H]`` -> ``[]``."""
    if not _shape(yaw_history):
        raise ValueError("rewards.angle_adjust: yaw_history needs a history axis [..., H]")
    return safe_norm(yaw_history)


def height_error(target_h: jp.ndarray, agent_h: jp.ndarray) -> jp.ndarray:
    """``|h_hat - h|``; ``[A]`` each -> ``[A]``."""
    _same("height", "target_h", target_h, "agent_h", agent_h)
    return jp.abs(target_h - agent_h)


def vertex_track(target_xy: jp.ndarray, agent_xy: jp.ndarray, delta: float) -> jp.ndarray:
    """r_vr = exp(-delta ||P_vertex - P||); ``[A, 2]`` each -> ``[A]``."""
    return jp.exp(-delta * vertex_error(target_xy, agent_xy))


def linear_velocity(target_v: jp.ndarray, agent_v: jp.ndarray, delta: float) -> jp.ndarray:
    """r_lv = exp(-delta ||v_hat - v||); ``[A, 2]`` each -> ``[A]``."""
    return jp.exp(-delta * velocity_error(target_v, agent_v))


def yaw_align(payload_yaw: jp.ndarray, agent_yaw: jp.ndarray, delta: float) -> jp.ndarray:
    """r_ya = exp(-delta |psi_p - psi|), angle difference wrapped; ``[]``, ``[A]`` -> ``[A]``."""
    return jp.exp(-delta * yaw_error(payload_yaw, agent_yaw))


def yaw_rate(target_rate: jp.ndarray, rate_history: jp.ndarray, delta: float) -> jp.ndarray:
    """r_yr = exp(-delta ||psi_dot_hat - psi_dot_H||); ``[]``, ``[H]`` -> ``[]``."""
    return jp.exp(-delta * yaw_rate_error(target_rate, rate_history))


def angle_adjust(yaw_history: jp.ndarray, delta: float) -> jp.ndarray:
    """r_aa = exp(-delta ||psi_H||); ``[H]`` -> ``[]``."""
    return jp.exp(-delta * heading_error(yaw_history))


def height(target_h: jp.ndarray, agent_h: jp.ndarray, delta: float) -> jp.ndarray:
    """r_h = exp(-delta |h_hat - h|); ``[A]`` each -> ``[A]``."""
    return jp.exp(-delta * height_error(target_h, agent_h))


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


# --- The registry: one row per term ----------------------------------------


class RewardInputs(NamedTuple):
    """What the reward reads, built once per step by the environment.

    Shapes: agents ``[A]`` or ``[A, 2]``; ``payload_yaw`` and
    ``yaw_rate_target`` ``[]``; histories ``[H]``; ``joint_torque [A, K]``;
    feet ``[A, F]`` (``foot_velocity [A, F, 3]``).
    """

    vertex_target: jp.ndarray
    agent_xy: jp.ndarray
    velocity_target: jp.ndarray
    agent_velocity: jp.ndarray
    payload_yaw: jp.ndarray
    agent_yaw: jp.ndarray
    yaw_rate_target: jp.ndarray
    yaw_rate_history: jp.ndarray
    yaw_error_history: jp.ndarray
    height_target: jp.ndarray
    agent_height: jp.ndarray
    joint_torque: jp.ndarray
    foot_height: jp.ndarray
    foot_terrain_height: jp.ndarray
    foot_velocity: jp.ndarray
    foot_contact: jp.ndarray
    agent_pitch: jp.ndarray

    @classmethod
    def of_step(cls, kin, tgt: dict, yaw_rate_target, yaw_rate_history, yaw_error_history):
        """The inputs of one step from its :class:`quadteam.readings.Readings`
        ``kin`` and tracking targets ``tgt`` (:func:`quadteam.targets.team_targets`)."""
        return cls(
            vertex_target=tgt["vertex"],
            agent_xy=kin.agent_pos[:, :2],
            velocity_target=tgt["velocity"],
            agent_velocity=kin.agent_vel[:, :2],
            payload_yaw=kin.payload_euler[2],
            agent_yaw=kin.agent_euler[:, 2],
            yaw_rate_target=yaw_rate_target,
            yaw_rate_history=yaw_rate_history,
            yaw_error_history=yaw_error_history,
            height_target=tgt["height"],
            agent_height=kin.agent_pos[:, 2],
            joint_torque=kin.joint_torque,
            foot_height=kin.foot_pos[..., 2],
            foot_terrain_height=kin.foot_terrain,
            foot_velocity=kin.foot_vel,
            foot_contact=kin.foot_contact,
            agent_pitch=kin.agent_euler[:, 1],
        )


@dataclasses.dataclass(frozen=True)
class Term:
    """One row of Table III.

    An exp term gives ``error`` (per agent ``[A]``, or one team error ``[]``)
    and its default sharpness ``delta``; the team's term is
    ``mean_i exp(-delta e_i)`` (``aggregation="team_mean"``) or
    ``exp(-delta ||e||)`` over the stacked agents (``"stacked"``, the other
    reading of the paper's matrix notation).  A cost term gives ``cost``, a
    team scalar <= 0, and no sharpness.
    """

    name: str
    doc: str
    error: Callable[[RewardInputs], jp.ndarray] | None = None
    delta: float | None = None
    cost: Callable[[RewardInputs], jp.ndarray] | None = None

    def value(self, x: RewardInputs, delta: float | None, aggregation: str) -> jp.ndarray:
        if self.cost is not None:
            return self.cost(x)
        e = self.error(x)
        if aggregation == "stacked" or e.ndim == 0:
            return jp.exp(-delta * safe_norm(jp.reshape(e, (-1,)), axis=-1))
        return team_mean(jp.exp(-delta * e))


TERMS: tuple[Term, ...] = (
    Term("vertex_track", "r_vr: each agent to its vertex; per metre of error (0.5 m off: 0.61)",
         error=lambda x: vertex_error(x.vertex_target, x.agent_xy), delta=1.0),
    Term("linear_velocity", "r_lv: each agent's planar velocity to its target; per m/s "
         "(0.25 m/s off: 0.61)",
         error=lambda x: velocity_error(x.velocity_target, x.agent_velocity), delta=2.0),
    Term("yaw_align", "r_ya: each agent's yaw to the payload's; per radian",
         error=lambda x: yaw_error(x.payload_yaw, x.agent_yaw), delta=2.0),
    Term("yaw_rate", "r_yr: the payload's 12-long yaw-rate history to the command; per rad/s",
         error=lambda x: yaw_rate_error(x.yaw_rate_target, x.yaw_rate_history), delta=1.0),
    Term("angle_adjust", "r_aa: the payload's 12-long heading-error history to zero; per radian",
         error=lambda x: heading_error(x.yaw_error_history), delta=1.0),
    Term("height", "r_h: each trunk to its Eq. 3 height; per metre (0.05 m off: 0.61)",
         error=lambda x: height_error(x.height_target, x.agent_height), delta=10.0),
    Term("torque", "c_t: minus the squared joint torques of the team",
         cost=lambda x: torque(x.joint_torque)),
    Term("foot_clearance", "c_clr: swing feet 0.1 m above the terrain under them",
         cost=lambda x: foot_clearance(x.foot_height, x.foot_terrain_height, x.foot_velocity)),
    Term("slip", "c_slp: speed of the feet in contact",
         cost=lambda x: slip(x.foot_velocity, x.foot_contact)),
    Term("irregular_pitch", "c_pc: squared trunk pitch",
         cost=lambda x: irregular_pitch(x.agent_pitch)),
)  # fmt: skip
"""Table III in order.  Adding a term is its function and its row here (and
a RewardInputs field if it reads something new); the scenario files give it
a weight, 0 where they say nothing."""

TERM_NAMES = tuple(t.name for t in TERMS)
EXP_TERMS = tuple(t.name for t in TERMS if t.cost is None)
AGGREGATIONS = ("team_mean", "stacked")


# --- Weights and sharpness, one field per registered term -------------------


def _as_dict(self) -> dict[str, float]:
    return dataclasses.asdict(self)


def _add(self, other):
    return type(self)(**{k: v + getattr(other, k) for k, v in self.as_dict().items()})


def _weights_post_init(self):
    validate(self)  # finite numbers; a negative weight is allowed (it flips a term)


def _sharpness_post_init(self):
    # NaN gave a finite junk reward under jit; a negative value made the exp
    # terms grow without bound (1e6) instead of decay with the error.
    validate(self, {f.name: POSITIVE for f in dataclasses.fields(self)})


def _config_class(name: str, fields: list[tuple[str, float]], doc: str, post_init) -> type:
    cls = dataclasses.make_dataclass(
        name,
        [(n, float, dataclasses.field(default=v)) for n, v in fields],
        frozen=True,
        namespace={"__post_init__": post_init, "as_dict": _as_dict, "__add__": _add},
    )
    cls.__module__, cls.__doc__ = __name__, doc
    return cls


def _table(names) -> str:
    rows = {t.name: t for t in TERMS}
    return "\n".join(f"    {n}: {rows[n].doc}" for n in names)


Weights = _config_class(
    "Weights",
    [(t.name, 0.0) for t in TERMS],
    "A scenario's weight of each term (:data:`TERMS`); 0 leaves the term out (not even "
    "computed).  The values live in the scenario files (Appendix B).\n\n" + _table(TERM_NAMES),
    _weights_post_init,
)
Sharpness = _config_class(
    "Sharpness",
    [(t.name, t.delta) for t in TERMS if t.cost is None],
    "The delta of each exp term; the paper gives no values, these are ours.\n\n"
    + _table(EXP_TERMS),
    _sharpness_post_init,
)


# --- The shared reward -----------------------------------------------------


def reward_terms(
    inputs: RewardInputs, weights, sharpness, aggregation: str = "team_mean"
) -> dict[str, jp.ndarray]:
    """Every term as one team scalar, keyed by :data:`TERM_NAMES`.

    A term whose weight is 0 is not computed (its entry is 0): decided when
    traced, so it costs nothing under jit.
    """
    if aggregation not in AGGREGATIONS:
        raise ValueError(f"aggregation={aggregation!r} must be one of {AGGREGATIONS}")
    w, s = weights.as_dict(), sharpness.as_dict()
    return {
        t.name: t.value(inputs, s.get(t.name), aggregation) if w[t.name] != 0 else jp.zeros(())
        for t in TERMS
    }


def combine(terms: dict[str, jp.ndarray], weights) -> jp.ndarray:
    """The weighted sum: one shared scalar reward (terms with weight 0 skipped)."""
    total = jp.zeros(())
    for name, w in weights.as_dict().items():
        if w != 0.0:
            total = total + w * terms[name]
    return total
