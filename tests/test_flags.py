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
