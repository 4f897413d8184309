"""One flag vocabulary: the same quantity has the same name in every command."""

from quadteam import benchmark, play
from train import evaluate, sweep
from train import train as train_cli


def test_every_training_flag_has_the_hyphenated_name_and_keeps_the_fields_own():
    p = train_cli.build_parser()
    for hyphen, field in (("--num-envs", "--num_envs"), ("--learning-rate", "--learning_rate"),
                          ("--std-anneal-to", "--std_anneal_to")):  # fmt: skip
        a, b = p.parse_args([hyphen, "7"]), p.parse_args([field, "7"])
        dest = field[2:]
        assert getattr(a, dest) == getattr(b, dest) == (7 if dest == "num_envs" else 7.0)


def test_a_quantity_is_spelled_alike_in_train_evaluate_sweep_play_and_bench():
    assert train_cli.build_parser().parse_args(["--payload-mass", "20"]).payload_mass == 20.0
    assert evaluate.build_parser().parse_args(["run", "--payload-mass", "20"]).payload_mass == 20.0
    assert play.build_parser().parse_args(["run", "--payload-mass", "20"]).payload_mass == 20.0
    grid = sweep.build_parser().parse_args(["run", "--payload-mass", "5", "20", "--speed", "0.5",
                                            "--yaw-rate", "-0.2"])  # fmt: skip
    assert (grid.masses, grid.speeds, grid.yaw_rates) == ([5.0, 20.0], [0.5], [-0.2])
    old = sweep.build_parser().parse_args(["run", "--masses", "5", "20", "--speeds", "0.5"])
    assert (old.masses, old.speeds) == ([5.0, 20.0], [0.5])
    for name in ("--episodes", "--seed", "--joint-noise", "--action-delay"):
        for parser in (evaluate.build_parser(), sweep.build_parser()):
            assert name in parser._option_string_actions, (name, parser.prog)


def test_the_benchmark_names_its_batch_as_training_does():
    p = benchmark.build_parser()
    assert p.parse_args(["--num-envs", "256", "512"]).batch == [256, 512]
    assert p.parse_args(["--batch", "256"]).batch == [256]


def test_every_long_command_takes_no_progress():
    from train import compare

    for parser in (train_cli.build_parser(), evaluate.build_parser(), sweep.build_parser(),
                   compare.build_parser(), play.build_parser()):  # fmt: skip
        assert "--no-progress" in parser._option_string_actions, parser.prog


def test_help_answers_before_jax_or_mujoco_loads(monkeypatch):
    """`python -m train.X --help` prints the same help from train/flags.py and
    exits 0 without importing JAX, MuJoCo or flax (they take seconds)."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    code = (
        "import json, runpy, sys\n"
        "sys.argv = [sys.argv[1], '--help']\n"
        "try:\n"
        "    runpy.run_module(sys.argv[0], run_name='__main__', alter_sys=True)\n"
        "except SystemExit as e:\n"
        "    code = e.code\n"
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] in "
        "('jax', 'jaxlib', 'mujoco', 'mujoco_warp', 'warp', 'flax', 'optax', 'orbax', 'brax'))\n"
        "print(json.dumps([code, heavy]))\n"
    )
    monkeypatch.setenv("COLUMNS", "80")  # argparse wraps at the terminal's width
    env = {**os.environ, "PYTHONPATH": str(root), "COLUMNS": "80"}
    from train import compare

    clis = {"train.train": train_cli, "train.evaluate": evaluate, "train.sweep": sweep,
            "train.compare": compare}  # fmt: skip
    for cli, module in clis.items():
        parser = module.build_parser
        r = subprocess.run([sys.executable, "-c", code, cli], capture_output=True, text=True,
                           env=env, cwd=root)  # fmt: skip
        *text, last = r.stdout.strip().splitlines()
        assert json.loads(last) == [0, []], (cli, r.stderr[-2000:])
        assert "\n".join(text) == parser().format_help().strip(), cli


def test_a_mistyped_flag_is_refused_before_jax_or_mujoco_loads():
    """An unknown flag, or a value of the wrong type, gets argparse's line and
    exit 2 from train/flags.py's parser, before the seconds-long imports; a
    good command line passes through (it is parsed again once started)."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    code = (
        "import json, runpy, sys\n"
        "from unittest import mock\n"
        "cli, argv = sys.argv[1], json.loads(sys.argv[2])\n"
        "sys.argv = [cli, *argv]\n"
        "import train\n"
        "try:\n"
        "    train.exit_quietly_while_starting(cli.split('.')[1])\n"
        "    code = 'passed'\n"
        "except SystemExit as e:\n"
        "    code = e.code\n"
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] in "
        "('jax', 'jaxlib', 'mujoco', 'flax', 'optax', 'orbax', 'brax'))\n"
        "print(json.dumps([code, heavy]))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(root)}
    cases = [
        ("train.train", ["--num-iteratons", "5"], 2, "unrecognized arguments: --num-iteratons"),
        ("train.train", ["--time-limit", "ten"], 2, "--time-limit: invalid float value: 'ten'"),
        ("train.evaluate", ["runs/x", "--episods", "4"], 2, "unrecognized arguments"),
        ("train.sweep", ["runs/x", "--speeds", "fast"], 2, "invalid float value: 'fast'"),
        ("train.compare", ["runs/x"], 2, "the following arguments are required: --out"),
        ("train.train", ["--num-iterations", "5", "--learning-rate", "-1e-3"], "passed", ""),
        ("train.evaluate", ["runs/x", "--episodes", "4"], "passed", ""),
    ]
    for cli, argv, want, line in cases:
        r = subprocess.run([sys.executable, "-c", code, cli, json.dumps(argv)],
                           capture_output=True, text=True, env=env, cwd=root)  # fmt: skip
        got, heavy = json.loads(r.stdout.strip().splitlines()[-1])
        assert (got, heavy) == (want, []), (cli, argv, r.stderr[-2000:])
        assert line in r.stderr, (cli, argv, r.stderr)
        assert "Traceback" not in r.stderr, (cli, argv, r.stderr)


def test_a_renamed_flag_says_its_new_name_once():
    import contextlib
    import io

    from train.flags import PARSERS, _Renamed

    renamed = [a for a in PARSERS["train"]()._actions if isinstance(a, _Renamed)]
    assert [a.option_strings for a in renamed] == [["--policy"]]
    old = "--policy"
    _Renamed.said.discard(old)
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        for _ in range(2):  # as the command does: the light parse, then its own
            PARSERS["train"]().parse_args([old, "decentralized"])
    assert err.getvalue().count(f"note: {old} is now") == 1, err.getvalue()
