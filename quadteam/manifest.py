"""``results/MANIFEST.json``: every file kept under ``results/``, what it backs.

The clone stays small only if what is kept is listed and bounded: each kept
run is its config, policy, gzipped metrics and evaluation summaries (no
checkpoints, no trajectories), each run under :data:`RUN_LIMIT`, the whole
folder under :data:`TOTAL_LIMIT`.  ``python -m quadteam.manifest`` rewrites
the manifest from the tree; the test suite checks the tree against it.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

from quadteam.fileio import atomic_write_text

ROOT = Path(__file__).resolve().parent.parent / "results"
MANIFEST = "MANIFEST.json"
TOTAL_LIMIT = 25 * 2**20  # bytes: the whole of results/
RUN_LIMIT = 3 * 2**20  # bytes: one kept run
# What each kept entry backs (RESULTS.md's rows); anything else is not kept.
BACKS = {
    "recipe-S0": "row 0: make train, seed 0 (the recipe from scratch)",
    "recipe-S1": "row 0: make train, seed 1",
    "recipe-S2": "row 0: make train, seed 2",
    "recipe-S0-rerun": (
        "row 0: make train again, seed 0, timed end to end on 2 cores (config and "
        "summaries; lab log 48)"
    ),
    "speed-finetuned": "row 2: parameterized velocity (Fig. 7)",
    "recipe-curve-S0": "row 3: make train CONFIG=curve, one run from recipe-S0's policy (Fig. 5)",
    "fig8-polished": "row 4: decentralized against centralized (Fig. 8)",
    "terrain-finetuned-long-resumed": (
        "lab log 2h: the old chain's terrain policy (summaries; its policy and figure in "
        "git history); its config.json serves the world test"
    ),
    "terrain-robust-gpu-H100": (
        "row 5: rough terrain (Fig. 6), the terrain robust variant trained on one H100 "
        "(make train CONFIG=gpu-terrain-robust, two jobs), evaluated on MuJoCo C"
    ),
    "terrain-unseen-S0": (
        "lab log 21: the terrain recipe's first run (summaries and curves; "
        "policy and metrics dropped)"
    ),
    "terrain-unseen-S1": (
        "row 5b: make train CONFIG=terrain (std reset to 0.3); unseen terrain; eval/ "
        "remade with the team spawned clear of the hills (lab log 46; the policy from git "
        "history); ext-2300/: 760 more iterations at zScale 0.5 (lab log 27); policy and "
        "metrics dropped"
    ),
    "recipe-terrain-S0": (
        "row 5b: make train CONFIG=terrain (1600 iterations, stopped at 1432 by its 55 min), "
        "retrained with the team spawned clear of the hills (lab log 47; summaries and "
        "curves; policy and metrics not kept, for room)"
    ),
    "terrain-scan-S0": (
        "row 5b: the terrain recipe with a height scan (summaries and curves; "
        "policy and metrics not kept)"
    ),
    "terrain-gpu-H100": (
        "row 5b: make train CONFIG=gpu-terrain on one H100 (MJX's Warp implementation, "
        "68 M env steps; summaries, made with the team spawned into the hills, and "
        "curves; policy and metrics not kept, lab log 45)"
    ),
    "joystick-S0": (
        "row 6: make train CONFIG=joystick on the CPU, one policy for a joystick "
        "(summaries and curves; policy and metrics dropped)"
    ),
    "joystick-gpu-H100": (
        "row 6: make train CONFIG=gpu-joystick on one H100 (command frame, r_aa 0.05), "
        "then 883 iterations more; stage1/: the first run's config and turns (summaries, "
        "sweep tables and curves; its policy, joystick-gpu-H200's start, its metrics and "
        "its sweep figures left the tree)"
    ),
    "joystick-cf-S0": (
        "row 6: make train CONFIG=joystick with the third stage's command frame and rewards "
        "on the CPU, 1116 iterations (config and summaries; lab log 48)"
    ),
    "joystick-gpu-H200": (
        "row 6: from joystick-gpu-H100's policy on one H200, r_aa 0.15 and r_yr's delta 2 "
        "(1300 iterations, 133 M env steps; lab log 48)"
    ),
    "gpu-warp-H100": (
        "row 0b: make train CONFIG=gpu on one H100, MJX's Warp implementation "
        "(auto's choice there), 710 of 850 iterations in its 315 s"
    ),
    "gpu-straight-H100": (
        "row 0b: the same recipe on MJX's JAX implementation, 850 iterations "
        "(summaries and curves; policy dropped)"
    ),
    "robust-gpu-H200": (
        "row 7: make train CONFIG=gpu-robust, the straight robust variant trained on one "
        "H200 (MJX's Warp implementation), evaluated on MuJoCo C"
    ),
    "recipe-robust-S0": "row 7: make train CONFIG=robust, randomized worlds (beyond the paper)",
    "curve-robust-S0": (
        "row 7: make train CONFIG=curve-robust, the curve in randomized worlds (lab log 44)"
    ),
    "anyteam-S0": "row 8: make train CONFIG=anyteam, one policy for teams of 3-8 robots",
    "seeds-straight.png": "lab log 2b: learning curves of the three straight seeds",
    "headlines.toml": "make results: the evaluations it makes again and checks",
}


def _entry(path: Path) -> str:
    """The BACKS key a file under results/ belongs to: its run folder, or its
    top-level stem before the first dot or dash-suffix (``fig8-polished.csv``,
    ``fig8-polished-summary.json`` -> ``fig8-polished``)."""
    rel = path.relative_to(ROOT)
    if len(rel.parts) > 1:
        return rel.parts[0]
    name = rel.name
    for key in BACKS:
        if name == key or name.startswith(key + ".") or name.startswith(key + "-summary"):
            return key
    return name


def _ignored(root: Path) -> set[Path]:
    """Files under ``root`` that git ignores (an evaluation's trajectories, say):
    on disk here, in no clone, so in no manifest.  Empty where git is absent."""
    import subprocess

    try:
        r = subprocess.run(
            ["git", "ls-files", "--others", "--ignored", "--exclude-standard", "-z", "."],
            cwd=root, capture_output=True, check=True,
        )  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return set()
    return {(root / name).resolve() for name in r.stdout.decode().split("\0") if name}


def build(root: Path = ROOT) -> dict:
    """The manifest of ``root`` as it is: size, SHA-256 and what each file backs
    (files git ignores left out)."""
    files = {}
    ignored = _ignored(root)
    paths = (p for p in root.rglob("*") if p.is_file() and p.name != MANIFEST)
    for path in sorted(p for p in paths if p.resolve() not in ignored):
        data = path.read_bytes()
        key = _entry(path)
        files[str(path.relative_to(root))] = {
            "bytes": len(data),
            "sha256": hashlib.sha256(data).hexdigest(),
            "backs": BACKS.get(key),
        }
    return {"total_bytes": sum(f["bytes"] for f in files.values()), "files": files}


def problems(root: Path = ROOT) -> list[str]:
    """What is wrong with ``root`` against its manifest and the limits (empty: nothing)."""
    out = []
    recorded = json.loads((root / MANIFEST).read_text())["files"]
    now = build(root)["files"]
    for name in sorted(set(now) - set(recorded)):
        out.append(f"{name} is not in {MANIFEST} (python -m quadteam.manifest lists it)")
    for name in sorted(set(recorded) - set(now)):
        out.append(f"{name} is in {MANIFEST} but missing")
    for name in sorted(set(now) & set(recorded)):
        if now[name]["sha256"] != recorded[name]["sha256"]:
            out.append(f"{name} differs from its SHA-256 in {MANIFEST}")
        if now[name]["backs"] is None:
            out.append(f"{name} backs no row of RESULTS.md (quadteam.manifest.BACKS)")
        if name.endswith(".npz") and not name.endswith("/policy.npz"):
            out.append(f"{name} is a trajectory: never kept (make it again by evaluating)")
        if "/checkpoints/" in f"/{name}":
            out.append(f"{name} is a checkpoint: never kept")
    total = sum(f["bytes"] for f in now.values())
    if total > TOTAL_LIMIT:
        out.append(f"results/ holds {total / 2**20:.1f} MB, over {TOTAL_LIMIT / 2**20:.0f} MB")
    runs: dict[str, int] = {}
    for name, f in now.items():
        if "/" in name:
            runs[name.split("/")[0]] = runs.get(name.split("/")[0], 0) + f["bytes"]
    for run, size in sorted(runs.items()):
        if size > RUN_LIMIT:
            limit = RUN_LIMIT / 2**20
            out.append(f"results/{run} holds {size / 2**20:.1f} MB, over {limit:.0f} MB")
    return out


def main() -> None:
    manifest = build()
    atomic_write_text(ROOT / MANIFEST, json.dumps(manifest, indent=1) + "\n")
    print(f"wrote {ROOT / MANIFEST}: {len(manifest['files'])} files, "
          f"{manifest['total_bytes'] / 2**20:.1f} MB")  # fmt: skip
    for p in problems():
        print(f"problem: {p}", file=sys.stderr)


if __name__ == "__main__":
    main()
