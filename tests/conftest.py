"""Shared fixtures.  MJX compiles are the slow part on a CPU, so the suite
builds each environment once per session and reuses its jitted functions."""

import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tests/toy_env.py

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_enable_concurrency_optimized_scheduler=false")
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


@pytest.fixture(scope="session", params=["mjx", "mujoco"])
def rough(request):
    """The environment contract holds for both backends: tests taking this run twice."""
    return request.getfixturevalue("rough_mjx" if request.param == "mjx" else "rough_c")
