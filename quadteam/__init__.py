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


def _import_mjx_quietly() -> None:
    """``mujoco.mjx`` prints "Failed to import warp" twice when the optional
    ``warp-lang`` is absent; the JAX implementation quadteam uses needs no
    Warp, so those two lines are dropped (any other output is kept)."""
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        import mujoco.mjx  # noqa: F401
    for line in out.getvalue().splitlines():
        if not line.startswith(("Failed to import warp", "Failed to import mujoco_warp")):
            print(line)


_import_mjx_quietly()

from quadteam.config import ScenarioConfig, load_scenario  # noqa: E402
from quadteam.env import State, TeamEnv, make_env  # noqa: E402

__all__ = ["ScenarioConfig", "State", "TeamEnv", "load_scenario", "make_env"]
__version__ = "0.1.0"
