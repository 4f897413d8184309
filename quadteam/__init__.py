"""quadteam: four quadrupeds carrying one payload, on MJX, trained with multi-tree PPO."""

import os as _os

# An MJX step loop under XLA's CPU runtime was seen to deadlock on small
# machines with the concurrency-optimized scheduler.  Turn it off before JAX
# starts, unless the user set the flag themselves; GPU runs ignore it.
_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler"
if _FLAG not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = f"{_os.environ.get('XLA_FLAGS', '')} {_FLAG}=false".strip()

from quadteam.config import ScenarioConfig, load_scenario  # noqa: E402
from quadteam.env import State, TeamEnv, make_env  # noqa: E402

__all__ = ["ScenarioConfig", "State", "TeamEnv", "load_scenario", "make_env"]
__version__ = "0.1.0"
