"""``mujoco.mjx``, imported without its two "Failed to import warp" lines.

``mujoco.mjx`` prints them when the optional ``warp-lang`` is absent; the
JAX implementation quadteam uses needs no Warp, so those two lines are
dropped (any other output is kept).  Every module of quadteam that needs
MJX imports it from here: ``from quadteam.mjx_import import mjx``.
"""

from __future__ import annotations

import contextlib
import io


def _import_quietly():
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        from mujoco import mjx
    for line in out.getvalue().splitlines():
        if not line.startswith(("Failed to import warp", "Failed to import mujoco_warp")):
            print(line)
    return mjx


mjx = _import_quietly()
