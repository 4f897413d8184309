"""The seam between the simulator and everything else: one contract, two backends.

A backend advances the team's physics by one control step (``n_substeps``
physics steps at fixed controls) and hands back what the environment reads:
positions, velocities and the sensor readings (foot positions and
velocities, actuator forces; ``envs/robot.xml`` names them).  Targets,
rewards and observations are computed from those alone, by the same pure
functions, whichever backend ran.

* ``mjx``: MuJoCo MJX, jitted and batched with the rest of the step (the
  accelerator path).  Its state is the whole ``mjx.Data``.
* ``mjx-warp``: the same through MJX's Warp implementation
  (``mjx.put_model(m, impl="warp")``; needs ``warp-lang``, the ``warp``
  extra).  Warp's contact buffers are shared by the batch: each
  environment has ``WARP_CONTACTS_PER_ENV`` of them for batches up to
  ``WARP_MAX_ENVS`` (``env.max_batch``; the trainer refuses a larger one).
* ``mujoco``: MuJoCo C on every CPU core.  The step leaves XLA through
  ``jax.pure_callback``; a persistent pool of threads steps the batch's
  environments with ``mujoco.mj_step``, which releases the GIL.  Its state
  is :class:`PhysicsData`: the fields one step carries to the next, so an
  environment state stays a pure value (checkpoints, auto-reset and the
  jitted trainer work as under MJX).
* ``auto``: ``mujoco`` where JAX's default platform is the CPU; on one GPU
  ``mjx-warp`` where Warp is installed, else ``mjx`` (:func:`resolve_backend`).

Both backends read the sensors at the same moment: MuJoCo evaluates them in
the forward pass at the start of a physics step, so after a control step
they describe the state before its last integration, under MJX and MuJoCo C
alike.  A MuJoCo C step that goes unstable (MuJoCo's bad-qacc warning, after
which it silently resets the data) comes back as non-finite positions, which
the environment records as ``event/nan`` exactly as it does for MJX.
"""

from __future__ import annotations

import copy
import importlib.util
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jp
import mujoco
import numpy as np
from flax import struct

from quadteam.choices import BACKENDS  # the names, without JAX, for --help
from quadteam.mjx_import import mjx
from quadteam.scene import PARKED_DEPTH

# Warp's capacities (MuJoCo Warp sizes its buffers up front): contacts for a
# whole batch (``naconmax``, shared out among the environments a step sees)
# and constraint rows per environment (``njmax``).  A team on a heightfield
# has about 30 contacts; 64 leaves room for all 16 feet and the payload's.
WARP_CONTACTS_PER_ENV = 64
WARP_MAX_ENVS = 8192
WARP_NJMAX = 256
# MuJoCo Warp prints from its kernels whenever a step overflows anything
# (``m.opt.warn_overflow``, a mask of ``mujoco_warp.OverflowType``).  Two of
# them are ours by choice: the solver's 4 Newton and 5 line-search iterations
# (chosen for their agreement with MuJoCo C, PERF.md), reached in nearly every
# step: on one GPU a benchmark run printed 387 758 lines, and the training
# iteration ran 1.20 times as fast without them (PERF.md).  Those two stay
# silent; every other overflow (contacts, constraint rows, heightfield
# prisms) still prints.
WARP_SILENT_OVERFLOWS = (1 << 9) | (1 << 10)  # OverflowType.ITERATIONS | LS_ITERATIONS

# The mjx.Data fields one step carries to the next (the rest it recomputes).
CARRIED = ("qpos", "qvel", "act", "ctrl", "qacc_warmstart", "time")
_UNSTABLE = (
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQPOS,
)


def _quiet_warp(model: mjx.Model) -> mjx.Model:
    """``model`` with :data:`WARP_SILENT_OVERFLOWS` left out of Warp's
    warning mask (a static field: the kernels compile with it)."""
    impl = model.opt._impl
    mask = int(impl.warn_overflow) & ~WARP_SILENT_OVERFLOWS
    return model.replace(opt=model.opt.replace(_impl=impl.replace(warn_overflow=mask)))


def check_backend(name: str) -> None:
    """A ValueError naming an unknown backend (JAX is not started: ``auto``
    is not resolved, so this may run at import time)."""
    if name not in BACKENDS:
        raise ValueError(f"backend={name!r} is unknown; choose one of {', '.join(BACKENDS)}")


def warp_installed() -> bool:
    """Whether NVIDIA Warp (``warp-lang``, the ``warp`` extra) imports here."""
    if importlib.util.find_spec("warp") is None:
        return False
    try:
        import warp  # noqa: F401
    except ImportError:  # a broken install: auto keeps to the JAX implementation
        return False
    return True


def resolve_backend(name: str, flat: bool = False) -> str:
    """``mjx``, ``mjx-warp`` or ``mujoco`` for a backend name.  ``auto`` is decided
    by JAX's platform: ``mujoco`` on a CPU; on one GPU ``mjx-warp`` where Warp
    is installed (its contact buffers hold one device's batch), else ``mjx``.
    The Warp implementation trained 4.1 times as fast as the JAX one at 4096
    environments on one H100 on flat ground (PERF.md), and on terrain (from
    its atlases, see :class:`MjxPhysics`) at 201 000 env steps/s, three times
    the JAX one's rate on flat ground, which heightfield contacts only slow
    (lab log 45).  ``flat`` no longer changes the choice."""
    check_backend(name)
    if name == "auto":
        if jax.default_backend() == "cpu":
            return "mujoco"
        return "mjx-warp" if _warp_fits() is None else "mjx"
    return name


def _warp_fits() -> str | None:
    """Why ``auto`` keeps to MJX's JAX implementation off a CPU, or None where
    the Warp implementation can run."""
    if jax.default_backend() != "gpu":
        return f"Warp runs on NVIDIA GPUs, not {jax.default_backend()}"
    if jax.device_count() > 1:
        return f"{jax.device_count()} devices: Warp's contact buffers hold one device's batch"
    if not warp_installed():
        return "Warp is not installed"
    return None


def auto_reason(backend: str, flat: bool = True) -> str:
    """Why ``auto`` chose ``backend`` (a resolved name), for a run's first lines."""
    if backend == "mujoco":
        return "no accelerator found, so MuJoCo C on the CPU"
    if backend == "mjx-warp":
        return "one GPU and Warp installed, so MJX's Warp implementation"
    return f"an accelerator, so MJX's JAX implementation ({_warp_fits()})"


@struct.dataclass
class PhysicsData:
    """The MuJoCo C backend's physics state of one environment (or a batch).

    The same field names as ``mjx.Data``, so code reading ``data.qpos`` or
    ``data.sensordata`` does not know which backend ran.
    """

    qpos: jax.Array  # [nq]
    qvel: jax.Array  # [nv]
    act: jax.Array  # [na]
    ctrl: jax.Array  # [nu]
    qacc_warmstart: jax.Array  # [nv] the constraint solver's warm start
    time: jax.Array  # []
    sensordata: jax.Array  # [nsensordata] read at the last physics step


def cpu_threads() -> int:
    """Cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def check_warp() -> None:
    """A ValueError saying how to install Warp, where it is missing."""
    try:
        import warp  # noqa: F401
    except ImportError:  # a ValueError: every command reports it in one line
        raise ValueError(
            "backend mjx-warp needs NVIDIA Warp: pip install -e '.[warp]' (warp-lang); "
            "or use backend mjx or mujoco"
        ) from None


# Tiles a side of one Warp heightfield atlas.  Warp's heightfield contacts
# are float32 in the heightfield's frame: on one atlas of 34 x 33 terrains
# (540 x 400 m) a team on a far tile of zScale 0.5 fell through and went
# NaN in 50 steps (lab log 45), on 5 x 5 (80 x 60 m) it stood as on
# MuJoCo C, within the tolerances of tests/test_physics.py.
MAX_ATLAS_SIDE = 5


def atlas_layout(count: int) -> tuple[int, tuple[int, int]]:
    """``(atlases, (nx, ny))`` for ``count`` terrains: one atlas, the most nearly
    square grid, where they fit in ``MAX_ATLAS_SIDE`` x ``MAX_ATLAS_SIDE``;
    else as many atlases of that size as they need."""
    side = MAX_ATLAS_SIDE
    if count <= side * side:
        nx = int(np.ceil(np.sqrt(count)))
        return 1, (nx, int(np.ceil(count / nx)))
    return int(np.ceil(count / (side * side))), (side, side)


def _fill_atlas(mj_model: mujoco.MjModel, hfield_data: np.ndarray, atlases: int) -> None:
    """Writes the bank ``hfield_data [L, V, nrow * ncol]`` into ``mj_model``'s
    heightfields, ``atlases`` atlases of :func:`atlas_layout`'s tiles each:
    terrain ``t = l * V + v`` at tile ``t % T`` (row-major) of atlas ``t // T``
    (``T`` tiles an atlas); unused tiles stay flat."""
    levels, variants, n = hfield_data.shape
    count = levels * variants
    want, (nx, ny) = atlas_layout(count)
    arow, acol = int(mj_model.hfield_nrow[0]), int(mj_model.hfield_ncol[0])
    nrow, ncol = arow // ny, acol // nx
    if (
        atlases != want or mj_model.nhfield != want or nrow * ncol != n
        or nrow * ny != arow or ncol * nx != acol
    ):  # fmt: skip
        raise ValueError(
            f"the Warp terrain needs {want} heightfield(s) of {nx} x {ny} tiles of {n} points, "
            f"the model has {mj_model.nhfield} of {arow} x {acol}"
        )
    per = nx * ny
    tiles = np.zeros((want * per, nrow, ncol), np.float32)
    tiles[:count] = hfield_data.reshape(count, nrow, ncol)
    # [atlas, tile row, row, tile column, column]: each atlas row-major in its tiles
    grid = tiles.reshape(want, ny, nx, nrow, ncol).transpose(0, 1, 3, 2, 4)
    mj_model.hfield_data[:] = grid.reshape(-1)


class MjxPhysics:
    """MJX: a ``lax.scan`` of ``mjx.step`` inside the jitted env step.

    ``impl="warp"``: MJX's Warp implementation (backend ``mjx-warp``), the
    same contract; ``max_envs`` sizes its shared contact buffers.  MuJoCo
    Warp holds one ``hfield_data`` for every world (and MJX keeps
    ``geom_dataid`` static), so on terrain every ``(level, variant)`` is a
    tile of an atlas, a heightfield of at most ``MAX_ATLAS_SIDE`` x
    ``MAX_ATLAS_SIDE`` terrains side by side, with as many atlases as the
    bank needs (:func:`quadteam.scene.build_model`'s ``tiles`` and
    ``atlases``), filled from ``hfield_data`` here; each environment's step
    places its atlas's geom (:meth:`place_terrain`) so that its own tile lies
    where the single terrain of MuJoCo C and the JAX implementation does,
    and parks the others far below.  These geoms are static (the world
    body's and a jointless body's welded to it), which Warp positions once,
    in ``make_data``, and never again: their ``geom_xpos`` in each world's
    data is where that world's ground is.
    """

    def __init__(
        self, mj_model: mujoco.MjModel, hfield_data: jax.Array | None, n_substeps: int,
        randomizer=None, impl: str = "jax", max_envs: int = WARP_MAX_ENVS,
        terrain: tuple | None = None,
    ):  # fmt: skip
        if impl == "warp":
            check_warp()
        self.impl = impl
        self.name = "mjx" if impl == "jax" else f"mjx-{impl}"
        self._mj_model = mj_model
        self._max_envs = max_envs
        self.max_batch = max_envs if impl == "warp" else None  # None: any batch
        self._hfield_data = hfield_data  # [L, V, nrow * ncol] or None (a plane)
        # Warp on terrain: (the atlases' geoms [K], each terrain's atlas [L * V]
        # and position there [L * V, 3], where an unused atlas waits [3],
        # variants); ``terrain`` = (geoms, atlas and position of each terrain,
        # parked position).
        self._atlas = None
        if impl == "warp" and hfield_data is not None:
            geoms, tile_atlas, tile_pos, parked = terrain
            _fill_atlas(mj_model, np.asarray(hfield_data), len(geoms))
            self._atlas = (
                np.asarray(geoms), jp.asarray(tile_atlas, jp.int32),
                jp.asarray(tile_pos, jp.float32), jp.asarray(parked, jp.float32),
                np.shape(hfield_data)[1],
            )  # fmt: skip
            self._hfield_data = None
        self.mjx_model = mjx.put_model(mj_model, impl=impl)
        if impl == "warp":
            self.mjx_model = _quiet_warp(self.mjx_model)
        self.n_substeps = n_substeps
        self._randomizer = randomizer  # quadteam.randomize.Randomizer or None

    def make_data(self) -> mjx.Data:
        if self.impl == "jax":
            return mjx.make_data(self.mjx_model)
        return mjx.make_data(
            self._mj_model, impl=self.impl, naconmax=WARP_CONTACTS_PER_ENV * self._max_envs,
            njmax=WARP_NJMAX,
        )  # fmt: skip

    def model_at(self, level: jax.Array, variant: jax.Array) -> mjx.Model:
        """The model of terrain ``(level, variant)`` (on Warp's atlas, every
        terrain's: the data places it, :meth:`place_terrain`)."""
        if self._hfield_data is None:
            return self.mjx_model
        return self.mjx_model.replace(hfield_data=self._hfield_data[level, variant])

    def place_terrain(self, data: mjx.Data, level: jax.Array, variant: jax.Array) -> mjx.Data:
        """``data`` with terrain ``(level, variant)`` under the team: on Warp's
        atlases, its atlas's geom moved so that its tile lies where the single
        terrain does and the others parked; otherwise ``data`` itself."""
        if self._atlas is None:
            return data
        geoms, tile_atlas, tile_pos, parked, num_variants = self._atlas
        k = level * num_variants + variant
        here = (jp.arange(len(geoms)) == tile_atlas[k])[:, None]
        return data.replace(
            geom_xpos=data.geom_xpos.at[geoms].set(jp.where(here, tile_pos[k], parked))
        )

    def step(self, data: mjx.Data, level: jax.Array, variant: jax.Array, params=None) -> mjx.Data:
        """``params``: this environment's randomized model values (see
        :mod:`quadteam.randomize`), or None for the nominal model."""
        model = self.model_at(level, variant)
        data = self.place_terrain(data, level, variant)
        if params is not None:
            model = self._randomizer.apply_mjx(model, params)
            if self._atlas is not None and len(self._atlas[0]) > 1:
                geoms = self._atlas[0]  # every atlas the ground friction the first got
                friction = model.geom_friction.at[geoms[1:]].set(model.geom_friction[geoms[0]])
                model = model.replace(geom_friction=friction)

        def physics_step(d, _):
            return mjx.step(model, d), None

        data, _ = jax.lax.scan(physics_step, data, None, length=self.n_substeps)
        return data


class MujocoPhysics:
    """MuJoCo C on a persistent thread pool, reached from JAX by ``pure_callback``.

    The terrain bank (every ``(level, variant)`` heightfield) is held once,
    as arrays; each thread owns one ``MjModel`` and loads into it the
    heightfield of the environment it steps next, visiting its environments
    grouped by terrain so that a terrain is loaded once per chunk (a plane:
    one shared model, nothing to load).  The bank can then hold hundreds of
    terrains per level at the memory of their heights alone.  Each call
    splits the batch into one contiguous chunk per thread; a thread loads an
    environment's carried fields into its own scratch ``MjData``, steps it
    ``n_substeps`` times and writes the result back.  ``timing`` accumulates
    the seconds spent in the callback (``seconds``) and, of them, on the pool
    (``pool_seconds``; the rest is copying arrays in and out).

    With the batch split over several devices of one process, XLA calls back
    once per device, from several threads at a time; the calls take turns
    (``_lock``), each on the whole pool, since the scratch data and the
    loaded terrains are the pool's.
    """

    name = "mujoco"

    def __init__(
        self,
        mj_model: mujoco.MjModel,
        hfield_data: np.ndarray | None,
        n_substeps: int,
        threads: int | None = None,
        randomizer=None,
    ):
        self.n_substeps = n_substeps
        self.threads = threads or cpu_threads()
        self._flat = hfield_data is None
        self._randomizer = randomizer  # quadteam.randomize.Randomizer or None
        self._bank = None if self._flat else np.asarray(hfield_data, np.float32)  # [L, V, n]
        if self._flat and randomizer is None:
            self._thread_models = [mj_model] * self.threads  # read only: one model serves all
        else:  # each thread writes its environment's terrain or parameters into its own
            self._thread_models = [copy.deepcopy(mj_model) for _ in range(self.threads)]
        self._loaded: list[tuple[int, int] | None] = [None] * self.threads
        m = mj_model
        self.sizes = {
            "qpos": m.nq, "qvel": m.nv, "act": m.na, "ctrl": m.nu,
            "qacc_warmstart": m.nv, "sensordata": m.nsensordata,
        }  # fmt: skip
        self._scratch = [mujoco.MjData(mj_model) for _ in range(self.threads)]
        self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="mujoco")
        self._lock = threading.Lock()
        self.timing = {"calls": 0, "env_steps": 0, "seconds": 0.0, "pool_seconds": 0.0}

    def make_data(self) -> PhysicsData:
        z = {k: jp.zeros(n) for k, n in self.sizes.items()}
        return PhysicsData(time=jp.zeros(()), **z)

    def step(
        self, data: PhysicsData, level: jax.Array, variant: jax.Array, params=None
    ) -> PhysicsData:
        """``params``: this environment's randomized model values (see
        :mod:`quadteam.randomize`), or None for the nominal model."""
        extra = () if params is None else (jp.asarray(params, jp.float32),)
        shapes = tuple(
            jax.ShapeDtypeStruct(x.shape, x.dtype)
            for x in (data.qpos, data.qvel, data.act, data.qacc_warmstart, data.time,
                      data.sensordata)
        )  # fmt: skip
        qpos, qvel, act, warm, time_, sensordata = jax.pure_callback(
            self._host_step, shapes,
            data.qpos, data.qvel, data.act, data.ctrl, data.qacc_warmstart, data.time,
            jp.asarray(level, jp.int32), jp.asarray(variant, jp.int32), *extra,
            vmap_method="broadcast_all",
        )  # fmt: skip
        return data.replace(
            qpos=qpos, qvel=qvel, act=act, qacc_warmstart=warm, time=time_, sensordata=sensordata
        )

    # --- host side ----------------------------------------------------------

    def _host_step(self, qpos, qvel, act, ctrl, warm, time_, level, variant, params=None):
        """The callback: NumPy arrays with any leading batch shape in, the same out."""
        t0 = time.perf_counter()
        lead = np.shape(time_)  # batch dims (none for an unbatched call)
        n = int(np.prod(lead, dtype=np.int64))
        state = [np.asarray(x, np.float64).reshape(n, -1) for x in (qpos, qvel, act, ctrl, warm)]
        time_ = np.asarray(time_, np.float64).reshape(n)
        if self._flat:
            level = variant = np.zeros(n, np.int64)
        else:
            level = np.broadcast_to(np.asarray(level), lead).reshape(n)
            variant = np.broadcast_to(np.asarray(variant), lead).reshape(n)
        if params is not None:
            params = np.asarray(params, np.float64).reshape(n, -1)
        sizes = self.sizes
        out = {
            "qpos": np.empty((n, sizes["qpos"])),
            "qvel": np.empty((n, sizes["qvel"])),
            "act": np.empty((n, sizes["act"])),
            "qacc_warmstart": np.empty((n, sizes["qvel"])),
            "time": np.empty(n),
            "sensordata": np.empty((n, sizes["sensordata"])),
        }
        chunks = [c for c in np.array_split(np.arange(n), self.threads) if c.size]

        def work(k: int) -> None:
            d = self._scratch[k]  # one scratch MjData and MjModel per chunk and thread
            m = self._thread_models[k]
            chunk = chunks[k]
            if not self._flat:  # each terrain loaded once per chunk
                chunk = chunk[np.lexsort((variant[chunk], level[chunk]))]
            for i in chunk:
                if not self._flat and self._loaded[k] != (level[i], variant[i]):
                    m.hfield_data[:] = self._bank[level[i], variant[i]].reshape(-1)
                    self._loaded[k] = (level[i], variant[i])
                if params is not None:
                    self._randomizer.apply_mujoco(m, params[i])
                self._step_one(d, m, i, state, time_, out)

        t_wait = time.perf_counter()
        with self._lock:
            t0 += time.perf_counter() - t_wait  # waiting for its turn is not the physics'
            t_pool = time.perf_counter()
            list(self._pool.map(work, range(len(chunks))))
            self.timing["pool_seconds"] += time.perf_counter() - t_pool
            self.timing["calls"] += 1
            self.timing["env_steps"] += n
            self.timing["seconds"] += time.perf_counter() - t0
        dtype = np.asarray(qpos).dtype
        return tuple(
            out[k].reshape(lead + out[k].shape[1:]).astype(dtype)
            for k in ("qpos", "qvel", "act", "qacc_warmstart", "time", "sensordata")
        )

    def _step_one(self, d, m, i, state, time_, out) -> None:
        """Environment ``i``: load its state into scratch ``d``, step model ``m``, read back."""
        qpos, qvel, act, ctrl, warm = state
        d.qpos[:] = qpos[i]
        d.qvel[:] = qvel[i]
        if m.na:
            d.act[:] = act[i]
        d.ctrl[:] = ctrl[i]
        d.qacc_warmstart[:] = warm[i]
        d.time = time_[i]
        # Counted afresh for every step: the scratch data is reused, and MuJoCo's
        # reset after an instability sets a warning's count to 1 (not +1), so a
        # second instability on the same scratch would not raise the count.
        for w in _UNSTABLE:
            d.warning[w].number = 0
        mujoco.mj_step(m, d, self.n_substeps)
        unstable = any(d.warning[w].number > 0 for w in _UNSTABLE)
        out["qpos"][i] = np.nan if unstable else d.qpos
        out["qvel"][i] = d.qvel
        out["act"][i] = d.act
        out["qacc_warmstart"][i] = d.qacc_warmstart
        out["time"][i] = d.time
        out["sensordata"][i] = d.sensordata

    def close(self) -> None:
        self._pool.shutdown(wait=True)


def make_physics(
    backend: str, mj_model: mujoco.MjModel, hfield_data, n_substeps: int, randomizer=None,
    bank_model=None,
) -> MjxPhysics | MujocoPhysics:  # fmt: skip
    """The physics of a backend name (``auto`` resolved, see :func:`resolve_backend`);
    ``randomizer``: a :class:`quadteam.randomize.Randomizer` whose values ``step``
    may be given, or None.  ``bank_model(tiles, atlases)``: the same scene
    with ``atlases`` heightfields, each an atlas of ``tiles = (nx, ny)``
    terrains, and each tile's centre from its atlas's (metres, x and y),
    which ``mjx-warp`` needs on terrain (see :class:`MjxPhysics`)."""
    name = resolve_backend(backend, flat=hfield_data is None)
    if name == "mjx-warp" and hfield_data is not None:
        if bank_model is None:
            raise ValueError("backend mjx-warp on terrain needs the scene with its terrain atlas")
        levels, variants = np.shape(hfield_data)[:2]
        count = levels * variants
        atlases, tiles = atlas_layout(count)
        atlas_model, tile_offsets = bank_model(tiles, atlases)
        names = ["terrain"] + [f"terrain_{k}" for k in range(1, atlases)]
        geoms = [int(atlas_model.geom(n).id) for n in names]
        base = np.asarray(mj_model.geom_pos[mj_model.geom("terrain").id], np.float64)
        per = tiles[0] * tiles[1]
        tile_pos = [base - [*tile_offsets[t % per], 0.0] for t in range(count)]
        tile_atlas = [t // per for t in range(count)]
        parked = base - [0.0, 0.0, PARKED_DEPTH]
        return MjxPhysics(
            atlas_model, np.asarray(hfield_data), n_substeps, randomizer=randomizer,
            impl="warp", terrain=(geoms, tile_atlas, tile_pos, parked),
        )  # fmt: skip
    if name in ("mjx", "mjx-warp"):
        hfield = None if hfield_data is None else jp.asarray(hfield_data)
        impl = "jax" if name == "mjx" else "warp"
        return MjxPhysics(mj_model, hfield, n_substeps, randomizer=randomizer, impl=impl)
    hfield = None if hfield_data is None else np.asarray(hfield_data)
    return MujocoPhysics(mj_model, hfield, n_substeps, randomizer=randomizer)
