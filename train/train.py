"""Train a team: ``python -m train.train --config cpu [--field value ...]``.

Every field of :class:`quadteam.ppo.train.TrainConfig` is a flag
(``--num_envs 64``, ``--layout centralized``); scenario fields are set with
``--env NAME=VALUE`` (``--env payload_mass=10 --env forward_speed=0.5,1.0``).
A config file (``train/configs/<name>.toml``) gives the starting values, and
may set ``time_limit_s`` (``--time-limit`` overrides it).
``--resume RUN_DIR`` continues a run from its latest checkpoint.  Ctrl-C
(SIGINT) or SIGTERM stops a run after its current iteration with a
checkpoint and says how to resume it (exit code 130 or 143).
``--distributed`` (with ``--coordinator``, ``--num-processes``,
``--process-id``; or under ``srun``) trains one run over several processes,
one per host (:mod:`quadteam.distributed`).
"""

from __future__ import annotations

if __name__ == "__main__":  # Ctrl-C while JAX loads: one line; --help before it loads
    from train import exit_quietly_while_starting

    exit_quietly_while_starting("train")

import dataclasses
import os
import signal
import sys
import time
import tomllib
from pathlib import Path

from quadteam import distributed, physics
from quadteam.config import load_scenario
from quadteam.env import shared_env

# Imported with the rest, not when training ends: a run of an hour must not
# read code edited while it trained (a mixed old and new module failed one).
from quadteam.evaluate import end_of_run, report
from quadteam.networks import NetworkConfig
from quadteam.ppo import runner
from quadteam.ppo.checkpoint import CheckpointError
from quadteam.ppo.train import RESUMABLE, TrainConfig
from train import restore_interrupts
from train.flags import KEEP_STD
from train.flags import train_parser as build_parser

CONFIG_DIR = Path(__file__).resolve().parent / "configs"


def _parse_value(text: str):
    """'1.5' -> 1.5, '0.5,1.0' -> (0.5, 1.0), 'true' -> True, else the string."""
    if "," in text:
        return tuple(_parse_value(t) for t in text.split(","))
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _join(args) -> None:
    """Joins a distributed run where one is asked for (before JAX computes)."""
    given = (args.coordinator, args.num_processes, args.process_id, args.heartbeat_timeout)
    if not distributed.wanted(args.distributed or any(g is not None for g in given)):
        return
    try:
        topo = distributed.initialize(*given)
    except (ValueError, RuntimeError) as e:
        raise SystemExit(f"error: {e}") from None
    print(topo.describe(), flush=True)


def _say(*args, **kwargs) -> None:
    """print, on the process that writes the run (all but one are quiet)."""
    if distributed.is_primary():
        print(*args, **kwargs)


# What a config file may hold: these top-level keys and three tables.
_CONFIG_KEYS = {"scenario", "time_limit_s", "final_eval_episodes", "backend", "run_dir",
                "init_from"}  # fmt: skip
_CONFIG_TABLES = {
    # "policy": layout's old name, still read (with a note).
    "train": {f.name for f in dataclasses.fields(TrainConfig) if f.name != "network"} | {"policy"},
    "network": {f.name for f in dataclasses.fields(NetworkConfig)},
    "env": None,  # scenario fields: checked by name when the scenario is built
}


def _read_config(name: str) -> dict:
    path = Path(name) if name.endswith(".toml") else CONFIG_DIR / f"{name}.toml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in CONFIG_DIR.glob("*.toml")))
        raise SystemExit(f"error: --config {name}: no such config file ({known}, or a .toml path)")
    try:
        with path.open("rb") as f:
            tree = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise SystemExit(f"error: --config {path}: not valid TOML: {e}") from None
    for key, value in tree.items():
        if key in _CONFIG_TABLES:
            allowed = _CONFIG_TABLES[key]
            if not isinstance(value, dict):
                raise SystemExit(f"error: --config {path}: [{key}] must be a table")
            unknown = sorted(set(value) - allowed) if allowed is not None else []
            if unknown:
                raise SystemExit(
                    f"error: --config {path}: [{key}] has no field {', '.join(unknown)} "
                    f"(known: {', '.join(sorted(allowed))})"
                )
        elif key not in _CONFIG_KEYS:
            raise SystemExit(
                f"error: --config {path}: unknown key {key!r} (top-level keys: "
                f"{', '.join(sorted(_CONFIG_KEYS))}; tables: {', '.join(_CONFIG_TABLES)})"
            )
    return tree


def _hidden(text: str) -> tuple[int, ...]:
    """'128,256,256' -> (128, 256, 256), or a ValueError naming the flag."""
    try:
        return tuple(int(h) for h in text.split(","))
    except ValueError:
        raise ValueError(f"--hidden {text!r}: expected layer widths such as 128,256,256") from None


def _resume_overrides(args, train_cfg: TrainConfig) -> dict:
    """The TrainConfig flags given with --resume, checked against what may change."""
    given = {
        f.name: getattr(args, f.name)
        for f in dataclasses.fields(TrainConfig)
        if f.name != "network" and getattr(args, f.name) is not None
    }
    fixed = {
        "--env": args.env, "--payload-mass": args.payload_mass, "--scenario": args.scenario,
        "--config": args.config,
        "--hidden": args.hidden, "--init-std": args.init_std,
    }  # fmt: skip
    if args.init_from is not None:
        raise ValueError(
            "--init-from starts a new run from another run's policy; --resume continues "
            "this run from its own checkpoint (use one of them)"
        )
    for flag, value in fixed.items():
        if value:
            raise ValueError(
                f"{flag} cannot change on --resume: the run's config.json fixes the scenario "
                "and the networks; start a new run (--run-dir) to change them"
            )
    for name, value in given.items():
        if name not in RESUMABLE and value != getattr(train_cfg, name):
            raise ValueError(
                f"--{name} {value} cannot change on --resume (the run has "
                f"{name}={getattr(train_cfg, name)!r}: its checkpoint holds state of that "
                "setting); start a new run to change it"
            )
    return given


def _time_limit(value):
    """A run's time limit in seconds (None: none), or ValueError naming it."""
    if value is not None and not (isinstance(value, int | float) and value >= 0):
        raise ValueError(f"time_limit_s={value!r} must be a number of seconds >= 0")
    return value


# What a run can end in that is the user's to fix: one line each, no traceback.
RUN_ERRORS = (
    FileExistsError, CheckpointError, runner.TrainingDiverged, runner.RunDirInUse,
    runner.WarmStartMismatch, runner.MetricsUnreadable, runner.RunStorageError,
    runner.NothingToResume, runner.ProcessLost, runner.ProcessFailed,
)  # fmt: skip


def _ceiling_note(run_dir: Path, old: TrainConfig, new: TrainConfig) -> tuple[str, ...]:
    """A resume's note where it moves the noise schedule's ceiling at the
    checkpoint's iteration (the schedule is a fraction of num_iterations)."""
    from quadteam.ppo.train import std_ceiling

    done = runner.latest_intact_checkpoint(run_dir) or 0
    before, after = (float(std_ceiling(done, c)) for c in (old, new))
    if before == after or not (new.std_anneal_to or old.std_anneal_to):
        return ()
    show = lambda x: "none" if x == float("inf") else f"{x:.3g}"  # noqa: E731
    return (f"resume: the std's ceiling at iteration {done} moves from {show(before)} to "
            f"{show(after)} (the noise schedule is a fraction of num_iterations)",)  # fmt: skip


def _exit_now_if_main(message: str) -> None:
    """As a command: print ``message`` and exit 1 at once.  After a failed
    checkpoint write orbax's writer threads still hold callbacks that, run at
    the interpreter's normal shutdown, print dozens of tracebacks about a
    closed event loop; every file of the run is already closed by now."""
    if __name__ != "__main__":
        return
    from quadteam.ppo import checkpoint

    sys.stdout.flush()
    os.write(checkpoint.REAL_STDERR or 2, (message + "\n").encode())
    os._exit(1)


def _final_eval_episodes(value) -> int:
    """The end-of-run evaluation's episodes (0: none), or ValueError naming it."""
    if value is None:
        return 0
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f"final_eval_episodes={value!r} must be a whole number of episodes >= 0")
    return value


def _final_eval(run_dir: Path, episodes: int) -> None:
    """The run's own verdict: its mean policy over drawn starts, a few lines printed."""
    if episodes <= 0:
        return
    print(f"evaluating the mean policy: {episodes} drawn starts at each end and the middle "
          "of the command range, MuJoCo C (Ctrl-C skips)", flush=True)  # fmt: skip
    again = (f"{runner.python_command()} -m train.evaluate {run_dir} --episodes {episodes} "
             "--seed 1")  # fmt: skip
    try:
        summaries = end_of_run(run_dir, episodes=episodes)
    except KeyboardInterrupt:
        print(f"evaluation skipped; run it with: {again}", file=sys.stderr, flush=True)
        return
    except (ValueError, OSError) as e:  # the training is kept whatever the evaluation met
        print(f"warning: the end-of-run evaluation failed ({e}); the run is complete; "
              f"evaluate it with: {again}", file=sys.stderr, flush=True)  # fmt: skip
        return
    for line in report(summaries):
        print(line, flush=True)


def _run(
    env, cfg, run_dir: Path, resume: bool, args, time_limit=None, init=None, final_eval=0,
    notes=(),
) -> dict:  # fmt: skip
    try:
        last = runner.train(
            env, cfg, run_dir, resume=resume, progress=not args.no_progress,
            time_limit_s=time_limit, init_from=init, notes=notes,
            run_info={"final_eval_episodes": final_eval},
        )  # fmt: skip
    except runner.RunStorageError as e:
        _exit_now_if_main(f"error: {e}")
        raise SystemExit(f"error: {e}") from None
    except RUN_ERRORS as e:
        raise SystemExit(f"error: {e}") from None
    except runner.RunFinished as e:
        _say(str(e), flush=True)
        return {}
    except runner.TrainingInterrupted as e:
        _say(str(e), file=sys.stderr, flush=True)
        if not e.abandoned:  # an agreed stop: every process reaches the parting
            _leave_distributed()
        if (not e.abandoned and e.signum == signal.SIGINT  # SIGTERM: asked to end, so end
                and distributed.is_primary()):  # fmt: skip
            _final_eval(run_dir, final_eval)
        raise SystemExit(e.exit_code) from None
    _leave_distributed()
    if not distributed.is_primary():
        return last
    if last:  # a resume that trained nothing returned early
        print(
            f"done: {_count(last.get('iteration'), 'iteration')}, {last.get('env_steps')} env "
            "steps, "
            f"return {last.get('episode/return', float('nan')):.3f}, "
            f"{last.get('perf/steps_per_s', 0):.0f} env steps/s, "
            f"compile {last.get('perf/compile_s', 0):.1f} s; run directory {run_dir}",
            flush=True,
        )
    _final_eval(run_dir, final_eval)
    return last


def _check_same_run(env, cfg: TrainConfig, time_limit) -> None:
    """Every process trains the same thing, to the same limit (one line if not)."""
    _before_training(distributed.check_same, "the run's config",
                     repr((env.config, cfg, time_limit)))  # fmt: skip


def _before_training(collective, *args):
    """A collective before training (every process calls it); a disagreement or
    a peer gone is one line."""
    import jax

    try:
        return collective(*args)
    except (jax.errors.JaxRuntimeError, ValueError) as e:
        if not distributed.collective_failed(e):
            raise
        raise SystemExit(f"error: {runner.peer_gone(e)}; nothing was trained") from None
    except RuntimeError as e:
        raise SystemExit(f"error: {e}") from None


def _leave_distributed() -> None:
    """The processes part once training is over: process 0 evaluates alone."""
    if distributed.is_multiprocess():
        import jax

        jax.distributed.shutdown()


def main(argv: list[str] | None = None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    restore_interrupts()  # past the imports, Ctrl-C is KeyboardInterrupt again
    args = build_parser().parse_args(argv)
    _join(args)
    if args.resume is not None:
        return _resume(args)
    try:
        file_cfg = _read_config(args.config or "cpu")
        scenario = args.scenario or file_cfg.get("scenario", "straight")
        train_cfg = _train_config(args, file_cfg)
        time_limit = _time_limit(
            args.time_limit if args.time_limit is not None else file_cfg.get("time_limit_s")
        )
        final_eval = _final_eval_episodes(
            args.final_eval if args.final_eval is not None else file_cfg.get("final_eval_episodes")
        )
        overrides, auto = _env_overrides(args, file_cfg)
        env = shared_env(load_scenario(scenario, **overrides))
        runner.check_layout_reads(env.config.observation, train_cfg.layout)
        init = None
        init_from = args.init_from or file_cfg.get("init_from")  # the config's: a chain
        if init_from is not None:
            init = runner.WarmStart.of(init_from, reset_std=_reset_std(args, file_cfg))
    except (ValueError, TypeError, FileNotFoundError) as e:
        raise SystemExit(f"error: {e}") from None
    _check_same_run(env, train_cfg, time_limit)

    run_dir = (
        args.run_dir
        or (Path(file_cfg["run_dir"]) if file_cfg.get("run_dir") else None)
        or Path("runs") / f"{scenario}-{train_cfg.layout}-{time.strftime('%Y%m%d-%H%M%S')}"
    )
    run_dir = Path(_before_training(distributed.broadcast_text, str(run_dir)))  # 0's clock
    how = f", by auto: {physics.auto_reason(env.backend, env.config.flat)}" if auto else ""
    _say(f"run directory: {run_dir} (physics: {env.backend}{how})", flush=True)
    if time_limit is not None:
        _say(
            f"time limit: {time_limit:.0f} s of training (from the end of the first "
            "iteration: compiling and Warp's kernel builds excluded)",
            flush=True,
        )
    return _run(env, train_cfg, run_dir, False, args, time_limit, init, final_eval)


def _count(n, what: str) -> str:
    """``1 iteration``, ``2 iterations``."""
    return f"{n} {what}{'' if n == 1 else 's'}"


def _resume(args) -> dict:
    """``--resume RUN``: the run's own config with what may change on resume."""
    try:
        scenario_cfg, train_cfg = runner.load_config(args.resume)
        overrides = _resume_overrides(args, train_cfg)
        changed = {k: v for k, v in overrides.items() if v != getattr(train_cfg, k)}
        old_cfg, train_cfg = train_cfg, dataclasses.replace(train_cfg, **overrides)
        try:  # refused before anything is built or rewritten (runner.train checks again)
            # The lock is process 0's alone, and in a distributed run its claim in
            # runner.train is agreed on by all: there a taken run stops every process.
            runner.check_resume(args.resume, train_cfg,
                                check_lock=not distributed.is_multiprocess())  # fmt: skip
        except runner.RunFinished as e:
            _say(str(e), flush=True)
            return {}
        except (runner.NothingToResume, runner.MetricsUnreadable, runner.RunDirInUse,
                runner.RunStorageError) as e:  # fmt: skip
            raise SystemExit(f"error: {e}") from None
        # Said once config.json records them (runner.save_config).
        notes = tuple(f"resume: {k} changes to {v!r}" for k, v in changed.items())
        notes += _ceiling_note(args.resume, old_cfg, train_cfg)
        if args.backend is not None:  # the physics may change on resume (sim-to-sim)
            physics.check_backend(args.backend)  # auto: resolved by the environment
            scenario_cfg = dataclasses.replace(scenario_cfg, backend=args.backend)
        env = shared_env(scenario_cfg)
        # The evaluation the run was started with, unless --final-eval says otherwise.
        final_eval = _final_eval_episodes(
            args.final_eval if args.final_eval is not None
            else runner.load_run_info(args.resume).get("final_eval_episodes", 0)
        )  # fmt: skip
        time_limit = _time_limit(args.time_limit)
        _check_same_run(env, train_cfg, time_limit)
        # Inside the try, as before the split: what training refuses is one line.
        return _run(env, train_cfg, args.resume, True, args, time_limit,
                    final_eval=final_eval, notes=notes)  # fmt: skip
    except (ValueError, TypeError, FileNotFoundError) as e:
        raise SystemExit(f"error: {e}") from None


def _env_overrides(args, file_cfg: dict) -> tuple[dict, bool]:
    """The scenario's overrides: the config file's ``[env]``, then ``--env`` and
    ``--payload-mass``; ``backend`` as given (``auto`` is resolved by the
    environment, and config.json says which physics trained the run); and
    whether the physics was left to ``auto``."""
    env_overrides = dict(file_cfg.get("env", {}))
    for item in args.env:
        if "=" not in item:
            raise SystemExit(f"error: --env {item!r}: expected NAME=VALUE")
        name, value = item.split("=", 1)
        env_overrides[name.strip()] = _parse_value(value.strip())
    if args.payload_mass is not None:  # over the config file's; beside --env, one of them
        if any(item.split("=", 1)[0].strip() == "payload_mass" for item in args.env):
            raise SystemExit("error: --payload-mass and --env payload_mass=... name the "
                             "same quantity: give one")  # fmt: skip
        env_overrides["payload_mass"] = args.payload_mass
    given = [b for b in (args.backend, env_overrides.pop("backend", None),
                         file_cfg.get("backend")) if b is not None]  # fmt: skip
    for b in given:  # each spelling is checked, the first one wins
        physics.check_backend(b)
    # auto is resolved by the environment, which knows whether its scene is
    # flat (physics.resolve_backend); its config.json names what ran.
    env_overrides["backend"] = given[0] if given else "auto"
    return env_overrides, env_overrides["backend"] == "auto"


def _train_config(args, file_cfg: dict) -> TrainConfig:
    """The config file's ``[train]`` and ``[network]`` tables under the flags."""
    fields = dict(file_cfg.get("train", {}))
    if "policy" in fields and "layout" not in fields:
        print("note: [train] policy is now layout", file=sys.stderr, flush=True)
        fields["layout"] = fields.pop("policy")
    for f in dataclasses.fields(TrainConfig):
        if f.name != "network" and getattr(args, f.name) is not None:
            fields[f.name] = getattr(args, f.name)
    net = dict(file_cfg.get("network", {}))
    if args.hidden:
        net["hidden"] = _hidden(args.hidden)
    if "hidden" in net:
        net["hidden"] = tuple(net["hidden"])
    if args.init_std == KEEP_STD:
        if not (args.init_from or file_cfg.get("init_from")):
            raise ValueError("--init-std keep keeps a warm start's loaded std: give --init-from")
        net.pop("init_std", None)  # the loaded policy's std, not the config file's
    elif args.init_std is not None:
        net["init_std"] = args.init_std
    return TrainConfig(**fields, network=NetworkConfig(**net))


def _reset_std(args, file_cfg: dict) -> float | None:
    """The std a warm start's loaded policy is reset to: ``--init-std``, else the
    config file's ``[network] init_std`` (None: the loaded policy keeps its own, as
    ``--init-std keep`` asks whatever the file says)."""
    if args.init_std == KEEP_STD:
        return None
    if args.init_std is not None:
        return args.init_std
    return file_cfg.get("network", {}).get("init_std")


if __name__ == "__main__":
    from quadteam.ppo import checkpoint as _checkpoint

    _checkpoint.KEEP_QUIET_AFTER_FAILURE = True  # see _exit_now_if_main
    try:
        main(sys.argv[1:])
    except BaseException as e:
        interrupted = isinstance(e, KeyboardInterrupt)
        if interrupted:  # Ctrl-C before the run owns its directory (building the env)
            print("interrupted before training started: nothing was trained", file=sys.stderr)
            e = SystemExit(130)
        if not distributed.is_multiprocess():
            if interrupted:
                raise e from None
            raise
        # One of several processes ends in an error: at once, not through the
        # interpreter's exit, whose shutdown barrier would wait minutes for
        # processes that wait on this one; its silence ends them
        # (--heartbeat-timeout).
        import traceback

        code = e.code if isinstance(e, SystemExit) else 1
        if isinstance(e, SystemExit) and isinstance(code, str):
            print(code, file=sys.stderr)
            code = 1
        elif not isinstance(e, SystemExit):
            traceback.print_exc()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code or 0)
