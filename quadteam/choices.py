"""The names configs and flags choose among, importable without JAX or MuJoCo.

Every CLI builds its parser from these and from the config dataclasses of
:mod:`quadteam.train_config` (``train/flags.py``), so that ``--help`` answers
at once, before the seconds JAX and MuJoCo take to load.  The modules that
own each name import it from here: :mod:`quadteam.physics` (``BACKENDS``),
:mod:`quadteam.networks` (``LAYOUTS``, checked against its registry on
import), :mod:`quadteam.config` (the scenario files, ``parse_bool``) and
:mod:`quadteam.evaluate` (``EVAL_JOINT_NOISE``).
"""

from __future__ import annotations

from pathlib import Path

BACKENDS = ("mjx", "mjx-warp", "mujoco", "auto")
"""Physics backends (:mod:`quadteam.physics`)."""

LAYOUTS = ("decentralized", "centralized", "shared", "pooled")
"""Actor-critic layouts, in the order of :data:`quadteam.networks.LAYOUT_REGISTRY`."""

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "envs" / "scenarios"

EVAL_JOINT_NOISE = 0.05
"""``EvalConfig.joint_noise``: each evaluation episode's start draw (rad)."""

_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


def scenario_names() -> list[str]:
    """The scenario files' names (``envs/scenarios/<name>.toml``)."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def parse_bool(text: str) -> bool:
    """'1'/'true'/'yes'/'on' -> True, '0'/'false'/'no'/'off' -> False (any case).

    Anything else is a ValueError: a typo such as ``--flag flase`` must not
    silently mean False.
    """
    low = str(text).strip().lower()
    if low in _TRUE or low in _FALSE:
        return low in _TRUE
    raise ValueError(f"{text!r} is not a boolean; use one of {'/'.join(_TRUE + _FALSE)}")
