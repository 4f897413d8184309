"""The run directory: its files, and the code that reads and writes them.

A run directory holds::

    config.json        the scenario and trainer configs (enough to rebuild the run)
    metrics.jsonl      one JSON object per logged iteration (a finished run kept in
                       the repository may hold it gzipped, metrics.jsonl.gz: read
                       alike, and unpacked again if the run is resumed)
    tb/                the same metrics for TensorBoard
    checkpoints/       orbax checkpoints of the whole training state
    policy.npz         the final policy trees and observation statistics
    init_from.json     a fine-tuned run only: the policy.npz it started from (path,
                       SHA-256, that run's env steps, the std reset if any)
    .lock              flock'd by the training that owns the directory

This layer knows the files and nothing of training: evaluation, comparison,
export and the plots read runs through it without loading the training loop
or orbax (:mod:`quadteam.ppo.runner` is the loop, its checkpoints and resume
rules).  JAX is loaded only to fit a policy file onto a network's trees
(:func:`load_policy`); the configs' classes only where a config is read or
written.

A run committed under the repository's ``results/`` (listed in
``results/MANIFEST.json``) is read like any other, but what an evaluation,
sweep, comparison or export makes of it goes under ``runs/results/<its
path>/`` unless the command names another place (:func:`output_root`): the
tracked summaries change only when asked.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import gzip
import io
import json
import math
import os
import sys
import time
import zipfile
import zlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from quadteam.fileio import atomic_write_text, remove_stray_temporaries

if TYPE_CHECKING:  # annotations only: reading a run's files loads no trainer
    from quadteam.config import ScenarioConfig
    from quadteam.train_config import TrainConfig

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.jsonl"
METRICS_ARCHIVE = METRICS_FILE + ".gz"
POLICY_FILE = "policy.npz"
LOCK_FILE = ".lock"
CHECKPOINT_DIR = "checkpoints"
INIT_FILE = "init_from.json"
_STATS_KEYS = ("normalizer/mean", "normalizer/var", "normalizer/count")
_REPO = Path(__file__).resolve().parents[1]
COMMITTED_DIR = _REPO / "results"  # the runs kept in the repository (its MANIFEST.json)
SCRATCH_DIR = _REPO / "runs" / "results"  # what commands make of them (git-ignored)


class MetricsUnreadable(ValueError):
    """A run's metrics file is damaged, or two copies of it disagree."""


class RunDirInUse(RuntimeError):
    """Another process is training into the same run directory."""


class RunStorageError(OSError):
    """A run directory that cannot be written (read-only, full, gone)."""


def python_command() -> str:
    """How to call this Python again in a printed hint: ``.venv/bin/python`` when
    running from the project's virtual environment, else ``python``."""
    exe = Path(sys.executable)
    try:
        rel = exe.relative_to(Path.cwd())
    except ValueError:
        return "python"
    return str(rel) if rel.parts and rel.parts[0] == ".venv" else "python"


def claim(run_dir: Path):
    """Claims ``run_dir`` for this process; returns the open lock file (close it to release).

    ``flock`` rather than a marker file: the kernel drops the lock when the
    process dies however it dies, so a crashed or killed run never leaves the
    directory stuck, and a second writer is refused at once.
    """
    run_dir = Path(run_dir)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        f = (run_dir / LOCK_FILE).open("a+")
    except OSError as e:
        raise RunStorageError(
            f"cannot write in {run_dir}: {e.strerror or e} (a run directory must be writable; "
            "choose another --run-dir, or copy the run somewhere writable)"
        ) from None
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.seek(0)
        holder = f.read().strip()
        f.close()
        raise RunDirInUse(
            f"{run_dir} is in use by another training"
            f"{f' (pid {holder})' if holder else ''}; wait for it or choose another --run-dir"
        ) from None
    try:
        f.truncate(0)
        f.write(f"{os.getpid()}\n")
        f.flush()
    except OSError as e:  # a full disk where the lock file itself could still be opened
        with contextlib.suppress(OSError):  # closing flushes again, and fails again
            f.close()
        raise RunStorageError(f"cannot write in {run_dir}: {e.strerror or e}") from None
    # Owned now: what a writer killed mid-write left behind can go (its target is intact).
    for sub in (run_dir, run_dir / "eval"):
        if sub.is_dir():
            remove_stray_temporaries(sub)
    return f


def metrics_path(run_dir: Path) -> Path | None:
    """The run's metrics file: ``metrics.jsonl``, its gzipped ``metrics.jsonl.gz``, or None."""
    plain, packed = Path(run_dir) / METRICS_FILE, Path(run_dir) / METRICS_ARCHIVE
    if plain.exists() and packed.exists():
        raise MetricsUnreadable(
            f"{run_dir} holds both {METRICS_FILE} and {METRICS_ARCHIVE}: keep one"
        )
    return plain if plain.exists() else packed if packed.exists() else None


def _read_rows(path: Path) -> list[dict[str, Any]]:
    """One metrics file's rows, skipping a torn last line (a run killed mid-write)."""
    packed = path.suffix == ".gz"
    try:
        text = gzip.decompress(path.read_bytes()).decode() if packed else path.read_text()
    except (OSError, EOFError, zlib.error, UnicodeDecodeError) as e:  # BadGzipFile: an OSError
        what = "gzipped JSON lines" if packed else "text"
        raise MetricsUnreadable(f"{path}: not readable as {what} ({e})") from None
    lines = [x for x in text.splitlines() if x.strip()]
    rows = []
    for i, line in enumerate(lines):
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            if i == len(lines) - 1:
                break  # only the last line can be half-written; anything else is damage
            raise MetricsUnreadable(f"{path}: line {i + 1} is not JSON") from None
    return rows


def read_metrics(run_dir: Path) -> list[dict[str, Any]]:
    """The rows of ``metrics.jsonl`` (or ``.gz``), skipping a torn last line (killed mid-write)."""
    path = metrics_path(run_dir)
    return [] if path is None else _read_rows(path)


def resume_metrics(run_dir: Path) -> list[dict[str, Any]]:
    """The rows a resumed run continues, checked before anything is written.

    Like :func:`read_metrics`, but both files may be there when an earlier
    resume was killed while unpacking the archive: then ``metrics.jsonl``
    must hold a prefix of the archive's rows, and the archive's are used.
    """
    plain, packed = Path(run_dir) / METRICS_FILE, Path(run_dir) / METRICS_ARCHIVE
    if not (plain.exists() and packed.exists()):
        return read_metrics(run_dir)
    rows, partial = _read_rows(packed), _read_rows(plain)
    if rows[: len(partial)] != partial:
        raise MetricsUnreadable(
            f"{run_dir} holds both {METRICS_FILE} and {METRICS_ARCHIVE} and they differ: "
            "keep the one the run should continue"
        )
    return rows


_FLOAT32_MAX = float(np.finfo(np.float32).max)


def metrics_line(row: dict[str, Any]) -> str:
    """One JSONL line of ``row``, each float that is a float32 written as
    float32's shortest decimal (``14.615385``, not ``14.615385055541992``).

    Nearly every metric comes off the device as float32, and float64's
    17-digit repr of it spends half of a gzipped metrics file on digits
    that carry nothing; read back and cast to float32, every value is the
    one written.  A float that is no float32 (a wall clock) keeps its repr.
    """
    return json.dumps(_shortest(row)) + "\n"


def _shortest(value):
    if isinstance(value, float):
        if not abs(value) <= _FLOAT32_MAX:  # inf, nan, or beyond float32
            return value
        single = np.float32(value)
        return float(str(single)) if float(single) == value else value
    if isinstance(value, dict):
        return {k: _shortest(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_shortest(v) for v in value]
    return value


def truncate_metrics(run_dir: Path, iteration: int) -> None:
    """Keeps the rows of iterations <= ``iteration`` (and drops a torn last line).

    A run killed after logging but before its next checkpoint would otherwise
    log those iterations twice when resumed from that checkpoint.  A gzipped
    file is unpacked (written whole, then the archive removed): the resumed
    run appends to ``metrics.jsonl``.
    """
    run_dir = Path(run_dir)
    if not ((run_dir / METRICS_FILE).exists() or (run_dir / METRICS_ARCHIVE).exists()):
        return
    rows = [r for r in resume_metrics(run_dir) if r.get("iteration", 0) <= iteration]
    atomic_write_text(run_dir / METRICS_FILE, "".join(metrics_line(r) for r in rows))
    (run_dir / METRICS_ARCHIVE).unlink(missing_ok=True)


def committed_path(run_dir: Path) -> Path | None:
    """``run_dir``'s path under the repository's ``results/`` where it is a
    committed run (``results/MANIFEST.json`` beside it), else None."""
    if not (COMMITTED_DIR / "MANIFEST.json").is_file():
        return None
    try:
        rel = Path(run_dir).resolve().relative_to(COMMITTED_DIR.resolve())
    except ValueError:
        return None
    return rel if rel.parts else None


def output_root(run_dir: Path) -> Path:
    """Where an evaluation (``eval/``), sweep (``sweep/``) or export (``onnx/``)
    of ``run_dir`` writes unless told: the run itself, or for a committed run
    ``runs/results/<its path>`` (git-ignored), so its tracked files stay as
    committed."""
    rel = committed_path(run_dir)
    return Path(run_dir) if rel is None else SCRATCH_DIR / rel


def shown(path: Path) -> str:
    """``path`` relative to the working directory where it lies under it."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def check_run(run_dir: Path) -> None:
    """``run_dir`` a run with its policy, or one line on why not (before any
    environment is built, program compiled or folder made)."""
    load_config(run_dir)
    check_policy(run_dir)


def say_output(run_dir: Path, given: Path | None, sub: str, beside: str | None) -> None:
    """A CLI's start on a run it evaluates or exports: :func:`check_run`, then
    one line where a committed run's output goes elsewhere by default (``sub``
    under :func:`output_root`; ``beside``: the ``--out``, relative to the run,
    that writes into the run itself, None where no flag does)."""
    check_run(run_dir)
    if given is not None or committed_path(run_dir) is None:
        return
    line = f"note: {shown(run_dir)} is committed: writing to {shown(output_root(run_dir) / sub)}"
    if beside is not None:
        line += f" (--out {shown(Path(run_dir) / beside)} writes beside it)"
    print(line, flush=True)


def check_policy(run_dir: Path) -> Path:
    """``run_dir``'s policy file, or one line on why there is none (before any
    environment is built or program compiled)."""
    path = Path(run_dir)
    path = path if path.is_file() else path / POLICY_FILE
    if path.exists():
        return path
    if committed_path(path.parent) is not None:
        raise FileNotFoundError(
            f"{path} is missing: this committed run keeps its summaries only "
            "(results/MANIFEST.json lists what each run keeps)"
        )
    raise FileNotFoundError(f"{path} is missing: train the run to its end first")


def save_config(run_dir: Path, scenario, cfg, run_info: dict | None = None) -> None:
    """Writes config.json: the scenario, the trainer's config and the ``run``
    table (what the command line asked of the run beyond training, such as its
    end-of-run evaluation; kept from the file already there, updated by
    ``run_info``), so that a resume does what the first command would have."""
    tree = {"scenario": dataclasses.asdict(scenario), "train": dataclasses.asdict(cfg)}
    run = {**load_run_info(run_dir), **(run_info or {})}
    if run:
        tree["run"] = run
    atomic_write_text(run_dir / CONFIG_FILE, json.dumps(tree, indent=2) + "\n")


def load_run_info(run_dir: Path) -> dict:
    """config.json's ``run`` table ({} where there is none or no readable file)."""
    try:
        run = json.loads((Path(run_dir) / CONFIG_FILE).read_text()).get("run", {})
    except (OSError, ValueError, AttributeError):
        return {}
    return run if isinstance(run, dict) else {}


def load_config(run_dir: Path) -> tuple[ScenarioConfig, TrainConfig]:
    """The run's scenario and trainer configs, or one line naming config.json and
    what is wrong with it (missing, not JSON, a table or field that does not fit)."""
    from quadteam.config import ScenarioConfig, from_dict
    from quadteam.train_config import TrainConfig

    path = Path(run_dir) / CONFIG_FILE
    if not path.exists():
        if not Path(run_dir).exists():
            raise FileNotFoundError(f"{run_dir} is not a run directory: it does not exist")
        raise FileNotFoundError(f"{run_dir} is not a run directory: {CONFIG_FILE} is missing")
    try:
        tree = json.loads(path.read_text())
        if not isinstance(tree, dict) or {"scenario", "train"} - set(tree):
            raise ValueError("it needs a 'scenario' and a 'train' table")
        _upgrade(tree)
        return from_dict(ScenarioConfig, tree["scenario"]), from_dict(TrainConfig, tree["train"])
    except (ValueError, TypeError) as e:  # json.JSONDecodeError is a ValueError
        raise ValueError(f"{path} is not a usable run config: {e}") from None


def _upgrade(tree: dict) -> None:
    """Reads a config.json written before a field was renamed, in place.

    ``train.policy`` became ``train.layout`` (it names a network layout).

    ``scene.vertex_radius`` (vertices on a circle at 45 deg + k 90 deg, four
    robots only) became ``scene.vertex_inset`` (vertices on a rectangle inset
    from the payload's edges): the same layout for four robots on a square
    payload, which is what every such run had.
    """
    train = tree["train"]
    if isinstance(train, dict) and "policy" in train and "layout" not in train:
        train["layout"] = train.pop("policy")  # TrainConfig.policy was renamed layout
    scene = tree["scenario"].get("scene", {})
    if isinstance(scene, dict) and "vertex_radius" in scene:
        radius = scene.pop("vertex_radius")
        size = scene.get("payload_size", [4.0, 4.0, 0.2])
        if scene.get("num_agents", 4) != 4 or size[0] != size[1]:
            raise ValueError(
                "scene.vertex_radius is from an older layout that only four robots on a "
                "square payload can be read from"
            )
        scene["vertex_inset"] = size[0] / 2 - radius / math.sqrt(2.0)


class MetricWriter:
    """JSONL and TensorBoard, the same numbers in both."""

    def __init__(self, run_dir: Path, purge_step: int | None = None):
        """``purge_step``: on resume, the first iteration logged again.  JSONL is
        truncated to the checkpoint (:func:`truncate_metrics`); TensorBoard's
        files cannot be, so the writer marks the steps from there on as purged
        and TensorBoard drops the old run's events at those steps."""
        self._jsonl = (run_dir / METRICS_FILE).open("a")
        try:
            self._tb = _EventFile(run_dir / "tb", purge_step)
        except ImportError:  # TensorBoard logging is optional
            self._tb = None
        except OSError:
            self._jsonl.close()
            raise

    def write(self, step: int, metrics: dict[str, Any]) -> None:
        self._jsonl.write(metrics_line(metrics))
        self._jsonl.flush()
        if self._tb is not None:
            self._tb.write(step, metrics)

    def close(self) -> None:
        try:
            self._jsonl.close()
        finally:
            if self._tb is not None:
                self._tb.close()


class _EventFile:
    """TensorBoard's event file (tensorboardX's format and summaries), written
    and flushed by the caller's thread, so a write that fails (a full disk)
    raises where the run's other writes are checked.  tensorboardX's
    ``SummaryWriter`` writes from a thread of its own: that thread died on a
    full disk, its queue of ten events filled, and the training then waited
    forever in the next ``add_scalar``."""

    def __init__(self, logdir: Path, purge_step: int | None):
        from tensorboardX.event_file_writer import EventsWriter
        from tensorboardX.proto.event_pb2 import Event, SessionLog

        self._event_type = Event
        logdir.mkdir(parents=True, exist_ok=True)
        self._file = EventsWriter(str(logdir / "events"))
        if purge_step is not None:  # as SummaryWriter(purge_step=...) marks it
            now, start = time.time(), SessionLog(status=SessionLog.START)
            self._file.write_event(Event(step=purge_step, wall_time=now,
                                         file_version="brain.Event:2"))  # fmt: skip
            self._file.write_event(Event(step=purge_step, wall_time=now, session_log=start))
        self._file.flush()

    def write(self, step: int, metrics: dict[str, Any]) -> None:
        from tensorboardX import summary

        for k, v in metrics.items():
            if isinstance(v, int | float) and k != "iteration":
                got = summary.scalar(k, v)
            elif isinstance(v, list) and k.endswith("_hist"):
                levels = np.repeat(np.arange(len(v)), np.int64(v))  # one bin per level
                got = summary.histogram(k, levels, np.arange(len(v) + 1) - 0.5)
            else:
                continue
            self._file.write_event(self._event_type(summary=got, step=step, wall_time=time.time()))
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def load_policy(run_dir: Path, template_params: dict) -> tuple[dict, Any]:
    """Reads :func:`export_policy`'s file back onto ``template_params``'s structure.

    ``run_dir``: a run directory (its policy.npz) or the file itself.
    """
    path = check_policy(run_dir)
    return fit_policy(read_policy_arrays(path), template_params, path)


def read_policy_arrays(path: Path, data: bytes | None = None, what: str = "") -> dict:
    """The arrays of a policy file, or a ValueError naming the file and what is
    wrong with it (empty, truncated, not an ``.npz``, pickled objects, not this
    project's).  ``data``: its bytes, where already read (and hashed)."""
    path = Path(path)
    data = path.read_bytes() if data is None else data
    if not data:
        raise ValueError(f"{what}{path}: not a readable policy file (it is empty)")
    try:
        loaded = np.load(io.BytesIO(data), allow_pickle=False)
        if not isinstance(loaded, np.lib.npyio.NpzFile):  # an .npy: one bare array
            raise ValueError("one bare array, not an .npz of named ones")
        with loaded as f:
            arrays = {k: np.asarray(f[k]) for k in f.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as e:
        why = str(e).splitlines()[0] if str(e) else type(e).__name__
        if "pickled" in why:  # numpy's guess for bytes it cannot place
            why = "neither an .npz nor an .npy file: damaged, or something else"
        raise ValueError(f"{what}{path}: not a readable policy file ({why})") from None
    missing = [k for k in _STATS_KEYS if k not in arrays]
    if missing or not any(k.startswith("policy/") for k in arrays):
        raise ValueError(
            f"{what}{path}: not a policy file of this project (no "
            f"{', '.join(missing) or 'policy/ arrays'})"
        )
    return arrays


def fit_policy(arrays: dict, template_params: dict, path: Path) -> tuple[dict, Any]:
    """The policy trees of ``arrays`` on ``template_params``'s structure, and the stats."""
    import jax

    from quadteam.normalizer import RunningStats

    leaves = []
    for p, leaf in jax.tree_util.tree_leaves_with_path(template_params["policy"]):
        key = "policy/" + jax.tree_util.keystr(p)
        if key not in arrays or arrays[key].shape != leaf.shape:
            raise ValueError(f"{path} does not fit this network: {key}")
        leaves.append(arrays[key])
    policy = jax.tree_util.tree_unflatten(jax.tree.structure(template_params["policy"]), leaves)
    if any(k not in arrays for k in _STATS_KEYS):
        raise ValueError(f"{path} holds no observation statistics ({', '.join(_STATS_KEYS)})")
    stats = RunningStats(
        arrays["normalizer/count"], arrays["normalizer/mean"], arrays["normalizer/var"]
    )
    return {**template_params, "policy": policy}, stats
