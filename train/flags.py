"""Every CLI's flags, built without JAX or MuJoCo.

``train.train``, ``train.evaluate``, ``train.sweep`` and ``train.compare``
take their parsers from here, and each answers ``--help`` from here before
it imports the rest (:func:`train.exit_quietly_while_starting`), so that
help does not wait the seconds JAX and MuJoCo take to load.  What the
parsers offer comes from :mod:`quadteam.choices` and the config dataclasses
of :mod:`quadteam.train_config`, which import neither.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import re
import sys
from pathlib import Path

from quadteam.choices import BACKENDS, EVAL_JOINT_NOISE, LAYOUTS, parse_bool, scenario_names
from quadteam.train_config import TrainConfig

KEEP_STD = "keep"  # --init-std keep: a warm start keeps its loaded policy's std


def _std_or_keep(text: str) -> float | str:
    """``--init-std``: a number, or ``keep`` (a warm start keeps its loaded std)."""
    if text == KEEP_STD:
        return KEEP_STD
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is neither a number nor '{KEEP_STD}'") from None


def _description(cli: str) -> str:
    """The first line of ``train/<cli>.py``'s docstring, read without importing it."""
    text = (Path(__file__).resolve().parent / f"{cli}.py").read_text()
    return (ast.get_docstring(ast.parse(text)) or "").splitlines()[0]


def _bool_flag(text: str) -> bool:
    try:
        return parse_bool(text)
    except ValueError as e:  # argparse prefixes the flag's name
        raise argparse.ArgumentTypeError(str(e)) from None


def _flag_type(field: dataclasses.Field):
    if field.type in ("bool", bool):
        return _bool_flag
    return {"int": int, "float": float, "str": str}.get(str(field.type), str)


_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def attach_negative_numbers(argv: list[str]) -> list[str]:
    """``--learning_rate -1e-3`` -> ``--learning_rate=-1e-3``.

    argparse reads ``-1e-3`` as an option (its negative-number pattern has no
    exponent) and reports a missing value; attached, the value reaches the
    config check, which says what is wrong with it.
    """
    out: list[str] = []
    for tok in argv:
        if out and out[-1].startswith("--") and "=" not in out[-1] and _NUMBER.match(tok):
            out[-1] = f"{out[-1]}={tok}"
        else:
            out.append(tok)
    return out


class _TrainParser(argparse.ArgumentParser):
    """train.train's parser: a negative number after a flag is attached to it first."""

    def parse_known_args(self, args=None, namespace=None):
        args = sys.argv[1:] if args is None else list(args)
        return super().parse_known_args(attach_negative_numbers(args), namespace)


def train_parser() -> argparse.ArgumentParser:
    p = _TrainParser(prog="python -m train.train", description=_description("train"))
    p.add_argument(
        "--config", default=None, help="train/configs/<name>.toml or a path (default: cpu)"
    )
    p.add_argument("--scenario", default=None,
                   help=f"envs/scenarios/<name>.toml: {', '.join(scenario_names())} (default: the "
                   "config file's, else straight)")  # fmt: skip
    p.add_argument("--run-dir", type=Path, default=None, help="default runs/<scenario>-<time>")
    p.add_argument("--resume", type=Path, default=None, help="continue this run directory")
    p.add_argument(
        "--init-from", type=Path, default=None, metavar="RUN_DIR|POLICY.npz",
        help="fine-tune: start from another run's whole actor-critic: policy and observation "
        "statistics from its policy.npz, the critic and Adam's moments from the checkpoint of "
        "the same iteration where it is kept (else they start fresh, and it says so); the "
        "environments start fresh.  With --init-std the loaded policy's std is reset to that "
        "value",
    )  # fmt: skip
    p.add_argument("--env", action="append", default=[], metavar="NAME=VALUE",
                   help="override a scenario field, dotted for a table (payload_mass=10, "
                   "terrain.variants=100, weights.yaw_align=0.1); repeatable")  # fmt: skip
    p.add_argument(
        "--backend", choices=BACKENDS, default=None,
        help="physics: mjx, mjx-warp (MJX through Warp), mujoco (MuJoCo C on "
        "every core) or auto (the default: mujoco on a CPU; on one GPU mjx-warp where Warp is "
        "installed, else mjx)",
    )  # fmt: skip
    p.add_argument("--hidden", default=None, help="network widths, e.g. 128,256,256")
    p.add_argument(
        "--init-std", type=_std_or_keep, default=None, metavar="STD|keep",
        help="initial standard deviation of the Gaussian policy (NetworkConfig.init_std); "
        "with --init-from, the loaded policy's std is reset to it (so is a config file's "
        "[network] init_std); 'keep': the loaded policy keeps its own, whatever the config "
        "file says",
    )  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--final-eval", type=int, default=None, metavar="EPISODES",
        help="when training ends or is stopped, evaluate the mean policy on MuJoCo C over "
        "this many drawn starts at the low end, middle and high end of the command range "
        "(summaries in RUN/eval/); 0: none (default: the config file's final_eval_episodes, "
        "else 0; on --resume, what the run was started with)",
    )  # fmt: skip
    p.add_argument(
        "--time-limit", type=float, default=None, metavar="SECONDS",
        help="stop (checkpointed) after the iteration that passes this much training time",
    )  # fmt: skip
    p.add_argument(
        "--payload-mass", type=float, default=None, metavar="KG",
        help="the payload's mass (the same as --env payload_mass=KG)",
    )  # fmt: skip
    _add_train_fields(p)
    _add_distributed(p)
    return p


def _add_train_fields(p: argparse.ArgumentParser) -> None:
    """A flag for each ``TrainConfig`` field."""
    # One spelling for every CLI's flags: words joined by hyphens
    # (--num-envs, as evaluate's --payload-mass); the field's own name
    # (--num_envs) is read too.
    for f in dataclasses.fields(TrainConfig):
        if f.name == "network":
            continue
        names = dict.fromkeys([f"--{f.name.replace('_', '-')}", f"--{f.name}"])
        extra = {"layout": f": one of {', '.join(LAYOUTS)}"}.get(f.name, "")
        p.add_argument(*names, dest=f.name, type=_flag_type(f), default=None,
                       help=f"(TrainConfig.{f.name}){extra}")  # fmt: skip
    p.add_argument(
        "--policy", dest="layout", action=_Renamed, default=None, help="old name of --layout"
    )


def _add_distributed(p: argparse.ArgumentParser) -> None:
    """The flags of a run of several processes."""
    d = p.add_argument_group(
        "several processes (one per host)",
        "start the same command on every host; process 0 writes the run.  Without these flags "
        "a run is distributed where JAX_COORDINATOR_ADDRESS is set or under srun with several "
        "tasks (SLURM's variables give the rest)",
    )  # fmt: skip
    d.add_argument("--distributed", action="store_true",
                   help="join a run of several processes (jax.distributed)")  # fmt: skip
    d.add_argument(
        "--coordinator",
        default=None,
        metavar="HOST:PORT",
        help="process 0's address (default: JAX_COORDINATOR_ADDRESS or the cluster's)",
    )
    d.add_argument("--num-processes", type=int, default=None, metavar="N")
    d.add_argument("--process-id", type=int, default=None, metavar="I", help="0 to N-1")
    d.add_argument(
        "--heartbeat-timeout", type=int, default=None, metavar="SECONDS",
        help="how long the others wait on a silent process before they stop (JAX's default: 100)",
    )  # fmt: skip


class _Renamed(argparse.Action):
    """An old flag name that still works and says the new one."""

    said: set[str] = set()  # once a process, though the command line is parsed twice

    def __call__(self, parser, namespace, values, option_string=None):
        if option_string not in self.said:
            self.said.add(option_string)
            print(f"note: {option_string} is now --{self.dest}", file=sys.stderr, flush=True)
        setattr(namespace, self.dest, values)


def add_rollout_args(p: argparse.ArgumentParser) -> None:
    """How each evaluation rolls out, the same flags for evaluate, sweep and compare:
    ``--episodes``, ``--seed``, ``--backend``, ``--stochastic``, ``--joint-noise``."""
    p.add_argument("--episodes", type=int, default=16)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--stochastic", action="store_true",
        help="sample the policy's noise as in training (default: act with its mean)",
    )  # fmt: skip
    p.add_argument(
        "--backend", choices=BACKENDS, default="auto",
        help="physics to evaluate under, whichever trained the policy (default auto)",
    )  # fmt: skip
    p.add_argument(
        "--joint-noise", type=float, default=EVAL_JOINT_NOISE, metavar="RAD",
        help="joint-angle noise at each episode's start, so that a deterministic "
        "policy's episodes differ (default %(default)s; 0: one episode repeated)",
    )  # fmt: skip
    p.add_argument(
        "--push-speed", type=float, default=0.0, metavar="M_PER_S",
        help="kick the payload horizontally by this speed every --push-every seconds (default 0)",
    )  # fmt: skip
    p.add_argument("--push-every", type=float, default=3.0, metavar="S")
    p.add_argument(
        "--obs-noise", type=float, default=0.0, metavar="SCALE",
        help="sensor noise, this multiple of legged_gym's noise scales (default 0: exact)",
    )  # fmt: skip
    p.add_argument(
        "--ground-friction", type=float, default=None, metavar="MU",
        help="terrain-foot sliding friction (default: the scene's, 0.7)",
    )  # fmt: skip
    p.add_argument(
        "--payload-com-offset", type=float, default=0.0, metavar="M",
        help="move the payload's centre of mass this far along its x axis (default 0)",
    )  # fmt: skip
    p.add_argument(
        "--payload-size", type=float, nargs=2, default=None, metavar=("X", "Y"),
        help="payload length and width in metres (default: the run's)",
    )  # fmt: skip
    p.add_argument(
        "--action-delay", type=int, default=None, metavar="STEPS",
        help="control steps between the policy's action and the controller (default: the "
        "run's own, 0 unless it trained with a latency)",
    )  # fmt: skip


def evaluate_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m train.evaluate", description=_description("evaluate")
    )
    p.add_argument("run_dir", type=Path)
    p.add_argument(
        "--scenario",
        default=None,
        help="evaluate in another scenario's world and command (default: the run's)",
    )
    p.add_argument(
        "--payload-mass",
        type=float,
        default=None,
        metavar="KG",
        help="the payload's mass (default: the run's)",
    )
    p.add_argument("--speed", type=float, default=None, help="commanded forward speed (m/s)")
    p.add_argument("--yaw-rate", type=float, default=None, help="commanded yaw rate (rad/s)")
    p.add_argument("--level", type=int, default=None, help="terrain level (zScale / 0.05)")
    p.add_argument(
        "--num-agents", type=int, default=None, metavar="N",
        help="robots in the team (default: the run's; another N needs a policy trained with "
        "--env observation=local --layout pooled)",
    )  # fmt: skip
    p.add_argument(
        "--terrain-seed", type=int, default=None, metavar="N",
        help="draw the terrain stack from seed N (default: the run's own, the terrain it "
        "trained on); another seed tests terrain the policy never saw",
    )  # fmt: skip
    p.add_argument("--no-video", action="store_true")
    p.add_argument(
        "--out", type=Path, default=None, metavar="DIR",
        help="write the summary, trajectory and video here (default RUN_DIR/eval; for a run "
        "committed under results/, runs/results/RUN/eval, so its tracked summaries change "
        "only when --out names them)",
    )  # fmt: skip
    p.add_argument("--json", action="store_true", help="print the whole summary as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (the video's)")
    add_rollout_args(p)
    return p


def sweep_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m train.sweep", description=_description("sweep"))
    p.add_argument("run_dir", type=Path)
    # The grid's quantities under train.evaluate's names (--payload-mass,
    # --speed, --yaw-rate), each taking a list here; the old plural names are
    # read too.
    p.add_argument(
        "--payload-mass",
        "--masses",
        dest="masses",
        type=float,
        nargs="+",
        default=None,
        metavar="KG",
        help="payload masses (default 8)",
    )
    p.add_argument(
        "--speed", "--speeds", dest="speeds", type=float, nargs="+", default=None,
        metavar="M_PER_S", help="commanded forward speeds (default: the trained range's middle)",
    )  # fmt: skip
    p.add_argument("--yaw-rate", "--yaw-rates", dest="yaw_rates", type=float, nargs="+",
                   default=None, metavar="RAD_PER_S")  # fmt: skip
    p.add_argument(
        "--num-agents", dest="num_agents", type=int, nargs="+", default=None, metavar="N",
        help="team sizes (default: the run's; others need a policy trained with "
        "--env observation=local --layout pooled)",
    )  # fmt: skip
    p.add_argument(
        "--mass-per-robot", type=float, default=None, metavar="KG",
        help="instead of --payload-mass: each team's payload is KG x its size (2: 8 kg for four)",
    )  # fmt: skip
    p.add_argument(
        "--scenario",
        default=None,
        help="evaluate in another scenario's world and command (default: the run's)",
    )
    p.add_argument("--level", type=int, default=None, help="terrain level (zScale / 0.05)")
    p.add_argument("--name", default="sweep", help="file stem under RUN_DIR/sweep/")
    p.add_argument(
        "--out", type=Path, default=None, metavar="DIR",
        help="write the table (DIR/sweep/) and evaluations (DIR/eval/) here, not in RUN_DIR "
        "(for a run committed under results/, the default is runs/results/RUN)",
    )  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no line per evaluated cell")
    add_rollout_args(p)
    return p


def compare_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m train.compare", description=_description("compare"))
    p.add_argument("run_dirs", type=Path, nargs="+")
    p.add_argument("--out", type=Path, required=True,
                   help="file stem of the table and figure (OUT.csv, OUT.png, ...); a folder "
                        "that exists: its comparison.csv, comparison.png, ...")  # fmt: skip
    p.add_argument("--payload-mass", type=float, default=8.0)
    p.add_argument("--speed", type=float, default=0.75, help="commanded forward speed (m/s)")
    p.add_argument("--scenario", default=None)
    p.add_argument("--no-progress", action="store_true", help="no line per evaluated run")
    add_rollout_args(p)
    return p


PARSERS = {"train": train_parser, "evaluate": evaluate_parser, "sweep": sweep_parser,
           "compare": compare_parser}  # fmt: skip
