"""Shared fixtures.  MJX compiles are the slow part on a CPU, so the suite
builds each environment once per session and reuses its jitted functions."""

import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tests/toy_env.py


def _accepted(flags: list[str]) -> list[str]:
    """``flags``, if this jaxlib's XLA takes them all (it aborts a process on a
    flag it does not know: tried once, in a child), else none of them.  The
    pytest-xdist workers inherit the answer in XLA_FLAGS and ask no more."""
    import subprocess

    if all(f in os.environ.get("XLA_FLAGS", "").split() for f in flags):
        return flags
    env = {**os.environ, "XLA_FLAGS": " ".join(flags), "JAX_PLATFORMS": "cpu"}
    child = subprocess.run([sys.executable, "-c", "import jax; jax.devices()"], env=env,
                           capture_output=True)  # fmt: skip
    return flags if child.returncode == 0 else []


# XLA flags for the suite, added to the caller's (the Makefile sets the
# first).  The suite's cost is compiling, not running: with the CPU backend's
# LLVM optimisation off an MJX step compiles in about half the time (53 s ->
# 28 s on 2 cores) and runs 2.3x slower, which the few steps a test takes
# do not notice.  The programs (HLO) are the same; only the machine code is
# less optimised, so results agree with the default build to float rounding.
# QUADTEAM_TEST_XLA_OPT=1 keeps the default optimisation.
#
# The CPU backend's newer code generators cost compile time too: with its
# MLIR fusion emitters and its XNNPACK fusions off (the older elemental
# emitter instead), the flat MJX step compiled in 6.8 s instead of 12.5 s and
# the terrain step in 10.3 s instead of 17.4 s, and both ran as fast.  Those
# two flags are added only where this jaxlib takes them: XLA aborts the
# process on an unknown flag.
SUITE_XLA_FLAGS = ["--xla_cpu_enable_concurrency_optimized_scheduler=false"]
if os.environ.get("QUADTEAM_TEST_XLA_OPT") != "1":
    SUITE_XLA_FLAGS += [
        "--xla_backend_optimization_level=0",
        "--xla_llvm_disable_expensive_passes=true",
    ]
    SUITE_XLA_FLAGS += _accepted(
        ["--xla_cpu_use_fusion_emitters=false", "--xla_cpu_use_xnnpack=false"]
    )
_flags = os.environ.get("XLA_FLAGS", "").split()
os.environ["XLA_FLAGS"] = " ".join(_flags + [f for f in SUITE_XLA_FLAGS if f not in _flags])
# One persistent compilation cache for the session, shared with the CLI
# subprocesses the tests start: a program that several tests build alike (a
# run's iteration, an evaluation's rollout) is compiled once: the suite took
# 17 min 45 s instead of 20 min 25 s on a quiet 2-core machine.  A directory
# the caller set is used and kept; the session's own is removed at exit.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _cache = tempfile.mkdtemp(prefix="quadteam-xla-cache-")
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")

import jax  # noqa: E402
import pytest  # noqa: E402

import quadteam  # noqa: E402


class Compiled:
    """An environment with its batched, jitted reset and step."""

    def __init__(self, env):
        self.env = env
        self.reset = jax.jit(jax.vmap(env.reset))
        self.step = jax.jit(jax.vmap(env.step))
        self.reset_one = jax.jit(env.reset)
        self.step_one = jax.jit(env.step)


@pytest.fixture(scope="session")
def rough_mjx():
    """The terrain scenario with three levels (zScale 0, 0.05, 0.10) on MJX."""
    return Compiled(quadteam.make_env("terrain", zscale_max=0.1, backend="mjx"))


@pytest.fixture(scope="session")
def rough_c():
    """The same scenario on MuJoCo C (the CPU backend)."""
    return Compiled(quadteam.make_env("terrain", zscale_max=0.1, backend="mujoco"))


@pytest.fixture(scope="session")
def flat_mjx():
    """The straight scenario (a plane, no heightfield) on MJX: test_physics and
    test_env share its compiled reset and step (batches of two)."""
    return Compiled(quadteam.make_env("straight", backend="mjx"))


@pytest.fixture(scope="session")
def flat_c():
    """The straight scenario on MuJoCo C."""
    return Compiled(quadteam.make_env("straight", backend="mujoco"))


@pytest.fixture(scope="session", params=["mjx", "mujoco"])
def flat(request):
    """The straight scenario (a plane) on both backends: `make bench`'s default world."""
    return request.getfixturevalue("flat_mjx" if request.param == "mjx" else "flat_c")


# Every randomized quantity (tests/test_randomize.py's ranges) on both backends.
RANDOMIZED = {
    "randomize.payload_mass_range": (5.0, 30.0),
    "randomize.payload_com_offset": (-0.3, 0.3),
    "randomize.ground_friction": (0.4, 1.0),
    "randomize.payload_friction": (0.5, 1.0),
    "randomize.link_mass_scale": (0.9, 1.1),
    "randomize.stiffness_scale": (0.8, 1.2),
    "randomize.damping_scale": (0.8, 1.2),
    "randomize.torque_scale": (0.8, 1.0),
}


@pytest.fixture(scope="session")
def randomized_mjx():
    """The straight scenario with every quantity randomized, on MJX."""
    return Compiled(quadteam.make_env("straight", backend="mjx", **RANDOMIZED))


@pytest.fixture(scope="session")
def randomized_c():
    """The same on MuJoCo C."""
    return Compiled(quadteam.make_env("straight", backend="mujoco", **RANDOMIZED))


@pytest.fixture(scope="session", params=["mjx", "mujoco"])
def rough(request):
    """The environment contract holds for both backends: tests taking this run twice."""
    return request.getfixturevalue("rough_mjx" if request.param == "mjx" else "rough_c")


# --- two tiers and two workers ---------------------------------------------
# `make test` runs every test on two pytest-xdist workers (one per core of the
# 2-core CI machine: compiling is single-threaded).  Tests are scheduled in
# groups that each need one expensive thing built once per worker: the
# session's MJX environments, each test_runner run pair, and otherwise a
# test's own module (its module-scoped runs).  Heavy groups start first so
# the two workers finish together.  `make test-fast` leaves out the tests
# marked slow: those that compile an MJX step or train a run.
MJX_ENV_FIXTURES = {"rough_mjx", "flat_mjx", "randomized_mjx"}
TRAINING_MODULES = {
    "test_runner", "test_faults", "test_faults_files", "test_export",
    "test_ppo_train", "test_benchmark", "test_evaluate_world", "test_video", "test_anyteam",
}  # fmt: skip
# Longest first (seconds on 2 quiet cores, measured with --durations).
GROUP_ORDER = ["runner-mjx", "mjx-env", "test_runner", "test_faults", "test_faults_files",
               "test_ppo_train", "test_benchmark"]  # fmt: skip


def _group(item) -> str:
    params = getattr(getattr(item, "callspec", None), "params", {})
    module = item.module.__name__
    if module == "test_runner":
        return "runner-mjx" if params.get("runs") == "mjx" else "test_runner"
    on_mjx = "mjx" in (params.get("rough"), params.get("flat"))  # a both-backends fixture's
    if on_mjx or MJX_ENV_FIXTURES & set(item.fixturenames):
        return "mjx-env"
    return module


@pytest.hookimpl(tryfirst=True)  # before -m deselects by the marks added here
def pytest_collection_modifyitems(config, items):
    for item in items:
        group = _group(item)
        item.add_marker(pytest.mark.xdist_group(group))
        if group in ("runner-mjx", "mjx-env") or item.module.__name__ in TRAINING_MODULES:
            item.add_marker(pytest.mark.slow)


class _HeavyFirst:
    @pytest.hookimpl(trylast=True)  # after pytest's own ordering by fixture parameters
    def pytest_collection_modifyitems(self, items):
        rank = {g: i for i, g in enumerate(GROUP_ORDER)}
        items.sort(key=lambda it: rank.get(_group(it), len(rank)))  # stable: a file's order stays


def pytest_configure(config):
    config.pluginmanager.register(_HeavyFirst(), "quadteam-heavy-first")
