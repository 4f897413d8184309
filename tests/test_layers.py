"""The layers import only what they need: reading runs and plotting them loads
no training loop, no orbax (and the plots no JAX at all); the deployed team's
runner no JAX (tests/test_play.py runs it)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
HEAVY = ("jax", "flax", "optax", "orbax", "brax", "quadteam.ppo.runner", "quadteam.ppo.checkpoint")


def _loaded_after(module: str) -> list[str]:
    code = (
        f"import sys, json; import {module}\n"
        f"print(json.dumps(sorted(m for m in sys.modules if m in {HEAVY!r} "
        f"or m.split('.')[0] in {HEAVY!r})))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("module", ["quadteam.results", "quadteam.rundir", "quadteam.play"])
def test_reading_runs_and_plotting_load_no_jax(module):
    assert _loaded_after(module) == []


def test_evaluation_loads_no_module_of_the_trainer_and_no_optax_or_orbax():
    """evaluate, sweep, compare and the results page read runs and roll their
    policies out: the networks, the normalizer and TrainConfig live outside
    quadteam.ppo, so none of them loads the trainer."""
    code = (
        "import sys, json; import quadteam.evaluate, quadteam.sweep, quadteam.compare, "
        "quadteam.results, quadteam.remake\n"
        "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'optax', "
        "'orbax') or m.startswith('quadteam.ppo'))))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    loaded = json.loads(r.stdout.strip().splitlines()[-1])
    assert "jax" in loaded  # it rolls the policy out under JAX
    assert [m for m in loaded if m.split(".")[0] != "jax"] == [], loaded


@pytest.mark.parametrize("module", ["quadteam.env", "quadteam.brax_compat"])
def test_mjx_is_imported_without_its_warp_lines(module):
    """mujoco.mjx prints "Failed to import warp" twice without warp-lang; quadteam's
    modules import it through quadteam.mjx_import, which keeps those two quiet
    (brax imports mjx too, so brax_compat imports it first)."""
    r = subprocess.run([sys.executable, "-c", f"import {module}"], capture_output=True,
                       text=True, cwd=ROOT)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    assert "Failed to import" not in r.stdout + r.stderr


def test_no_class_or_function_grows_past_the_size_limits():
    """The house's ratchet (quadteam/codesize.py): a unit over the limits is
    one of the known ones and no larger than when the ratchet was set."""
    from quadteam import codesize

    found = codesize.over_limits(Path(__file__).resolve().parent.parent)
    new = sorted(set(found) - set(codesize.KNOWN_LARGER))
    assert not new, f"new units over the limits: {[(n, found[n]) for n in new]}"
    grew = {n: (codesize.KNOWN_LARGER[n], v) for n, v in found.items()
            if v > codesize.KNOWN_LARGER[n]}  # fmt: skip
    assert not grew, f"grew (was, now): {grew}"
