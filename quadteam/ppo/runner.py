"""The host side of training: run directory, progress, logs, checkpoints, resume.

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

One training at a time owns a directory (:func:`claim`); a fresh run refuses
one that already holds metrics or checkpoints; SIGINT and SIGTERM stop a run
at the end of its iteration with a checkpoint (:class:`TrainingInterrupted`).
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import errno
import fcntl
import gzip
import hashlib
import io
import json
import math
import os
import re
import signal
import sys
import threading
import time
import weakref
import zipfile
import zlib
from pathlib import Path
from typing import Any

import jax
import numpy as np
from tqdm.auto import tqdm

from quadteam.config import ScenarioConfig, from_dict
from quadteam.env import TeamEnv
from quadteam.fileio import atomic_savez_compressed, atomic_write_text, remove_stray_temporaries
from quadteam.ppo import checkpoint
from quadteam.ppo.train import TrainConfig, TrainState, iteration_key, make_train

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.jsonl"
METRICS_ARCHIVE = METRICS_FILE + ".gz"
POLICY_FILE = "policy.npz"
LOCK_FILE = ".lock"
CHECKPOINT_DIR = "checkpoints"
INIT_FILE = "init_from.json"
_STATS_KEYS = ("normalizer/mean", "normalizer/var", "normalizer/count")


class TrainingDiverged(RuntimeError):
    """The loss became non-finite."""


class MetricsUnreadable(ValueError):
    """A run's metrics file is damaged, or two copies of it disagree."""


class RunDirInUse(RuntimeError):
    """Another process is training into the same run directory."""


class WarmStartMismatch(ValueError):
    """The policy to start from does not fit this run's networks."""


class RunStorageError(OSError):
    """A run directory that cannot be written (read-only, full, gone)."""


class NothingToResume(checkpoint.CheckpointError):
    """A resume that would train nothing, or has no checkpoint to start from."""


class RunFinished(Exception):
    """A resume of a run that already has all its iterations (not an error)."""


# Settings of the run a policy came from that must equal the new run's: the
# policy's inputs and outputs mean something else otherwise (shapes alone do
# not show it).
_SAME_MEANING = {
    "train.normalize_observations": ("train", "normalize_observations"),
    "action_scale": ("scenario", "action_scale"),
    "scene.num_agents": ("scenario", "scene", "num_agents"),
}


@dataclasses.dataclass(frozen=True)
class WarmStart:
    """Start a new run from another run (fine-tuning): the whole actor-critic.

    The policy trees and observation statistics come from ``path``'s
    ``policy.npz``.  Where the source run's checkpoint of that iteration is
    beside it (``checkpoints/<iteration>``, intact), the value network and
    Adam's moments and step count come from it too, as rsl_rl's ``load``
    restores the whole actor-critic: a fresh critic steering a trained policy
    raised a terrain team's falls from 6 / 64 to 40-43 / 64 (docs/lab-log.md,
    section 2h).  The learning rate starts at the new run's
    ``TrainConfig.learning_rate`` (the source's last rate is recorded).
    Without such a checkpoint (a bare file, a committed run) the critic and
    optimizer start fresh, and :meth:`describe` says so.  The RNG and the
    environments always start fresh.  The statistics keep their count, so
    they move as slowly as they did at the end of the source run.
    ``reset_std`` sets every action std of the loaded policy (exploration for
    the new task); None keeps the learned one.  Built by :meth:`of`, which
    reads and checks the files once (what is applied is what was hashed).
    """

    path: Path  # the policy.npz file
    arrays: dict[str, np.ndarray]
    sha256: str
    source: dict[str, Any]  # what init_from.json records about the source run
    source_config: dict | None  # the source run's config.json, when beside the file
    reset_std: float | None = None
    critic: dict | None = None  # from the source's checkpoint: value params, opt_state
    critic_from: str | None = None  # that checkpoint, or why there is none

    @classmethod
    def of(cls, source: str | os.PathLike, reset_std: float | None = None) -> WarmStart:
        """``source``: a run directory (its policy.npz) or a policy .npz file."""
        path = Path(source)
        if path.is_dir():
            path = path / POLICY_FILE
        if not path.is_file():
            raise FileNotFoundError(
                f"--init-from {source}: {path} is missing (a run directory with a "
                f"{POLICY_FILE}, or such a file)"
            )
        if reset_std is not None and not (math.isfinite(reset_std) and reset_std > 0):
            raise ValueError(f"--init-std {reset_std!r} must be a finite number > 0")
        data = path.read_bytes()
        arrays = read_policy_arrays(path, data, "--init-from ")
        source_config = None
        config_path = path.parent / CONFIG_FILE
        if config_path.is_file():
            try:
                source_config = json.loads(config_path.read_text())
            except ValueError:
                source_config = None
        iteration = int(arrays["iteration"]) if "iteration" in arrays else None
        info: dict[str, Any] = {"source_iteration": iteration, "source_env_steps": None}
        try:
            rows = read_metrics(path.parent)
        except (OSError, ValueError):
            rows = []
        if iteration is not None:
            info["source_env_steps"] = next(
                (r.get("env_steps") for r in rows if r.get("iteration") == iteration), None
            )
        elif rows:  # a file older than its iteration record: the run's last row
            info["source_env_steps"] = rows[-1].get("env_steps")
            info["source_env_steps_from"] = "the last metrics row"
        critic, critic_from = _read_critic(path.parent, iteration)
        info["critic"] = critic_from
        return cls(path.resolve(), arrays, hashlib.sha256(data).hexdigest(), info,
                   source_config, reset_std, critic, critic_from)  # fmt: skip

    def describe(self) -> str:
        """One line: what the new run starts from."""
        if self.critic is None:
            return (f"policy and observation statistics from {self.path}; the critic and "
                    f"optimizer start fresh ({self.critic_from}: --value_warmup_iterations "
                    "fits the new critic first)")  # fmt: skip
        return (f"policy, observation statistics, critic and Adam's moments from "
                f"{self.critic_from}")  # fmt: skip

    def check(self, env: TeamEnv, cfg: TrainConfig, trainer) -> None:
        """Refuses a policy that does not fit ``trainer``'s networks, or whose run's
        observations or actions meant something else (nothing is computed)."""
        template = jax.eval_shape(trainer.nets.init, jax.random.PRNGKey(0))
        self._fit(template)
        if self.critic is not None:
            _fit_raw(self.critic["params"]["value"], template["value"], "value")
            _fit_raw(self.critic["opt_state"], jax.eval_shape(trainer.init_opt, template),
                     "opt_state")  # fmt: skip
        want = (env.num_agents, env.observation_size)
        if self.arrays["normalizer/mean"].shape != want:
            raise WarmStartMismatch(
                f"--init-from {self.path}: its observation statistics have shape "
                f"{self.arrays['normalizer/mean'].shape}, this run's {want}"
            )
        if not isinstance(self.source_config, dict):
            return  # a bare file: only the shapes can be checked
        new = {"train": dataclasses.asdict(cfg), "scenario": dataclasses.asdict(env.config)}
        for name, keys in _SAME_MEANING.items():
            old, now = self.source_config, new
            for k in keys:
                old = old.get(k) if isinstance(old, dict) else None
                now = now.get(k) if isinstance(now, dict) else None
            if old is not None and old != now:
                raise WarmStartMismatch(
                    f"--init-from {self.path}: its run has {name}={old!r}, this one {now!r}; "
                    "the policy would read or act on another scale"
                )

    def apply(self, state: TrainState) -> TrainState:
        """``state`` (fresh from ``Trainer.init``) with the loaded policy and statistics;
        :meth:`check` has refused what does not fit."""
        params, stats = self._fit(state.params)
        stats = jax.tree.map(lambda new, old: np.asarray(new, old.dtype), stats, state.normalizer)
        policy = params["policy"]
        if self.reset_std is not None:
            log_std = policy["log_std"]
            policy = {**policy, "log_std": np.full(log_std.shape, math.log(self.reset_std),
                                                  log_std.dtype)}  # fmt: skip
        params = {**params, "policy": policy}
        opt_state = state.opt_state
        if self.critic is not None:
            params["value"] = _fit_raw(self.critic["params"]["value"], state.params["value"],
                                       "value")  # fmt: skip
            opt_state = _fit_raw(self.critic["opt_state"], state.opt_state, "opt_state")
            # The rate is the new run's own (TrainConfig.learning_rate).
            rate = state.opt_state.hyperparams["learning_rate"]
            opt_state = opt_state._replace(
                hyperparams={**opt_state.hyperparams, "learning_rate": rate}
            )
        params = jax.tree.map(lambda new, old: np.asarray(new, old.dtype), params, state.params)
        return state.replace(params=params, normalizer=stats, opt_state=opt_state)

    def _fit(self, template):
        try:
            return _fit_policy(self.arrays, template, self.path)
        except ValueError as e:
            raise WarmStartMismatch(
                f"--init-from {e} (the run it came from had other network widths, layout, "
                "team size or observations)"
            ) from None

    def record(self, run_dir: Path) -> None:
        # Relative to the working directory where it lies under it (a record that
        # still reads right in a clone of the repository), else absolute.
        try:
            shown = str(self.path.relative_to(Path.cwd().resolve()))
        except ValueError:
            shown = str(self.path)
        info = {
            "policy": shown,
            "sha256": self.sha256,
            **self.source,
            "reset_std": self.reset_std,
            "std": "reset to reset_std" if self.reset_std else "the loaded policy's",
        }
        atomic_write_text(run_dir / INIT_FILE, json.dumps(info, indent=2) + "\n")


def _read_critic(run_dir: Path, iteration: int | None) -> tuple[dict | None, str]:
    """The value params and optimizer state of ``run_dir``'s checkpoint ``iteration``
    (raw nested dicts), and where they came from; or None and why not."""
    if iteration is None:
        return None, "the policy file names no iteration"
    step_dir = run_dir / CHECKPOINT_DIR / str(iteration)
    if not step_dir.is_dir():
        return None, f"no checkpoint {iteration} beside it"
    damage = checkpoint.verify(step_dir)
    if damage is not None:
        return None, f"checkpoint {step_dir} is damaged ({damage})"
    try:
        tree = checkpoint.read_raw(step_dir)
        critic = {"params": {"value": tree["params"]["value"]}, "opt_state": tree["opt_state"]}
    except Exception as e:  # noqa: BLE001 - any unreadable checkpoint means the same here
        return None, f"checkpoint {step_dir} is unreadable ({type(e).__name__})"
    return jax.tree.map(np.asarray, critic), str(step_dir)


def _fit_raw(raw: Any, template: Any, what: str) -> Any:
    """``raw`` (a checkpoint's nested dicts and lists) on ``template``'s structure,
    leaf by leaf by key path; a WarmStartMismatch naming the first leaf that
    is missing or of another shape."""
    leaves = []
    for path, leaf in jax.tree_util.tree_leaves_with_path(template):
        node = raw
        for k in path:
            name = getattr(k, "key", getattr(k, "name", getattr(k, "idx", None)))
            try:
                node = node[name] if not isinstance(node, list | tuple) else node[int(name)]
            except (KeyError, IndexError, TypeError, ValueError):
                node = None
                break
        shown = what + jax.tree_util.keystr(path)
        if node is None or np.shape(node) != tuple(leaf.shape):
            raise WarmStartMismatch(
                f"--init-from: the source checkpoint's {shown} does not fit this run "
                f"({'missing' if node is None else np.shape(node)} against {tuple(leaf.shape)})"
            )
        leaves.append(np.asarray(node, leaf.dtype))
    return jax.tree_util.tree_unflatten(jax.tree.structure(template), leaves)


class TrainingInterrupted(RuntimeError):
    """SIGINT or SIGTERM stopped the run after a checkpointed iteration."""

    def __init__(
        self, signum: int, run_dir: Path, step: int | None, last: dict[str, Any],
        abandoned: bool = False,
    ):  # fmt: skip
        self.signum, self.run_dir, self.step, self.last = signum, run_dir, step, last
        self.abandoned = abandoned
        name = signal.Signals(signum).name
        resume = f"resume with: {python_command()} -m train.train --resume {run_dir}"
        if not abandoned:
            message = (f"{name}: stopped after iteration {step}, checkpoint {step} in "
                       f"{run_dir / CHECKPOINT_DIR}; {resume}")  # fmt: skip
        elif step is None:
            message = f"{name} thrice: stopped before the first checkpoint; nothing to resume"
        else:
            message = (f"{name} thrice: stopped at once; the latest checkpoint is {step} "
                       f"in {run_dir / CHECKPOINT_DIR}; {resume}")  # fmt: skip
        super().__init__(message)

    @property
    def exit_code(self) -> int:
        """The shell's convention for a death by this signal (130 for SIGINT, 143 for SIGTERM)."""
        return 128 + self.signum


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
    atomic_write_text(run_dir / METRICS_FILE, "".join(json.dumps(r) + "\n" for r in rows))
    (run_dir / METRICS_ARCHIVE).unlink(missing_ok=True)


def latest_intact_checkpoint(run_dir: Path) -> int | None:
    """The step of ``run_dir``'s newest complete, intact checkpoint, or None.

    A save killed midway leaves only a temporary directory; a damaged one is
    passed over (not moved).  Checked newest first, so a resume hashes one
    checkpoint, not all of them.
    """
    d = Path(run_dir) / CHECKPOINT_DIR
    if not d.is_dir():
        return None
    steps = sorted((int(p.name) for p in d.iterdir() if p.is_dir() and p.name.isdigit()),
                   reverse=True)  # fmt: skip
    return next((s for s in steps if checkpoint.verify(d / str(s)) is None), None)


def check_resume(run_dir: Path, cfg: TrainConfig, check_lock: bool = True) -> int:
    """The iteration a resume of ``run_dir`` to ``cfg.num_iterations`` starts from.

    Checked before anything is built or written: damaged metrics
    (:class:`MetricsUnreadable`), no complete checkpoint, or nothing left to
    train (:class:`NothingToResume`); a run that already has every iteration
    raises :class:`RunFinished`.
    """
    run_dir = Path(run_dir)
    # Another training in it: say that, not what it lacks (``check_lock=False``
    # for the caller that holds the lock itself).
    if check_lock and (run_dir / LOCK_FILE).exists():
        claim(run_dir).close()
    resume_metrics(run_dir)
    done = latest_intact_checkpoint(run_dir)
    if done is None:
        hint = (f"; to train on from its policy, start a new run with --init-from {run_dir}"
                if (run_dir / POLICY_FILE).exists() else "")  # fmt: skip
        raise NothingToResume(
            f"no complete checkpoint in {run_dir / CHECKPOINT_DIR} to resume from{hint}"
        )
    if cfg.num_iterations < done:
        raise NothingToResume(
            f"{run_dir} has done {done} iterations: --num_iterations {cfg.num_iterations} "
            "would train none (give more than that to train on)"
        )
    if cfg.num_iterations == done:
        raise RunFinished(
            f"{run_dir} is finished: {done} of {done} iterations; nothing to train "
            "(--num_iterations N with N larger trains on)"
        )
    return done


def _holds_a_run(run_dir: Path) -> str | None:
    """What in ``run_dir`` a fresh run would clobber, or None."""
    for name in (METRICS_FILE, METRICS_ARCHIVE):
        if (run_dir / name).exists():
            return name
    ckpt = run_dir / CHECKPOINT_DIR
    if ckpt.is_dir() and any(ckpt.iterdir()):
        return f"{CHECKPOINT_DIR}/"
    return None


class _StopOnSignal:
    """SIGINT and SIGTERM ask the loop to stop at the end of its iteration.

    The stop writes a checkpoint; a second signal while it winds down is told
    so and waits for it (a Ctrl-C pressed twice in impatience lost the run's
    last checkpoint before); a third restores the previous handlers and
    re-delivers itself, so a stuck run can still be killed.  The handlers are
    restored on exit.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}
        self._count = 0

    def _handle(self, signum, frame):
        self._count += 1
        name = signal.Signals(signum).name
        if self._count == 2:
            print(f"\n{name}: already stopping; the checkpoint is written at the end of this "
                  "iteration (once more to stop at once, without it)", flush=True)  # fmt: skip
            return
        if self._count > 2:
            self._restore()
            signal.raise_signal(signum)
            return
        self.signum = signum
        print(f"\n{name}: stopping after this iteration (with a checkpoint)", flush=True)

    def _restore(self):
        for s, h in self._previous.items():
            signal.signal(s, h)
        self._previous = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():  # signals need it
            for s in self.SIGNALS:
                self._previous[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc):
        self._restore()
        return False


def save_config(
    run_dir: Path, scenario: ScenarioConfig, cfg: TrainConfig, run_info: dict | None = None
) -> None:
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
    path = Path(run_dir) / CONFIG_FILE
    if not path.exists():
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
            from tensorboardX import SummaryWriter

            self._tb = SummaryWriter(str(run_dir / "tb"), purge_step=purge_step)
        except ImportError:  # TensorBoard logging is optional
            self._tb = None

    def write(self, step: int, metrics: dict[str, Any]) -> None:
        self._jsonl.write(json.dumps(metrics) + "\n")
        self._jsonl.flush()
        if self._tb is not None:
            for k, v in metrics.items():
                if isinstance(v, int | float) and k != "iteration":
                    self._tb.add_scalar(k, v, step)
                elif isinstance(v, list) and k.endswith("_hist"):
                    self._tb.add_histogram(k, np.repeat(np.arange(len(v)), np.int64(v)), step)

    def close(self) -> None:
        self._jsonl.close()
        if self._tb is not None:
            self._tb.close()


def _host(metrics: dict) -> dict[str, Any]:
    out = {}
    for k, v in jax.device_get(metrics).items():
        v = np.asarray(v)
        out[k] = v.tolist() if v.ndim else float(v)
    return out


def progress_fields(host: dict[str, Any]) -> dict[str, str]:
    """The progress bar's numbers from one logged iteration: speed of training,
    the share of this iteration's finished episodes that ended early (a fall,
    a dropped or tilted payload), the payload's forward speed, the episode
    return (``-`` until an episode has ended), the terrain level."""
    ended = host.get("episode/count", 0.0)
    # Every ended episode but a truncated one ended early (one step may raise
    # several events, so they are not summed).
    early = ended - host.get("event/truncation", 0.0)
    out = {
        "steps/s": f"{host.get('perf/steps_per_s', 0.0):.0f}",
        "fell": f"{early / ended:.2f}" if ended else "-",
        "v": f"{host.get('payload/forward_speed', 0.0):.2f}",
        "return": f"{host.get('episode/return', 0.0):.2f}" if ended else "-",
    }
    if "curriculum/level_mean" in host:
        out["level"] = f"{host['curriculum/level_mean']:.1f}"
    return out


def train(
    env: TeamEnv,
    cfg: TrainConfig,
    run_dir: Path,
    resume: bool = False,
    progress: bool = True,
    time_limit_s: float | None = None,
    init_from: WarmStart | None = None,
    notes: tuple[str, ...] = (),
    run_info: dict | None = None,
) -> dict[str, Any]:
    """Trains to ``cfg.num_iterations``; returns the last logged metrics.

    With ``resume`` the run continues from the latest complete checkpoint in
    ``run_dir`` (whose config the caller loaded with :func:`load_config`).
    ``time_limit_s`` stops earlier, after the first iteration that ends past
    that many seconds of training (compilation excluded), with a checkpoint
    and the policy written as at a normal end.  SIGINT and SIGTERM do the same
    at the end of the current iteration and then raise
    :class:`TrainingInterrupted`.  The directory is claimed (:func:`claim`)
    before anything is compiled or written.  ``init_from`` starts a new run
    from another run's policy (:class:`WarmStart`); a resumed run has it in
    its checkpoints.  ``notes`` are printed once config.json is written (what a
    resume changes: said only once it is so).  ``run_info`` goes into
    config.json's ``run`` table (:func:`save_config`).
    """
    if resume and init_from is not None:
        raise ValueError("init_from starts a new run; a resumed run continues its checkpoint")
    run_dir = Path(run_dir)
    lock = claim(run_dir)
    try:
        with _StopOnSignal() as stop:
            last = _train(env, cfg, run_dir, resume, progress, time_limit_s, stop, init_from,
                          notes, run_info)  # fmt: skip
    except OSError as e:
        if isinstance(e, RunStorageError) or e.errno not in _STORAGE_ERRNOS:
            raise
        # A write before the loop (config.json, the metrics file): atomic, so the
        # old file is whole; nothing was trained.
        raise RunStorageError(
            f"could not write in {run_dir}: {e.strerror}"
            f"{f' ({Path(e.filename).name})' if e.filename else ''}; nothing was trained"
        ) from None
    finally:
        lock.close()  # releases the flock
    if stop.signum is not None:
        raise TrainingInterrupted(stop.signum, run_dir, last.get("iteration"), last)
    return last


# Compiled training iterations of this process (at most _COMPILED_MAX).
# XLA's persistent cache keeps no program that calls back to the host, which
# every MuJoCo C step does, and it misses a second lowering in one process of
# an MJX iteration (JAX numbers and shares the lowered functions differently),
# so each training in one process (a notebook, a chain of runs, a test
# session) would trace and compile the same program again: 10-15 s on 2 cores
# under MuJoCo C, 40-50 s under MJX.  The program is a function of the
# environment and the config alone (``make_train(env, cfg)``; the environment
# is not changed after it is built), so the key is the environment object
# (matched by identity, not only by id: a compiled program's callbacks step
# that object's physics, and keep it alive while its entry is kept), the
# config less its host-only fields (``train.iteration_key``), and the
# state's layout (tree, shapes, dtypes, shardings).
_COMPILED: collections.OrderedDict = collections.OrderedDict()
_COMPILED_MAX = 4


def compile_iteration(trainer, template, env):
    """``trainer.iteration`` compiled for ``template``'s layout, or this
    process's earlier compile of the same program for the same ``env``."""
    leaves, tree = jax.tree.flatten(template)
    layout = tuple((x.shape, x.dtype, getattr(x, "sharding", None)) for x in leaves)
    cfg = None if trainer.cfg is None else iteration_key(trainer.cfg)
    key = (id(env), cfg, tree, layout, jax.config.jax_enable_x64)
    hit = _COMPILED.get(key) if cfg is not None else None
    if hit is not None and hit[0]() is env:
        _COMPILED.move_to_end(key)
        return hit[1]
    compiled = trainer.iteration.lower(template).compile()
    if cfg is not None:
        _COMPILED[key] = (weakref.ref(env), compiled)
        while len(_COMPILED) > _COMPILED_MAX:
            _COMPILED.popitem(last=False)
    return compiled


def _train(
    env, cfg, run_dir, resume, progress, time_limit_s, stop, init_from, notes=(), run_info=None
) -> dict[str, Any]:
    if not resume and (found := _holds_a_run(run_dir)):
        raise FileExistsError(
            f"{run_dir} already holds a run ({found}); pass --resume to continue it "
            "or choose another --run-dir"
        )
    if resume:  # refused (damaged metrics, no checkpoint) before config.json is rewritten
        check_resume(run_dir, cfg, check_lock=False)  # train() holds the lock
    trainer = make_train(env, cfg)
    if init_from is not None:  # before anything is written: a refusal leaves nothing
        init_from.check(env, cfg, trainer)
    # On resume too: config.json records what the run continues with.
    save_config(run_dir, env.config, cfg, run_info)
    for note in notes:
        print(note, flush=True)
    if not resume:  # a fresh run's own record only (not one left by a refused start)
        (run_dir / INIT_FILE).unlink(missing_ok=True)
        if init_from is not None:
            init_from.record(run_dir)
            print(f"fine-tuning: {init_from.describe()}", flush=True)
    if resume:  # before the manager lists the steps: a damaged one is moved aside
        for bad, why in checkpoint.set_aside_damaged(run_dir / CHECKPOINT_DIR):
            print(f"warning: checkpoint {bad.name} is damaged ({why}), moved to {bad}; "
                  "resuming from the newest intact one", flush=True)  # fmt: skip
    mgr = checkpoint.manager(run_dir / CHECKPOINT_DIR, cfg.keep_checkpoints)
    try:
        state = trainer.init(jax.random.PRNGKey(cfg.seed))
        # The iteration is compiled for a fresh state's layout whatever the
        # run starts from: a restored state's device-committed arrays would
        # lower to a program that differs in its input annotations, so a
        # resume missed the persistent compilation cache a fresh run of the
        # same config filled (under MJX on 2 busy cores: 83 s of compiling
        # where the cache gives 26 s).
        template = jax.tree.map(
            lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding,
                                           weak_type=x.weak_type),
            state,
        )  # fmt: skip
        if resume:
            state = trainer.shard(checkpoint.restore(mgr, env, state))
        elif init_from is not None:
            state = trainer.shard(init_from.apply(state))
        start = int(state.iteration)
        if resume:
            truncate_metrics(run_dir, start)
            print(f"resuming {run_dir} from checkpoint {start} (of {cfg.num_iterations} "
                  "iterations)", flush=True)  # fmt: skip
        if progress:
            print(f"compiling the training iteration ({env.backend} physics; about 10-90 s "
                  "on a CPU)...", flush=True)  # fmt: skip
        t0 = time.perf_counter()
        compiled = compile_iteration(trainer, template, env)
        compile_s = time.perf_counter() - t0
    except BaseException:
        mgr.close()  # an open manager left to the interpreter's exit dies in tracebacks
        raise

    writer = MetricWriter(run_dir, purge_step=start + 1 if resume else None)
    bar = tqdm(
        total=cfg.num_iterations, initial=start, disable=not progress, unit="it",
        desc=f"{cfg.layout} {env.config.name}", dynamic_ncols=True,
    )  # fmt: skip
    last: dict[str, Any] = {}
    window_start, window_steps = time.perf_counter(), 0
    # MuJoCo C counts the seconds its callback steps the physics.
    physics_timing = getattr(getattr(env, "physics", None), "timing", None)
    window_physics = physics_timing["seconds"] if physics_timing else 0.0
    train_start = time.perf_counter()
    try:
        for it in range(start, cfg.num_iterations):
            state, metrics = compiled(state)
            window_steps += cfg.env_steps_per_iteration
            done_it = it + 1
            out_of_time = (
                time_limit_s is not None and time.perf_counter() - train_start > time_limit_s
            )
            # Read once: a signal landing later in this iteration is seen by the next one,
            # so a stop always comes with its checkpoint.
            stopping = stop.signum is not None
            last_one = done_it == cfg.num_iterations or out_of_time or stopping
            if done_it % cfg.log_every == 0 or last_one:
                host = _host(metrics)
                elapsed = time.perf_counter() - window_start
                host.update(
                    {
                        "iteration": done_it,
                        "env_steps": done_it * cfg.env_steps_per_iteration,
                        "perf/steps_per_s": window_steps / max(elapsed, 1e-9),
                        "perf/compile_s": compile_s,
                        "perf/wall_s": time.perf_counter() - t0,
                    }
                )
                if physics_timing:
                    spent = physics_timing["seconds"] - window_physics
                    host["perf/physics_fraction"] = spent / max(elapsed, 1e-9)
                    window_physics = physics_timing["seconds"]
                window_start, window_steps = time.perf_counter(), 0
                if not math.isfinite(host["loss/total"]):
                    raise TrainingDiverged(
                        f"non-finite loss at iteration {done_it}; the latest good checkpoint "
                        f"is {mgr.latest_step()} in {run_dir / CHECKPOINT_DIR}"
                    )
                _write(run_dir, mgr, METRICS_FILE, writer.write, done_it, host)
                last = host
                bar.set_postfix(progress_fields(host), refresh=False)
            if done_it % cfg.checkpoint_every == 0 or last_one:
                # The small policy first: on a full disk it may fit where the
                # checkpoint does not.
                _write(run_dir, mgr, POLICY_FILE, export_policy, run_dir, state)
                _write(run_dir, mgr, f"checkpoint {done_it}", checkpoint.save, mgr, env, state)
            bar.update(1)
            if stopping:
                break
            if out_of_time:
                bar.write(f"time limit of {time_limit_s:.0f} s reached after {done_it} iterations")
                break
    except KeyboardInterrupt:  # a third Ctrl-C: stop now, say what is kept
        bar.close()
        raise TrainingInterrupted(
            signal.SIGINT, run_dir, mgr.latest_step(), last, abandoned=True
        ) from None
    finally:
        bar.close()
        for closing in (writer.close, mgr.close):
            try:
                closing()
            except OSError:
                pass  # the write that failed has been reported; closing adds nothing
    return last


# The errors of a full, read-only or failing disk (not a missing or existing file).
_STORAGE_ERRNOS = {errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EPERM, errno.EDQUOT, errno.EIO}


def _storage_failure(e: Exception) -> str | None:
    """What a failed write says in a few words (``No space left on device``), or
    None for an error that is no storage failure.  Orbax's tensorstore reports
    a full disk as a ValueError (``RESOURCE_EXHAUSTED ... [os_error_code='28']``)."""
    if isinstance(e, OSError):
        return e.strerror or str(e)
    text = str(e)
    code = re.search(r"os_error_code='(\d+)'", text)
    if code:
        return os.strerror(int(code.group(1)))
    if text.startswith(("RESOURCE_EXHAUSTED", "PERMISSION_DENIED")):
        return text.split(":")[0]
    return None


def _write(run_dir: Path, mgr, what: str, fn, *args) -> Any:
    """``fn(*args)``; a failed write (a full disk, a read-only folder) becomes one
    :class:`RunStorageError` saying what is kept."""
    try:
        return fn(*args)
    except (OSError, ValueError) as e:
        why = _storage_failure(e)
        if why is None:
            raise
        kept = mgr.latest_step()
        raise RunStorageError(
            f"could not write {what} in {run_dir}: {why}; training stopped. Kept: "
            + (
                f"checkpoint {kept} (resume from it once there is room)"
                if kept is not None
                else "no checkpoint"
            )
            + (f", {POLICY_FILE}" if (Path(run_dir) / POLICY_FILE).exists() else "")
        ) from None


def export_policy(run_dir: Path, state: TrainState) -> Path:
    """The policy trees, observation statistics and iteration, as a small ``.npz``."""
    flat = {"iteration": np.asarray(state.iteration)}
    for path, leaf in jax.tree_util.tree_leaves_with_path(state.params["policy"]):
        flat["policy/" + jax.tree_util.keystr(path)] = np.asarray(leaf)
    flat["normalizer/mean"] = np.asarray(state.normalizer.mean)
    flat["normalizer/var"] = np.asarray(state.normalizer.var)
    flat["normalizer/count"] = np.asarray(state.normalizer.count)
    out = Path(run_dir) / POLICY_FILE
    # Atomic: a run killed while exporting keeps its previous policy.npz loadable.
    atomic_savez_compressed(out, **flat)
    return out


def load_policy(run_dir: Path, template_params: dict) -> tuple[dict, Any]:
    """Reads :func:`export_policy`'s file back onto ``template_params``'s structure.

    ``run_dir``: a run directory (its policy.npz) or the file itself.
    """
    path = Path(run_dir)
    path = path if path.is_file() else path / POLICY_FILE
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: train the run to its end first")
    return _fit_policy(read_policy_arrays(path), template_params, path)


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


def _fit_policy(arrays: dict, template_params: dict, path: Path) -> tuple[dict, Any]:
    """The policy trees of ``arrays`` on ``template_params``'s structure, and the stats."""
    from quadteam.ppo.normalizer import RunningStats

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
