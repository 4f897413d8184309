"""quadteam: four quadrupeds carrying one payload, on MJX, trained with multi-tree PPO."""

import os as _os

# An MJX step loop under XLA's CPU runtime was seen to deadlock on small
# machines with the concurrency-optimized scheduler.  Turn it off before JAX
# starts, unless the user set the flag themselves; GPU runs ignore it.
_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler"
if _FLAG not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = f"{_os.environ.get('XLA_FLAGS', '')} {_FLAG}=false".strip()

# Videos on a machine without a display: MuJoCo's offscreen renderer through
# EGL (Mesa's on a CPU, the driver's on a GPU).  Only where the library is
# there: MuJoCo fails on import if MUJOCO_GL names a missing backend.
if "MUJOCO_GL" not in _os.environ and not _os.environ.get("DISPLAY"):
    import ctypes.util as _ctypes_util

    if _ctypes_util.find_library("EGL"):
        _os.environ["MUJOCO_GL"] = "egl"


# The package's names load on first use (PEP 562), so that ``import
# quadteam.play``, the deployed team's runner, loads NumPy, MuJoCo and
# onnxruntime alone, and no JAX.
_LAZY = {
    "ScenarioConfig": "quadteam.config",
    "load_scenario": "quadteam.config",
    "State": "quadteam.env",
    "TeamEnv": "quadteam.env",
    "make_env": "quadteam.env",
}


def __getattr__(name: str):
    import importlib

    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    try:  # a submodule: quadteam.env after a bare ``import quadteam``
        return importlib.import_module(f"{__name__}.{name}")
    except ModuleNotFoundError as e:
        if e.name != f"{__name__}.{name}":
            raise
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None


__all__ = ["ScenarioConfig", "State", "TeamEnv", "load_scenario", "make_env"]
__version__ = "0.1.0"
