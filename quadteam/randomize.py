"""Domain randomization as data: per-environment model parameters, one meaning on both backends.

A scenario's ``[randomize]`` table names a ``[low, high]`` range for each
randomized quantity (an empty list, the default, leaves it at the scene's
value).  At every reset each environment draws its own values
(:func:`Randomizer.draw`, kept in ``state.info["randomize"]``); every step,
:func:`Randomizer.values` turns the draws into the absolute values of a fixed
set of MuJoCo model entries, one flat vector per environment.  Both physics
backends write that vector into the same model entries before they step:
MJX into a per-environment copy of ``mjx.Model``'s fields (MuJoCo
Playground's ``domain_randomize``: batched model fields, here one per
environment of the ``vmap``), MuJoCo C into the stepping thread's own
``MjModel`` before each environment's step.  The same draw therefore means
the same model under either backend, by construction.

The quantities (each off unless given a range):

* ``payload_mass_range`` (kg): the payload body's mass; its inertia scales with it
  (the same box, denser or lighter).
* ``payload_com_offset`` (m): the payload's centre of mass moved along its
  own x axis.
* ``ground_friction``: sliding friction of the terrain and of every foot
  (MuJoCo takes the larger of two geoms' frictions, so both are set and the
  contact gets exactly the draw).
* ``payload_friction``: sliding friction of the payload, the robots' support
  and trunk geoms (where the payload rests).
* ``link_mass_scale``: each robot body's mass and inertia times its own draw
  (Playground: every link x U(0.9, 1.1)).
* ``stiffness_scale``, ``damping_scale``: each robot's PD gains (the position
  actuators' kp and kv) times one draw per robot.
* ``torque_scale``: each robot's torque limit (the actuators' force range)
  times one draw per robot.

MuJoCo derives a few quantities from the masses once, when it compiles a
model (the subtree masses, the constraint solver's ``*_invweight0`` and
``dof_M0``).  The subtree masses follow every drawn mass; the payload is a
free body, so its inverse weights and ``dof_M0`` are rescaled exactly and
a drawn payload mass steps exactly like a scene compiled with that mass
(tests/test_randomize.py).  The robots' links keep the nominal inverse
weights, as in Playground and legged_gym (an articulated chain's would need
MuJoCo's ``mj_setConst`` per environment).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jp
import mujoco
import numpy as np

from quadteam.checks import validate

# name -> (lowest, highest) a range may reach, the unit, and how it is drawn
# ("env": one value per environment, "robot": one per robot, "body": one per
# robot body).
QUANTITIES: dict[str, tuple[float, float, str, str]] = {
    "payload_mass_range": (0.1, 200.0, "kg", "env"),
    "payload_com_offset": (-1.0, 1.0, "m", "env"),
    "ground_friction": (0.01, 3.0, "", "env"),
    "payload_friction": (0.01, 3.0, "", "env"),
    "link_mass_scale": (0.1, 3.0, "", "body"),
    "stiffness_scale": (0.1, 3.0, "", "robot"),
    "damping_scale": (0.1, 3.0, "", "robot"),
    "torque_scale": (0.1, 3.0, "", "robot"),
}


def _range_rule(name: str):
    lo, hi, unit, _ = QUANTITIES[name]
    unit = f" {unit}" if unit else ""

    def ok(v) -> bool:
        return len(v) == 0 or (len(v) == 2 and lo <= v[0] <= v[1] <= hi)

    return ok, f"must be [] (off) or [low, high] with {lo:g} <= low <= high <= {hi:g}{unit}"


@dataclasses.dataclass(frozen=True)
class RandomizeConfig:
    """``[randomize]``: a ``[low, high]`` range per quantity, drawn uniformly
    per environment at every reset; ``[]`` (the default): the scene's value.
    See :mod:`quadteam.randomize` for what each one changes."""

    payload_mass_range: tuple[float, ...] = ()
    """Payload mass (kg); the paper's tests span 5-30."""
    payload_com_offset: tuple[float, ...] = ()
    """Payload centre of mass along its x axis (m)."""
    ground_friction: tuple[float, ...] = ()
    """Terrain-foot sliding friction (the scene's 0.7 otherwise)."""
    payload_friction: tuple[float, ...] = ()
    """Payload-robot sliding friction (the scene's 0.7 otherwise)."""
    link_mass_scale: tuple[float, ...] = ()
    """Factor on each robot link's mass and inertia, one draw per link."""
    stiffness_scale: tuple[float, ...] = ()
    """Factor on each robot's PD stiffness kp (80 N m/rad), one draw per robot."""
    damping_scale: tuple[float, ...] = ()
    """Factor on each robot's PD damping kv (2 N m s/rad), one draw per robot."""
    torque_scale: tuple[float, ...] = ()
    """Factor on each robot's torque limit (80 N m), one draw per robot."""

    def __post_init__(self):
        validate(self, {name: _range_rule(name) for name in QUANTITIES})

    @property
    def active(self) -> tuple[str, ...]:
        """The quantities given a range, in :data:`QUANTITIES` order."""
        return tuple(n for n in QUANTITIES if getattr(self, n))

    @property
    def on(self) -> bool:
        return bool(self.active)


class Randomizer:
    """The model entries a :class:`RandomizeConfig` changes, and the draws that set them.

    ``fields`` lists ``(model field, flat indices into it)``; ``values``
    returns their new values, concatenated in that order, as one vector of
    ``size`` per environment.
    """

    def __init__(self, cfg: RandomizeConfig, model: mujoco.MjModel, index, num_agents: int):
        self.cfg = cfg
        self.num_agents = num_agents
        payload = index.payload_body
        writes, robot_bodies = _model_writes(cfg, model, index, num_agents)
        self.num_bodies = robot_bodies.size
        self._robot_of_act = np.repeat(np.arange(num_agents), index.actuators.shape[1])
        self._writes = [
            (q, f, i, np.asarray(getattr(model, f)).ravel()[i].copy()) for q, f, i in writes
        ]
        self._payload_mass0 = float(model.body_mass[payload])
        self._descendant = _descendants(model)

        # One (field, indices) per model field, in first-written order.
        fields: dict[str, list[np.ndarray]] = {}
        for _, f, i, _ in self._writes:
            fields.setdefault(f, []).append(i)
        self.fields = [(f, np.concatenate(parts)) for f, parts in fields.items()]
        self.size = sum(i.size for _, i in self.fields)
        ends = np.cumsum([i.size for _, i in self.fields])
        self._parts = [slice(e - i.size, e) for e, (_, i) in zip(ends, self.fields, strict=True)]
        self._views: dict[int, tuple] = {}
        self._nominal_mass = jp.asarray(model.body_mass, jp.float32)
        self._mass_idx = dict(self.fields).get("body_mass", np.zeros(0, int))

    # --- draws --------------------------------------------------------------

    def draw(self, key: jax.Array) -> dict[str, jax.Array]:
        """One environment's draws: ``{quantity: value}`` for each active quantity."""
        shapes = {"env": (), "robot": (self.num_agents,), "body": (self.num_bodies,)}
        out = {}
        for name, k in zip(
            self.cfg.active, jax.random.split(key, len(self.cfg.active)), strict=True
        ):
            lo, hi = getattr(self.cfg, name)
            out[name] = jax.random.uniform(k, shapes[QUANTITIES[name][3]], minval=lo, maxval=hi)
        return out

    def values(self, draws: dict[str, jax.Array]) -> jax.Array:
        """``[size]``: the new values of :attr:`fields`' entries for these draws."""
        per_field: dict[str, list[jax.Array]] = {f: [] for f, _ in self.fields}
        for quantity, field, idx, nominal in self._writes:
            if quantity == "subtree":  # from the new masses of every body
                mass = self._nominal_mass.at[self._mass_idx].set(
                    jp.concatenate(per_field["body_mass"])
                )
                per_field[field].append(self._descendant @ mass)
                continue
            draw = draws[quantity.removeprefix("1/")]
            per_field[field].append(self._value(quantity, field, idx, nominal, draw))
        return jp.concatenate([jp.concatenate(per_field[f]) for f, _ in self.fields])

    def _value(self, quantity, field, idx, nominal, draw) -> jax.Array:
        nominal = jp.asarray(nominal, jp.float32)
        if quantity == "payload_mass_range":
            return nominal * (draw / self._payload_mass0)  # mass and inertia alike
        if quantity == "1/payload_mass_range":
            return nominal * (self._payload_mass0 / draw)
        if quantity in ("payload_com_offset", "ground_friction", "payload_friction"):
            return jp.broadcast_to(draw, nominal.shape)
        if quantity == "link_mass_scale":  # body_mass [B] or body_inertia [B * 3]
            return nominal * jp.repeat(draw, idx.size // self.num_bodies)
        # per robot, over its actuators (forcerange: two entries per actuator)
        per_act = draw[self._robot_of_act]
        return nominal * jp.repeat(per_act, idx.size // per_act.size)

    # --- applying them --------------------------------------------------------

    def apply_mjx(self, model, values: jax.Array):
        """``mjx.Model`` with :attr:`fields` set to ``values`` (one environment's)."""
        changes, start = {}, 0
        for field, idx in self.fields:
            base = getattr(model, field)
            flat = base.ravel().at[idx].set(values[start : start + idx.size].astype(base.dtype))
            changes[field] = flat.reshape(base.shape)
            start += idx.size
        return model.replace(**changes)

    def apply_mujoco(self, model: mujoco.MjModel, values: np.ndarray) -> None:
        """Writes ``values`` (one environment's) into MuJoCo C ``model`` in place.

        The flat views of ``model``'s fields are made once per model (a
        thread's own copy, written before each of its environments' steps):
        5 us a write instead of 28 us through the bindings' attribute lookups.
        """
        views = self._views.get(id(model))
        if views is None or views[0] is not model:
            flat = [getattr(model, field).reshape(-1) for field, _ in self.fields]
            for view, (field, _) in zip(flat, self.fields, strict=True):  # views, not copies
                assert np.shares_memory(view, getattr(model, field)), field
            views = self._views[id(model)] = (model, flat)
        for view, (_, idx), part in zip(views[1], self.fields, self._parts, strict=True):
            view[idx] = values[part]


def _flat_indices(model: mujoco.MjModel, field: str, rows, cols=None) -> np.ndarray:
    """Flat indices into ``model.<field>`` of ``rows`` (and ``cols``: all if None)."""
    shape = getattr(model, field).shape
    rows = np.atleast_1d(np.asarray(rows))
    if len(shape) == 1:
        return rows
    cols = np.arange(shape[1]) if cols is None else np.atleast_1d(cols)
    return (rows[:, None] * shape[1] + cols[None, :]).ravel()


def _model_writes(cfg: RandomizeConfig, model: mujoco.MjModel, index, num_agents: int):
    """What ``cfg`` changes: ``[(quantity, model field, flat indices)]`` (quantity
    "1/q": scales as 1 / q; "subtree": the bodies' subtree masses), and the
    robots' bodies.  Clears the payload's "sameframe" flag where its centre of
    mass is drawn."""
    payload = index.payload_body
    prefixes = tuple(f"a{i}_" for i in range(num_agents))
    robot_bodies = np.array(
        [b for b in range(model.nbody) if model.body(b).name.startswith(prefixes)]
    )
    geoms = {model.geom(g).name: g for g in range(model.ngeom)}
    ground = [index.terrain_geom, *index.foot_geoms.ravel()]
    carrying = [geoms["payload"]] + [
        geoms[f"a{i}_{n}"] for i in range(num_agents)
        for n in ("support_x", "support_y", "trunk_collision")
    ]  # fmt: skip
    acts = index.actuators.ravel()
    writes: list[tuple[str, str, np.ndarray]] = []

    def write(quantity: str, field: str, rows, cols=None) -> None:
        writes.append((quantity, field, _flat_indices(model, field, rows, cols)))

    if cfg.payload_mass_range:  # a free body: its inverse weights scale as 1 / mass
        for field in ("body_mass", "body_inertia"):
            write("payload_mass_range", field, payload)
        write("payload_mass_range", "dof_M0", index.payload_qvel)
        write("1/payload_mass_range", "body_invweight0", payload)
        write("1/payload_mass_range", "dof_invweight0", index.payload_qvel)
    if cfg.payload_com_offset:
        # MuJoCo C skips the inertial offset of a body compiled with its
        # inertia at its origin ("sameframe"); MJX always applies it.
        # Clearing the flag on the environment's own model makes both
        # read the drawn offset.
        model.body_sameframe[payload] = mujoco.mjtSameFrame.mjSAMEFRAME_NONE
        write("payload_com_offset", "body_ipos", payload, 0)
    if cfg.ground_friction:
        write("ground_friction", "geom_friction", ground, 0)
    if cfg.payload_friction:
        write("payload_friction", "geom_friction", carrying, 0)
    if cfg.link_mass_scale:
        for field in ("body_mass", "body_inertia"):
            write("link_mass_scale", field, robot_bodies)
    if cfg.payload_mass_range or cfg.link_mass_scale:  # every body's subtree mass
        write("subtree", "body_subtreemass", np.arange(model.nbody))
    if cfg.stiffness_scale:
        write("stiffness_scale", "actuator_gainprm", acts, 0)
        write("stiffness_scale", "actuator_biasprm", acts, 1)
    if cfg.damping_scale:
        write("damping_scale", "actuator_biasprm", acts, 2)
    if cfg.torque_scale:
        write("torque_scale", "actuator_forcerange", acts)
    return writes, robot_bodies


def _descendants(model: mujoco.MjModel) -> np.ndarray:
    """``[i, j]`` = 1 where body j is in body i's subtree (i itself included)."""
    descendant = np.eye(model.nbody)
    for j in range(model.nbody - 1, 0, -1):  # children follow their parents
        descendant[model.body_parentid[j]] += descendant[j]
    return (descendant > 0).astype(np.float32)
