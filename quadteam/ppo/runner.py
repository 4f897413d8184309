"""The host side of training: run directory, progress, logs, checkpoints, resume.

A run directory holds::

    config.json        the scenario and trainer configs (enough to rebuild the run)
    metrics.jsonl      one JSON object per logged iteration
    tb/                the same metrics for TensorBoard
    checkpoints/       orbax checkpoints of the whole training state
    policy.npz         the final policy trees and observation statistics
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np
from tqdm.auto import tqdm

from quadteam.config import ScenarioConfig, from_dict
from quadteam.env import TeamEnv
from quadteam.fileio import atomic_savez_compressed, atomic_write_text
from quadteam.ppo import checkpoint
from quadteam.ppo.train import TrainConfig, TrainState, make_train

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.jsonl"
POLICY_FILE = "policy.npz"


class TrainingDiverged(RuntimeError):
    """The loss became non-finite."""


def save_config(run_dir: Path, scenario: ScenarioConfig, cfg: TrainConfig) -> None:
    tree = {"scenario": dataclasses.asdict(scenario), "train": dataclasses.asdict(cfg)}
    atomic_write_text(run_dir / CONFIG_FILE, json.dumps(tree, indent=2) + "\n")


def load_config(run_dir: Path) -> tuple[ScenarioConfig, TrainConfig]:
    path = Path(run_dir) / CONFIG_FILE
    if not path.exists():
        raise FileNotFoundError(f"{run_dir} is not a run directory: {CONFIG_FILE} is missing")
    tree = json.loads(path.read_text())
    return from_dict(ScenarioConfig, tree["scenario"]), from_dict(TrainConfig, tree["train"])


class MetricWriter:
    """JSONL and TensorBoard, the same numbers in both."""

    def __init__(self, run_dir: Path):
        self._jsonl = (run_dir / METRICS_FILE).open("a")
        try:
            from tensorboardX import SummaryWriter

            self._tb = SummaryWriter(str(run_dir / "tb"))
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


def train(
    env: TeamEnv,
    cfg: TrainConfig,
    run_dir: Path,
    resume: bool = False,
    progress: bool = True,
    time_limit_s: float | None = None,
) -> dict[str, Any]:
    """Trains to ``cfg.num_iterations``; returns the last logged metrics.

    With ``resume`` the run continues from the latest complete checkpoint in
    ``run_dir`` (whose config the caller loaded with :func:`load_config`).
    ``time_limit_s`` stops earlier, after the first iteration that ends past
    that many seconds of training (compilation excluded), with a checkpoint
    and the policy written as at a normal end.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    if not resume and (run_dir / METRICS_FILE).exists():
        raise FileExistsError(f"{run_dir} already holds a run; pass --resume to continue it")
    # On resume too: config.json records what the run continues with.
    save_config(run_dir, env.config, cfg)
    trainer = make_train(env, cfg)
    mgr = checkpoint.manager(run_dir / "checkpoints", cfg.keep_checkpoints)

    state = trainer.init(jax.random.PRNGKey(cfg.seed))
    if resume:
        state = trainer.shard(checkpoint.restore(mgr, env, state))
    start = int(state.iteration)

    t0 = time.perf_counter()
    compiled = trainer.iteration.lower(state).compile()
    compile_s = time.perf_counter() - t0

    writer = MetricWriter(run_dir)
    bar = tqdm(
        total=cfg.num_iterations, initial=start, disable=not progress, unit="it",
        desc=f"{cfg.policy} {env.config.name}", dynamic_ncols=True,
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
            last_one = done_it == cfg.num_iterations or out_of_time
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
                        f"is {mgr.latest_step()} in {run_dir / 'checkpoints'}"
                    )
                writer.write(done_it, host)
                last = host
                bar.set_postfix(
                    {
                        "steps/s": f"{host['perf/steps_per_s']:.0f}",
                        "return": f"{host['episode/return']:.2f}",
                        "level": f"{host.get('curriculum/level_mean', 0):.1f}",
                    },
                    refresh=False,
                )
            if done_it % cfg.checkpoint_every == 0 or last_one:
                checkpoint.save(mgr, env, state)
                export_policy(run_dir, state)  # a run cut short still leaves a policy
            bar.update(1)
            if out_of_time:
                bar.write(f"time limit of {time_limit_s:.0f} s reached after {done_it} iterations")
                break
    finally:
        bar.close()
        writer.close()
        mgr.close()
    return last


def export_policy(run_dir: Path, state: TrainState) -> Path:
    """The policy trees and observation statistics, as a small ``.npz``."""
    flat = {}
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
    """Reads :func:`export_policy`'s file back onto ``template_params``'s structure."""
    from quadteam.ppo.normalizer import RunningStats

    path = Path(run_dir) / POLICY_FILE
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: train the run to its end first")
    with np.load(path) as f:
        leaves = []
        for p, leaf in jax.tree_util.tree_leaves_with_path(template_params["policy"]):
            key = "policy/" + jax.tree_util.keystr(p)
            if key not in f or f[key].shape != leaf.shape:
                raise ValueError(f"{path} does not fit this network: {key}")
            leaves.append(f[key])
        policy = jax.tree_util.tree_unflatten(jax.tree.structure(template_params["policy"]), leaves)
        stats = RunningStats(f["normalizer/count"], f["normalizer/mean"], f["normalizer/var"])
    return {**template_params, "policy": policy}, stats
