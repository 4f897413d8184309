"""``make bench``: throughput of the jitted, batched environment, per physics backend.

For each backend (``--backend mjx mujoco``) and batch size: compile seconds
of ``reset`` and of a ``steps``-long ``lax.scan`` of ``step`` under uniform
random actions (reported apart), then the steady-state env steps per second
of that scan (physics steps are ``n_substeps`` times as many); the physics
limit (the simulator alone on the same scene and batch); and with
``--training`` whole PPO iterations of each layout.  Under MuJoCo C every
row also says where the time went: the seconds inside the physics callback
(``physics_s``; of them ``pool_s`` stepping on the thread pool, the rest
copying arrays in and out) and the remainder, JAX's own work.  Prints a
table and writes JSON after every row.

    python -m quadteam.benchmark --backend mjx mujoco --batch 64 --steps 20 --out bench.json

``--scenario straight straight-robust`` measures scenarios side by side in one
run (every row names its scenario): the cost of domain randomization, pushes
and sensor noise against the nominal world.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jp
import numpy as np

from quadteam import physics
from quadteam.env import TeamEnv, make_env
from quadteam.fileio import atomic_write_text


def _physics_clock(env: TeamEnv) -> dict:
    """A copy of the MuJoCo C callback's counters (zeros under MJX)."""
    timing = getattr(env.physics, "timing", None)
    return dict(timing) if timing else {"seconds": 0.0, "pool_seconds": 0.0}


def _time_split(env: TeamEnv, before: dict, wall: float, per: int = 1) -> dict:
    """Seconds in the physics callback, on the pool, and the rest, per ``per`` calls."""
    if env.backend != "mujoco":
        return {}
    after = _physics_clock(env)
    spent = (after["seconds"] - before["seconds"]) / per
    pool = (after["pool_seconds"] - before["pool_seconds"]) / per
    return {
        "physics_s": spent,
        "pool_s": pool,
        "copy_s": spent - pool,
        "jax_s": wall - spent,
        "physics_fraction": spent / wall,
    }


def measure_env(env: TeamEnv, batch: int, steps: int, seed: int = 0, repeats: int = 2) -> dict:
    """Compile and run ``steps`` batched env steps; returns timings."""
    reset = jax.jit(jax.vmap(env.reset))

    def rollout(state, key):
        def body(state, key):
            action = jax.random.uniform(
                key, (batch, env.num_agents, env.action_size), minval=-1.0, maxval=1.0
            )
            state = jax.vmap(env.step)(state, action)
            return state, state.reward

        return jax.lax.scan(body, state, jax.random.split(key, steps))

    key_reset, key_run = jax.random.split(jax.random.PRNGKey(seed))
    keys = jax.random.split(key_reset, batch)
    t0 = time.perf_counter()
    reset_c = reset.lower(keys).compile()
    reset_compile = time.perf_counter() - t0
    state = jax.block_until_ready(reset_c(keys))

    run = jax.jit(rollout, donate_argnums=0)
    t0 = time.perf_counter()
    run_c = run.lower(state, key_run).compile()
    step_compile = time.perf_counter() - t0

    state, rewards = run_c(state, key_run)  # warm-up run
    jax.block_until_ready(rewards)
    best, split = float("inf"), {}
    for r in range(repeats):
        clock = _physics_clock(env)
        t0 = time.perf_counter()
        state, rewards = run_c(state, jax.random.fold_in(key_run, r))
        jax.block_until_ready(rewards)
        wall = time.perf_counter() - t0
        if wall < best:
            best, split = wall, _time_split(env, clock, wall)
    env_steps = batch * steps
    return {
        "backend": env.backend,
        "batch": batch,
        "steps": steps,
        "compile_reset_s": reset_compile,
        "compile_step_scan_s": step_compile,
        "run_s": best,
        "env_steps_per_s": env_steps / best,
        "physics_steps_per_s": env_steps * env.config.scene.n_substeps / best,
        "mean_reward": float(jp.mean(rewards)),
        "finite": bool(jp.all(jp.isfinite(rewards))),
        **split,
    }


def _reset_batch(env: TeamEnv, batch: int):
    """``batch`` fresh states, reset in one compiled call (run op by op, an MJX
    reset compiled some 270 small programs: 15 s of a 2-core machine)."""
    return jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), batch))


def measure_physics(env: TeamEnv, batch: int, steps: int, repeats: int = 2) -> dict:
    """The physics limit: the simulator alone on the same scene, fixed standing controls.

    ``steps`` control steps' worth (``n_substeps`` physics steps each); no
    targets, rewards, observations, terrain lookup or resets.  MJX: one
    ``lax.scan`` of ``mjx.step``.  MuJoCo C: the backend's thread pool called
    from Python with NumPy arrays, as the callback is, without JAX.
    """
    if env.backend == "mujoco":
        return _measure_pool(env, batch, steps, repeats)
    from quadteam.mjx_import import mjx

    n_sub = env.config.scene.n_substeps
    model = env.model_at(jp.int32(0), jp.int32(0))
    state = _reset_batch(env, batch)
    level = jp.zeros(batch, jp.int32)
    data = jax.vmap(env.physics.place_terrain)(state.data, level, level)

    step_batch = jax.vmap(lambda d: mjx.step(model, d))

    def run(data):
        def body(d, _):
            return step_batch(d), None

        data, _ = jax.lax.scan(body, data, None, length=steps * n_sub)
        return data

    run_j = jax.jit(run, donate_argnums=0)
    t0 = time.perf_counter()
    run_c = run_j.lower(data).compile()
    compile_s = time.perf_counter() - t0
    data = jax.block_until_ready(run_c(data))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        data = jax.block_until_ready(run_c(data))
        best = min(best, time.perf_counter() - t0)
    return {
        "backend": env.backend,
        "batch": batch,
        "steps": steps,
        "compile_s": compile_s,
        "run_s": best,
        "physics_steps_per_s": batch * steps * n_sub / best,
        "env_steps_per_s": batch * steps / best,
        "finite": bool(jp.all(jp.isfinite(data.qpos))),
    }


def _measure_pool(env: TeamEnv, batch: int, steps: int, repeats: int) -> dict:
    state = _reset_batch(env, batch)
    d = jax.device_get(state.data)
    args = [np.asarray(getattr(d, k)) for k in ("qpos", "qvel", "act", "ctrl", "qacc_warmstart")]
    time_, level, variant = np.asarray(d.time), np.zeros(batch, int), np.zeros(batch, int)
    pool = env.physics
    best = float("inf")
    for _ in range(repeats):
        qpos, qvel, act, ctrl, warm = args
        t0 = time.perf_counter()
        for _ in range(steps):
            qpos, qvel, act, warm, time_, _ = pool._host_step(
                qpos, qvel, act, ctrl, warm, time_, level, variant
            )
        best = min(best, time.perf_counter() - t0)
    n_sub = env.config.scene.n_substeps
    return {
        "backend": env.backend,
        "batch": batch,
        "steps": steps,
        "threads": pool.threads,
        "compile_s": 0.0,
        "run_s": best,
        "physics_steps_per_s": batch * steps * n_sub / best,
        "env_steps_per_s": batch * steps / best,
        "finite": bool(np.all(np.isfinite(qpos))),
    }


def measure_training(
    env: TeamEnv,
    layout: str,
    num_envs: int,
    unroll_length: int,
    num_minibatches: int = 4,
    iterations: int = 3,
    hidden: tuple[int, ...] = (128, 256, 256),
) -> dict:
    """Env steps/s of whole PPO iterations (rollout, GAE, 4 epochs of SGD)."""
    from quadteam.networks import NetworkConfig
    from quadteam.ppo.train import TrainConfig, make_train

    cfg = TrainConfig(
        layout=layout, num_envs=num_envs, unroll_length=unroll_length,
        num_minibatches=num_minibatches, num_iterations=iterations,
        network=NetworkConfig(hidden=hidden),
    )  # fmt: skip
    trainer = make_train(env, cfg)
    state = trainer.init(jax.random.PRNGKey(0))
    t0 = time.perf_counter()
    compiled = trainer.iteration.lower(state).compile()
    compile_s = time.perf_counter() - t0
    state, metrics = compiled(state)  # warm-up
    jax.block_until_ready(metrics)
    clock = _physics_clock(env)
    t0 = time.perf_counter()
    for _ in range(iterations):
        state, metrics = compiled(state)
    jax.block_until_ready(metrics)
    per_iteration = (time.perf_counter() - t0) / iterations
    return {
        "backend": env.backend,
        "layout": layout,
        "num_envs": num_envs,
        "unroll_length": unroll_length,
        "compile_iteration_s": compile_s,
        "iteration_s": per_iteration,
        "env_steps_per_s": cfg.env_steps_per_iteration / per_iteration,
        "finite": bool(jp.isfinite(metrics["loss/total"])),
        **_time_split(env, clock, per_iteration, per=iterations),
    }


def peak_memory_bytes() -> int | None:
    """Peak bytes in use on the first device, where the backend reports it."""
    stats = jax.devices()[0].memory_stats() or {}
    return stats.get("peak_bytes_in_use")


def measure_mujoco_c(env: TeamEnv, batch: int, steps: int, threads: int | None = None) -> dict:
    """MuJoCo C stepping the same scene on every CPU core (``mujoco.rollout``).

    The way the paper's simulator trains: ``batch`` independent rollouts of
    ``steps`` control steps, standing controls, split over ``threads``.
    """
    import mujoco
    from mujoco import rollout as mj_rollout

    threads = threads or physics.cpu_threads()
    model = env.mj_model
    env.use_terrain(0, 0)
    data = mujoco.MjData(model)
    data.qpos[:] = np.asarray(env._qpos0)
    data.ctrl[:] = 0.0
    data.ctrl[env.index.actuators.ravel()] = np.tile(np.asarray(env._standing), env.num_agents)
    mujoco.mj_forward(model, data)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, data, state0, spec)
    nstep = steps * env.config.scene.n_substeps
    initial = np.tile(state0, (batch, 1))
    control = np.tile(np.array(data.ctrl), (batch, 1, 1))
    datas = [mujoco.MjData(model) for _ in range(threads)]
    mj_rollout.rollout(model, datas, initial[:threads], control[:threads], nstep=2)  # warm-up
    t0 = time.perf_counter()
    out, _ = mj_rollout.rollout(model, datas, initial, control, nstep=nstep)
    elapsed = time.perf_counter() - t0
    return {
        "batch": batch,
        "steps": steps,
        "threads": threads,
        "run_s": elapsed,
        "physics_steps_per_s": batch * nstep / elapsed,
        "env_steps_per_s": batch * steps / elapsed,
        "finite": bool(np.all(np.isfinite(out))),
    }


def measure_deploy(path: Path, steps: int = 2000) -> dict:
    """The exported team without JAX (:mod:`quadteam.play`): its networks'
    control steps per second on one core for one observation per robot, and a
    whole episode of play (networks, MuJoCo C and the observation in NumPy)."""
    from quadteam import play

    try:
        rate = play.inference_rate(path, steps=steps, threads=1)
        s = play.play(path, episodes=1, progress=False)
    except (play.PlayError, OSError) as e:
        raise SystemExit(f"error: --deploy: {e}") from None
    return {
        "export_dir": s["export_dir"], "layout": s["layout"],
        "network_steps_per_s": rate["control_steps_per_s"], "network_threads": 1,
        "play_steps_per_s": s["control_steps"] / max(s["wall_s"], 1e-3),
        "play_wall_s": s["wall_s"],
    }  # fmt: skip


def machine() -> dict:
    dev = jax.devices()[0]
    return {
        "platform": dev.platform,
        "device": getattr(dev, "device_kind", str(dev)),
        "device_count": jax.device_count(),
        "jax": jax.__version__,
        "python": platform.python_version(),
        "host_cpus": physics.cpu_threads(),
    }


def _training_rows(
    env: TeamEnv, num_envs: int, unroll: int, minibatches: int, rows: list, save,
    layouts=None, brax: bool = True,
) -> None:  # fmt: skip
    """Appends one row per layout (default all) and brax's PPO to ``rows``,
    calling ``save`` after each."""
    from quadteam.brax_compat import measure_brax_ppo
    from quadteam.networks import LAYOUTS

    print(
        f"{'training':>15} {env.backend:>8} {env.config.name:>16} {'compile s':>9} "
        f"{'s/iteration':>11} {'env steps/s':>12} {'in physics':>10}"
    )
    for layout in LAYOUTS if layouts is None else layouts:
        r = measure_training(env, layout, num_envs, unroll, num_minibatches=minibatches)
        r["scenario"] = env.config.name
        rows.append(r)
        save()
        share = f"{r['physics_fraction']:>10.0%}" if "physics_fraction" in r else ""
        print(
            f"{layout:>15} {'':>8} {'':>16} {r['compile_iteration_s']:>9.1f} "
            f"{r['iteration_s']:>11.3f} {r['env_steps_per_s']:>12.0f} {share}",
            flush=True,
        )
    if not brax:
        return
    b = measure_brax_ppo(env, num_envs, unroll, num_minibatches=minibatches, iterations=12)
    b["layout"] = "brax stock PPO (one agent, 48 actions)"
    b["backend"] = env.backend
    b["scenario"] = env.config.name
    rows.append(b)
    save()
    print(
        f"{'brax ppo.train':>15} {'':>8} {'':>9} {'':>11} {b['env_steps_per_s']:>12.0f}",
        flush=True,
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--scenario", nargs="+", default=["straight"],
        help="scenarios to measure side by side (default straight); the first gets every "
        "training layout and brax's PPO, the others the decentralized layout",
    )  # fmt: skip
    p.add_argument(
        "--backend", nargs="+", choices=physics.BACKENDS, default=["auto"],
        help="physics backends to measure, in one run (default auto: mujoco on a CPU)",
    )  # fmt: skip
    p.add_argument("--batch", "--num-envs", dest="batch", type=int, nargs="+", default=[64],
                   help="environments stepped together (training's --num-envs)")  # fmt: skip
    p.add_argument("--steps", type=int, default=50, help="env steps per timed scan")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--out", type=Path, default=None, help="write the results as JSON")
    p.add_argument("--no-physics", action="store_true", help="skip the physics-limit rows")
    p.add_argument(
        "--training", type=int, default=0, metavar="NUM_ENVS",
        help="also time PPO iterations of the three layouts and brax's stock PPO",
    )  # fmt: skip
    p.add_argument(
        "--layouts", nargs="+", default=None, metavar="LAYOUT",
        help="--training's layouts (default: every layout and brax's PPO for the first "
        "scenario, the decentralized layout for the others); 'brax' names brax's PPO row",
    )  # fmt: skip
    p.add_argument("--unroll", type=int, default=25, help="unroll length of --training")
    p.add_argument("--minibatches", type=int, default=4, help="minibatches of --training")
    p.add_argument(
        "--mujoco-c", type=int, default=0, metavar="BATCH",
        help="also time MuJoCo C on all CPU cores for this many rollouts",
    )  # fmt: skip
    p.add_argument(
        "--deploy", type=Path, default=None, metavar="RUN_OR_EXPORT_DIR",
        help="also time the exported team (python -m train.export): onnxruntime on one "
        "core, batch 1, and quadteam.play's whole control step (networks, MuJoCo C, observation)",
    )  # fmt: skip
    return p


def main(argv: list[str] | None = None) -> dict:
    p = build_parser()
    args = p.parse_args(argv)
    _check_args(p, args)
    envs = {}
    try:
        for s in args.scenario:
            for b in dict.fromkeys(args.backend):
                env = make_env(s, backend=b)  # auto: resolved for the scene
                envs.setdefault((s, env.backend), env)  # auto and its choice: one row
    except ValueError as e:
        p.error(str(e))
    backends = list(dict.fromkeys(b for _, b in envs))
    info = machine()
    print(
        f"quadteam env benchmark: {', '.join(args.scenario)} on {info['device']} "
        f"({info['platform']}), physics: {', '.join(backends)}"
    )
    result = {"machine": info, "scenario": args.scenario[0], "scenarios": args.scenario,
              "env": [], "physics": []}  # fmt: skip

    def save() -> None:
        # After every row: a run cut short still leaves what it measured.
        result["peak_memory_bytes"] = peak_memory_bytes()
        if args.out:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(args.out, json.dumps(result, indent=2) + "\n")

    _cpu_rows(args, envs, result, save)
    _env_rows(args, envs, result, save)
    if args.training:
        result["training"] = []
        for (scenario, _), env in envs.items():
            layouts, brax = training_plan(args.layouts, scenario == args.scenario[0])
            _training_rows(
                env, args.training, args.unroll, args.minibatches, result["training"], save,
                layouts=layouts, brax=brax,
            )  # fmt: skip
    save()
    if args.out:
        print(f"wrote {args.out}")
    return result


def training_plan(named, first: bool) -> tuple:
    """(our layouts or None for all, whether brax's PPO row runs) of one scenario.

    Unnamed: the first scenario gets every layout and brax's row, the others the
    decentralized layout.  Named: those layouts, and brax's row where "brax" is
    among them (the first scenario only).
    """
    if named is None:
        return (None if first else ("decentralized",)), first
    return tuple(x for x in named if x != "brax"), first and "brax" in named


def _check_args(p: argparse.ArgumentParser, args) -> None:
    """Sizes and layouts the benchmark can run, or argparse's one-line error."""
    for b in args.batch:
        if b < 1:
            p.error(f"--batch {b}: must be at least 1")
    if args.steps < 1:
        p.error(f"--steps {args.steps}: must be at least 1")
    from quadteam.networks import LAYOUTS

    for layout in args.layouts or ():
        if layout not in (*LAYOUTS, "brax"):
            p.error(f"--layouts {layout}: unknown; choose from {', '.join(LAYOUTS)}, brax")


def _cpu_rows(args, envs: dict, result: dict, save) -> None:
    """The rows that take seconds of CPU and no compile: the exported team
    (``--deploy``) and MuJoCo C's open loop (``--mujoco-c``)."""
    if args.deploy is not None:
        result["deploy"] = d = measure_deploy(args.deploy)
        print(f"exported team ({d['layout']}): networks alone {d['network_steps_per_s']:.0f} "
              f"control steps/s on 1 core (batch 1); quadteam.play's whole step "
              f"{d['play_steps_per_s']:.0f} control steps/s (one episode)", flush=True)  # fmt: skip
        save()
    if args.mujoco_c:
        env = next(iter(envs.values()))
        c = measure_mujoco_c(env, args.mujoco_c, args.steps)
        result["mujoco_c"] = c
        print(
            f"MuJoCo C open loop (mujoco.rollout), {c['threads']} threads, {c['batch']} rollouts: "
            f"{c['env_steps_per_s']:.0f} env steps/s ({c['physics_steps_per_s']:.0f} physics)",
            flush=True,
        )
        save()


def _env_rows(args, envs: dict, result: dict, save) -> None:
    """One row per scenario, backend and batch: the env's step, and (unless
    ``--no-physics``) the physics' own limit beside it."""
    print(
        f"{'scenario':>16} {'backend':>8} {'batch':>6} {'compile reset s':>15} "
        f"{'compile step s':>14} {'env steps/s':>12} {'limit env steps/s':>17} "
        f"{'env/limit':>9} {'in physics':>10}"
    )
    for (scenario, backend), env in envs.items():
        for b in args.batch:
            r = {"scenario": scenario, **measure_env(env, b, args.steps, repeats=args.repeats)}
            result["env"].append(r)
            line = (
                f"{scenario:>16} {backend:>8} {b:>6} {r['compile_reset_s']:>15.1f} "
                f"{r['compile_step_scan_s']:>14.1f} {r['env_steps_per_s']:>12.0f}"
            )
            if not args.no_physics:
                lim = measure_physics(env, b, args.steps, repeats=args.repeats)
                lim["scenario"] = scenario
                result["physics"].append(lim)
                ratio = r["env_steps_per_s"] / lim["env_steps_per_s"]
                line += f" {lim['env_steps_per_s']:>17.0f} {ratio:>9.2f}"
            if "physics_fraction" in r:
                line += f" {r['physics_fraction']:>10.0%}"
            print(line, flush=True)
            save()


if __name__ == "__main__":
    main()
