"""The host side of training: the loop, progress, checkpoints, warm starts, resume.

The run directory's files and their readers and writers are
:mod:`quadteam.rundir` (re-exported here under their old names).

One training at a time owns a directory (:func:`claim`); a fresh run refuses
one that already holds metrics or checkpoints; SIGINT and SIGTERM stop a run
at the end of its iteration with a checkpoint (:class:`TrainingInterrupted`).
"""

from __future__ import annotations

import collections
import dataclasses
import errno
import hashlib
import json
import math
import os
import re
import signal
import threading
import time
import weakref
from pathlib import Path
from typing import Any

import jax
import numpy as np
from tqdm.auto import tqdm

from quadteam import distributed, observations
from quadteam.env import TeamEnv
from quadteam.fileio import atomic_savez_compressed, atomic_write_text
from quadteam.networks import LAYOUT_REGISTRY
from quadteam.ppo import checkpoint
from quadteam.ppo.train import (
    TrainConfig,
    TrainState,
    fixed_changes,
    iteration_key,
    make_train,
)
from quadteam.rundir import (  # noqa: F401 - the run directory's names, re-exported
    _STATS_KEYS,
    CHECKPOINT_DIR,
    CONFIG_FILE,
    INIT_FILE,
    LOCK_FILE,
    METRICS_ARCHIVE,
    METRICS_FILE,
    POLICY_FILE,
    MetricsUnreadable,
    MetricWriter,
    RunDirInUse,
    RunStorageError,
    claim,
    fit_policy,
    load_config,
    load_policy,
    load_run_info,
    metrics_path,
    python_command,
    read_metrics,
    read_policy_arrays,
    resume_metrics,
    save_config,
    truncate_metrics,
)


class TrainingDiverged(RuntimeError):
    """The loss became non-finite."""


class ProcessLost(RuntimeError):
    """Another process of a distributed run is gone: the collectives failed."""


class ProcessFailed(RuntimeError):
    """Process 0 of a distributed run failed at a step the others wait on (its
    claim on the run directory, a write); they stop with its line."""


class WarmStartMismatch(ValueError):
    """The policy to start from does not fit this run's networks."""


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
    "observation": ("scenario", "observation"),
    "scan": ("scenario", "scan"),  # the scan's grid: the same numbers of other points
    "scene.num_agents": ("scenario", "scene", "num_agents"),
}
# observation_frame is not among them: the frames read the same numbers under a
# yaw-rate command of 0, so a straight run's policy starts a command-frame turn
# as it was (the curve recipe's start).  A policy that trained under a turning
# command read one frame only, so it keeps it (:func:`_check_meaning`).
# Of these, what a policy for any team may change: its team's size.
_ANY_TEAM_MAY_CHANGE = ("scene.num_agents",)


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
    A run of the scan observation may start from one of the paper's
    (:meth:`for_env`: the same team, the scan's inputs added with zero
    weights); any other change of observation is refused.
    """

    path: Path  # the policy.npz file
    arrays: dict[str, np.ndarray]
    sha256: str
    source: dict[str, Any]  # what init_from.json records about the source run
    source_config: dict | None  # the source run's config.json, when beside the file
    reset_std: float | None = None
    critic: dict | None = None  # from the source's checkpoint: value params, opt_state
    critic_from: str | None = None  # that checkpoint, or why there is none
    widened: int = 0  # the scan's inputs added to a paper policy (for_env), or 0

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

    def for_env(self, env: TeamEnv) -> WarmStart:
        """Itself, or, where ``env`` reads the scan observation and the source
        policy the paper's of the same team, itself widened to read the scan:
        every first dense layer (policies, critic, the critic's encoder, and
        their Adam moments) gets zero rows for the K appended inputs, so the
        widened policy acts exactly as its source whatever the scan reads, and
        the statistics mean 0 and each point's variance over the top level's
        terrains (:func:`quadteam.observations.scan_variance`; their count the
        source's, whose weight would hold unit variances for millions of
        steps).  The file and its hash stay what is recorded."""
        paper = observations.observation_size(env.num_agents, "paper")
        # The source's observation: the paper's in a config older than the field;
        # unknown for a bare file (its width tells).
        source = self.source_config if isinstance(self.source_config, dict) else {}
        scenario = source.get("scenario")
        recorded = scenario.get("observation", "paper") if isinstance(scenario, dict) else None
        width = self.arrays["normalizer/mean"].shape[-1]
        if env.config.observation != "scan" or recorded not in ("paper", None) or width != paper:
            return self
        k = env.observation_size - paper
        critic = None if self.critic is None else _widen_raw(self.critic, paper, k)
        var = observations.scan_variance(
            env.terrain_heights[-1], env.terrain_origin, env.config.scene.terrain_resolution,
            env.config.scan.points(),
        )  # fmt: skip
        return dataclasses.replace(self, arrays=_widen_arrays(self.arrays, paper, k, var),
                                   critic=critic, widened=k)  # fmt: skip

    def describe(self, warmup_iterations: int = 0) -> str:
        """One line: what the new run starts from (``warmup_iterations``: the
        run's value warm-up, named where the critic is fresh)."""
        scan = (f"; the scan's {self.widened} inputs added with zero weights (and their "
                "statistics from the top level's terrains), so it acts as its source until "
                "it learns to read them"
                if self.widened else "")  # fmt: skip
        if self.critic is None:
            fit = (
                f"its first {warmup_iterations} iterations fit the new critic alone"
                if warmup_iterations
                else "--value_warmup_iterations fits the new critic first"
            )
            return (f"policy and observation statistics from {self.path}; the critic and "
                    f"optimizer start fresh ({self.critic_from}: {fit}){scan}")  # fmt: skip
        return (f"policy, observation statistics, critic and Adam's moments from "
                f"{self.critic_from}{scan}")  # fmt: skip

    def check(self, env: TeamEnv, cfg: TrainConfig, trainer) -> None:
        """Refuses a policy that does not fit ``trainer``'s networks, or whose run's
        observations or actions meant something else (nothing is computed)."""
        template = jax.eval_shape(trainer.nets.init, jax.random.PRNGKey(0))
        self._fit(template)
        if self.critic is not None:
            _fit_raw(self.critic["params"]["value"], template["value"], "value")
            _fit_raw(self.critic["opt_state"], jax.eval_shape(trainer.init_opt, template),
                     "opt_state")  # fmt: skip
        want = trainer.nets.stats_shape
        if self.arrays["normalizer/mean"].shape != want:
            raise WarmStartMismatch(
                f"--init-from {self.path}: its observation statistics have shape "
                f"{self.arrays['normalizer/mean'].shape}, this run's {want}"
            )
        if not isinstance(self.source_config, dict):
            return  # a bare file: only the shapes can be checked
        new = {"train": dataclasses.asdict(cfg), "scenario": dataclasses.asdict(env.config)}
        # Both as config.json holds them (tuples are lists there).
        source, new = json.loads(json.dumps(self.source_config)), json.loads(json.dumps(new))
        any_team = trainer.nets.layout.any_team and env.config.observation == "local"
        skip = (_ANY_TEAM_MAY_CHANGE if any_team else ()) + (
            ("observation", "scan") if self.widened else ()  # for_env's paper -> scan
        )
        _check_meaning(f"--init-from {self.path}", source, new, skip)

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
            return fit_policy(self.arrays, template, self.path)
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
        if self.widened:  # a paper policy started on the scan observation (for_env)
            info["scan_inputs_added"] = self.widened
        atomic_write_text(run_dir / INIT_FILE, json.dumps(info, indent=2) + "\n")


def _check_meaning(what: str, source: dict, new: dict, skip: tuple[str, ...]) -> None:
    """Refuses a source run whose settings of :data:`_SAME_MEANING` (but ``skip``)
    differ from the new run's, or that turned in another observation frame: the
    two frames agree only while the commanded yaw rate is 0 (its range [0, 0])."""
    for name, keys in _SAME_MEANING.items():
        if name in skip:
            continue
        old, now = source, new
        for k in keys:
            old = old.get(k) if isinstance(old, dict) else None
            now = now.get(k) if isinstance(now, dict) else None
        if old is not None and old != now:
            raise WarmStartMismatch(
                f"{what}: its run has {name}={old!r}, this one {now!r}; "
                "the policy would read or act on another scale"
            )
    old, now = source.get("scenario") or {}, new.get("scenario") or {}
    old_frame = old.get("observation_frame", "world")
    now_frame = now.get("observation_frame", "world")
    turns = (old.get("command") or {}).get("yaw_rate", [0.0, 0.0])
    if old_frame != now_frame and any(float(w) != 0.0 for w in turns):
        raise WarmStartMismatch(
            f"{what}: its run read observations in the {old_frame} frame under yaw-rate "
            f"commands {list(turns)}, this one in the {now_frame} frame; the frames differ "
            f"once the payload turns (--env observation_frame={old_frame} keeps its frame)"
        )


def _zero_rows(kernel, at: int, k: int) -> np.ndarray:
    """``kernel [..., in, out]`` with ``k`` zero input rows inserted at row ``at``."""
    kernel = np.asarray(kernel)
    zeros = np.zeros((*kernel.shape[:-2], k, kernel.shape[-1]), kernel.dtype)
    return np.concatenate([kernel[..., :at, :], zeros, kernel[..., at:, :]], axis=-2)


def _widen_arrays(arrays: dict, at: int, k: int, var=1.0) -> dict[str, np.ndarray]:
    """A policy file's arrays for an observation ``k`` numbers wider at its end
    (row ``at``: the network's inputs are the observation first, then any
    agent index): zero rows in the first layer, statistics mean 0 and
    variance ``var`` (``[k]`` or a number) for them."""
    out = dict(arrays)
    for key, value in arrays.items():
        if key.startswith("policy/") and key.endswith("['Dense_0']['kernel']"):
            out[key] = _zero_rows(value, at, k)
    for key, fill in (("normalizer/mean", 0.0), ("normalizer/var", var)):
        stat = np.asarray(arrays[key])
        extra = np.broadcast_to(np.asarray(fill, stat.dtype), (*stat.shape[:-1], k))
        out[key] = np.concatenate([stat, extra], -1)
    return out


def _widen_raw(node: Any, at: int, k: int, first: bool = False) -> Any:
    """A checkpoint's nested dicts and lists with :func:`_zero_rows` in every
    first dense layer's kernel (the params and the Adam moments that mirror them)."""
    if isinstance(node, dict):
        return {key: _zero_rows(v, at, k) if first and key == "kernel"
                else _widen_raw(v, at, k, key == "Dense_0") for key, v in node.items()}  # fmt: skip
    if isinstance(node, list | tuple):
        return [_widen_raw(v, at, k) for v in node]
    return node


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
    (:class:`MetricsUnreadable`), a setting the checkpoint fixes that ``cfg``
    changes (a ValueError naming it: the resume rule,
    :data:`quadteam.ppo.train.RESUMABLE`, whoever asks for the resume), no
    complete checkpoint, or nothing left to train (:class:`NothingToResume`);
    a run that already has every iteration
    raises :class:`RunFinished`.
    """
    run_dir = Path(run_dir)
    # Another training in it: say that, not what it lacks (``check_lock=False``
    # for the caller that holds the lock itself).
    if check_lock and (run_dir / LOCK_FILE).exists():
        claim(run_dir).close()
    resume_metrics(run_dir)
    _, recorded = load_config(run_dir)
    fixed = fixed_changes(recorded, cfg)
    if fixed:
        name = fixed[0]
        raise ValueError(
            f"{name}={getattr(cfg, name)!r} cannot change on resume ({run_dir} has "
            f"{name}={getattr(recorded, name)!r}: its checkpoint holds state of that "
            "setting); start a new run to change it"
        )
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


def _host(metrics: dict) -> dict[str, Any]:
    out = {}
    for k, v in distributed.to_host(metrics).items():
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
    that many seconds of training (counted from the end of the first
    iteration, so neither XLA's compile nor the kernels MJX's Warp
    implementation builds in that iteration count), with a checkpoint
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
    lock = None
    try:
        # In a distributed run process 0 owns the directory (quadteam.distributed).
        lock = _on_primary(run_dir, claim, run_dir)
        with _StopOnSignal() as stop:
            last = _train(env, cfg, run_dir, resume, progress, time_limit_s, stop, init_from,
                          notes, run_info)  # fmt: skip
    except OSError as e:
        raise _start_error(e, run_dir) from None
    except (jax.errors.JaxRuntimeError, ValueError) as e:  # a collective outside the loop
        if not (distributed.is_multiprocess() and distributed.collective_failed(e)):
            raise
        raise _process_lost(e, None, run_dir) from None
    finally:
        if lock is not None:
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


def check_layout_reads(observation: str, layout: str) -> None:
    """A ValueError for a layout whose network cannot act on ``observation``:
    the centralized network reads row 0, under ``local`` robot 0's own view,
    under ``scan`` the team with robot 0's scan alone."""
    if LAYOUT_REGISTRY[layout].joint and observation == "local":
        raise ValueError(
            f"layout={layout} reads one observation row for the whole team, and under "
            "observation=local a row is one robot's own view: use the paper observation, or "
            "a per-robot layout (pooled for any team size)"
        )
    if LAYOUT_REGISTRY[layout].joint and observation == "scan":
        raise ValueError(
            f"layout={layout} reads one observation row for the whole team, and under "
            "observation=scan a row holds one robot's terrain scan alone: use a per-robot "
            "layout (decentralized, shared or pooled)"
        )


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
    check_layout_reads(env.config.observation, cfg.layout)
    trainer = make_train(env, cfg)
    if init_from is not None:  # before anything is written: a refusal leaves nothing
        init_from = init_from.for_env(env)
        init_from.check(env, cfg, trainer)
    primary = distributed.is_primary()  # the one process that writes the run
    # Agreed on by every process: the others list the checkpoints once process 0
    # has set any aside, and stop with its line where it could not write.
    _on_primary(run_dir, _record_start, run_dir, env, cfg, resume, init_from, notes, run_info)
    mgr = None
    if primary or resume:  # the others read a checkpoint to resume, and write none
        mgr = checkpoint.manager(run_dir / CHECKPOINT_DIR, cfg.keep_checkpoints, create=primary)
    try:
        state, compiled, t0, compile_s = _first_state(trainer, env, cfg, run_dir, mgr, resume,
                                                  init_from, progress and primary)  # fmt: skip
        if resume and not primary:
            mgr.close()
            mgr = None
    except BaseException:
        if mgr is not None:
            mgr.close()  # an open manager left to the interpreter's exit dies in tracebacks
        raise
    return _loop(env, cfg, run_dir, mgr, state, compiled, compile_s, t0, resume, progress,
                 time_limit_s, stop)  # fmt: skip


def _record_start(run_dir, env, cfg, resume, init_from, notes, run_info) -> None:
    """What a start writes before training (process 0): config.json, the
    warm start's record, damaged checkpoints moved aside; and its notes."""
    # On resume too: config.json records what the run continues with.
    save_config(run_dir, env.config, cfg, run_info)
    for note in notes:
        print(note, flush=True)
    if not resume:  # a fresh run's own record only (not one left by a refused start)
        (run_dir / INIT_FILE).unlink(missing_ok=True)
        if init_from is not None:
            init_from.record(run_dir)
            print(f"fine-tuning: {init_from.describe(cfg.value_warmup_iterations)}", flush=True)
    if resume:  # before the manager lists the steps: a damaged one is moved aside
        for bad, why in checkpoint.set_aside_damaged(run_dir / CHECKPOINT_DIR):
            print(f"warning: checkpoint {bad.name} is damaged ({why}), moved to {bad}; "
                  "resuming from the newest intact one", flush=True)  # fmt: skip


def _first_state(trainer, env, cfg, run_dir, mgr, resume, init_from, say: bool):
    """The state the loop starts from (fresh, restored or warm-started) and the
    compiled iteration: ``(state, compiled, when compiling began, its seconds)``."""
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
        _on_primary(run_dir, truncate_metrics, run_dir, start)
    if resume and distributed.is_primary():
        print(f"resuming {run_dir} from checkpoint {start} (of {cfg.num_iterations} "
              "iterations)", flush=True)  # fmt: skip
    if say:
        print(f"compiling the training iteration ({env.backend} physics; about 10-90 s "
              "on a CPU)...", flush=True)  # fmt: skip
    t0 = time.perf_counter()
    compiled = compile_iteration(trainer, template, env)
    return state, compiled, t0, time.perf_counter() - t0


class _Window:
    """The speed of the iterations since the last logged one (and, under MuJoCo
    C, the share of that time its callback stepped the physics)."""

    def __init__(self, env):
        self.timing = getattr(getattr(env, "physics", None), "timing", None)
        self._restart()

    def _restart(self):
        self.start, self.steps = time.perf_counter(), 0
        self.physics = self.timing["seconds"] if self.timing else 0.0

    def fields(self) -> dict[str, float]:
        elapsed = max(time.perf_counter() - self.start, 1e-9)
        out = {"perf/steps_per_s": self.steps / elapsed}
        if self.timing:
            out["perf/physics_fraction"] = (self.timing["seconds"] - self.physics) / elapsed
        self._restart()
        return out


def _agree_on_stopping(stop, stopping: bool, out_of_time: bool) -> tuple[bool, bool]:
    """Across processes, every one stops after the same iteration (alone: as given)."""
    if not distributed.is_multiprocess():
        return stopping, out_of_time
    stopping, out_of_time = distributed.any_process(stopping, out_of_time)
    if stopping and stop.signum is None:  # asked of another process
        stop.signum = signal.SIGTERM
    return stopping, out_of_time


def _record(run_dir, mgr, writer, env, cfg, state, metrics, done_it, perf, save):
    """The iteration's metrics (when ``perf`` is given; returned) and its
    checkpoint (when ``save``).  In a distributed run a write of process 0
    that failed (a full disk, say) stops every process with its one line,
    which would otherwise reach the others only as a peer gone: process 0
    still takes part in the checkpoint's gather, then all learn of the
    failure together (one small collective on each iteration that logs or
    saves)."""
    alone = not distributed.is_multiprocess()
    logged, failed = None, None
    try:
        if perf is not None:
            logged = _log(run_dir, mgr, writer, cfg, done_it, metrics, perf)
    except RunStorageError as e:
        if alone:
            raise
        failed = e
    if save:
        try:
            _save(run_dir, mgr if failed is None else None, env, state, done_it)
        except RunStorageError as e:
            if alone:
                raise
            failed = e
    # Whether to log and save is the same on every process (the stop is agreed).
    if not alone and (perf is not None or save):
        _agree(failed)
    return logged


def _agree(failed: Exception | None) -> None:
    """Across processes, whether process 0 failed at a step the others wait on:
    it raises ``failed``, the others a :class:`ProcessFailed` with its line
    (one small collective; alone: ``failed`` raised, if any)."""
    if not distributed.is_multiprocess():
        if failed is not None:
            raise failed
        return
    if distributed.any_process(failed is not None):
        text = distributed.broadcast_text(str(failed) if failed is not None else "")
        raise failed if failed is not None else ProcessFailed(f"process 0 {text}")


def _on_primary(run_dir: Path, fn, *args) -> Any:
    """``fn(*args)`` on process 0 (None on the others): its claim on the run
    directory, a write before the loop.  In a distributed run the others learn
    at once that it failed, with its line, rather than later as a peer gone."""
    failed = out = None
    if distributed.is_primary():
        try:
            out = fn(*args)
        except (OSError, RunDirInUse, MetricsUnreadable) as e:
            failed = _start_error(e, run_dir) if isinstance(e, OSError) else e
    _agree(failed)
    return out


def _start_error(e: Exception, run_dir: Path) -> Exception:
    """A write that failed before the loop (config.json, the metrics file: each
    atomic, so the old file is whole) as one line; nothing was trained.  An
    OSError that is no storage failure, or already said, is returned as it is."""
    if isinstance(e, RunStorageError) or not isinstance(e, OSError):
        return e
    if e.errno not in _STORAGE_ERRNOS:
        return e
    return RunStorageError(
        f"could not write in {run_dir}: {e.strerror}"
        f"{f' ({Path(e.filename).name})' if e.filename else ''}; nothing was trained"
    )


def _process_lost(e: Exception, mgr, run_dir: Path) -> ProcessLost:
    """A peer died or was killed: the collective that waited on it failed
    (gloo at once, on a closed connection).  What is kept, in a line."""
    latest = mgr.latest_step() if mgr else latest_intact_checkpoint(run_dir)
    if latest is None:  # before the first checkpoint: nothing to resume
        return ProcessLost(f"{peer_gone(e)}; stopped before any checkpoint was kept: start "
                           "the run again on every host")  # fmt: skip
    kept = (f"checkpoint {latest} in {run_dir / CHECKPOINT_DIR}" if mgr
            else f"process 0's checkpoints in {run_dir / CHECKPOINT_DIR}")  # fmt: skip
    return ProcessLost(
        f"{peer_gone(e)}; stopped. Kept: {kept}; resume with --resume {run_dir} on every host"
    )


def peer_gone(e: Exception) -> str:
    """A failed collective in a few words: the first line of what it says."""
    why = next((ln.strip() for ln in str(e).splitlines() if ln.strip()), type(e).__name__)
    return (f"another process of this distributed run is gone, or failed ({why[:200]}; its "
            "own log says why)")  # fmt: skip


def _save(run_dir, mgr, env, state, done_it: int) -> None:
    """The policy, then the checkpoint.  The small policy first: on a full disk
    it may fit where the checkpoint does not.  Every process takes part in a
    checkpoint (they gather the environments' shares); process 0 writes, and
    where its policy could not be written it still gathers, then says so."""
    failed = None
    if mgr is not None:  # the writer: process 0, unless a write of its own failed
        try:
            _write(run_dir, mgr, POLICY_FILE, export_policy, run_dir, state)
        except RunStorageError as e:
            if not distributed.is_multiprocess():
                raise
            failed, mgr = e, None
    _write(run_dir, mgr, f"checkpoint {done_it}", checkpoint.save, mgr, env, state)
    if failed is not None:
        raise failed


def _log(run_dir, mgr, writer, cfg, done_it: int, metrics, perf: dict) -> dict[str, Any]:
    """One logged iteration: its metrics on the host, checked, written (by the
    writer, process 0); returns them."""
    host = _host(metrics)
    host.update({"iteration": done_it, "env_steps": done_it * cfg.env_steps_per_iteration})
    host.update(perf)
    if not math.isfinite(host["loss/total"]):  # the same on every process
        kept = mgr.latest_step() if mgr is not None else "process 0's latest"
        raise TrainingDiverged(
            f"non-finite loss at iteration {done_it}; the latest good checkpoint "
            f"is {kept} in {run_dir / CHECKPOINT_DIR}"
        )
    if writer is not None:
        _write(run_dir, mgr, METRICS_FILE, writer.write, done_it, host)
    return host


class _TrainingClock:
    """The time limit's clock.  It starts when the first iteration has run:
    MJX's Warp implementation builds its kernels there, outside XLA's compile
    (65 s of a 420 s limit on a fresh GPU machine, lab log 48), and that is
    not training.  A limit of 0 stops after that first iteration."""

    def __init__(self, limit_s: float | None):
        self.limit_s, self.start = limit_s, None

    def out_of_time(self, state) -> bool:
        if self.start is None:
            jax.block_until_ready(state)
            self.start = time.perf_counter()
        return self.limit_s is not None and time.perf_counter() - self.start >= self.limit_s


def _loop(env, cfg, run_dir, mgr, state, compiled, compile_s, t0, resume, progress,
          time_limit_s, stop) -> dict[str, Any]:  # fmt: skip
    primary = distributed.is_primary()
    start = int(state.iteration)
    writer = None
    bar = tqdm(
        total=cfg.num_iterations, initial=start, disable=not (progress and primary), unit="it",
        desc=f"{cfg.layout} {env.config.name}", dynamic_ncols=True,
    )  # fmt: skip
    last: dict[str, Any] = {}
    window = _Window(env)
    clock = _TrainingClock(time_limit_s)
    try:
        purge = start + 1 if resume else None
        writer = _on_primary(run_dir, _write, run_dir, mgr, METRICS_FILE, MetricWriter,
                             run_dir, purge)  # fmt: skip
        for it in range(start, cfg.num_iterations):
            state, metrics = compiled(state)
            window.steps += cfg.env_steps_per_iteration
            done_it = it + 1
            out_of_time = clock.out_of_time(state)
            # Read once: a signal landing later in this iteration is seen by the next one,
            # so a stop always comes with its checkpoint.
            stopping, out_of_time = _agree_on_stopping(stop, stop.signum is not None, out_of_time)
            last_one = done_it == cfg.num_iterations or out_of_time or stopping
            perf = None
            if done_it % cfg.log_every == 0 or last_one:
                perf = {**window.fields(), "perf/compile_s": compile_s,
                        "perf/wall_s": time.perf_counter() - t0}  # fmt: skip
            save = done_it % cfg.checkpoint_every == 0 or last_one
            logged = _record(run_dir, mgr, writer, env, cfg, state, metrics, done_it, perf, save)
            if logged is not None:
                last = logged
                bar.set_postfix(progress_fields(last), refresh=False)
            bar.update(1)
            if stopping:
                break
            if out_of_time:
                if primary:
                    bar.write(f"time limit of {time_limit_s or 0:.0f} s reached after {done_it} "
                              "iterations")  # fmt: skip
                break
    except (jax.errors.JaxRuntimeError, ValueError) as e:  # a collective: a peer gone
        if not (distributed.is_multiprocess() and distributed.collective_failed(e)):
            raise
        raise _process_lost(e, mgr, run_dir) from None
    except KeyboardInterrupt:  # a third Ctrl-C: stop now, say what is kept
        bar.close()
        raise TrainingInterrupted(
            signal.SIGINT, run_dir, mgr.latest_step() if mgr else None, last, abandoned=True
        ) from None
    finally:
        bar.close()
        _close(writer, mgr)
    return last


def _close(*files) -> None:
    """Closes the metrics writer and the checkpoint manager (either may be None)."""
    for f in files:
        if f is None:
            continue
        try:
            f.close()
        except OSError:
            pass  # the write that failed has been reported; closing adds nothing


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
    state = state.replace(params={"policy": distributed.to_host(state.params["policy"])},
                          normalizer=distributed.to_host(state.normalizer),
                          iteration=distributed.to_host(state.iteration))  # fmt: skip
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
