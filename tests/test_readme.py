"""README's commands work as written.

Every ``python`` block of README.md runs as given; every ``python -m train.X``
line of its ``sh`` blocks parses with that command's own parser (the flags
and values are real), and every ``make`` line names a target of the Makefile.
"""

import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
BLOCKS = re.findall(r"```(\w+)\n(.*?)```", README, flags=re.S)


def _commands() -> list[str]:
    lines = []
    for lang, body in BLOCKS:
        if lang != "sh":
            continue
        text = body.replace("\\\n", " ")
        lines += [ln.split("#")[0].strip() for ln in text.splitlines() if ln.strip()]
    return [ln for ln in lines if ln]


@pytest.mark.parametrize("index", range(sum(lang == "python" for lang, _ in BLOCKS)))
def test_readme_python_blocks_run_as_written(index):
    code = [body for lang, body in BLOCKS if lang == "python"][index]
    exec(compile(code, f"README.md python block {index}", "exec"), {"__name__": "readme"})


def test_readme_commands_parse():
    from quadteam import play
    from train import compare, evaluate, export, sweep
    from train import train as train_cli

    parsers = {
        "train.train": train_cli.build_parser,
        "train.evaluate": evaluate.build_parser,
        "train.sweep": sweep.build_parser,
        "train.compare": compare.build_parser,
        "train.export": export.build_parser,
        "quadteam.play": play.build_parser,
    }
    targets = set(re.findall(r"^([a-z]+):", (ROOT / "Makefile").read_text(), flags=re.M))
    seen = set()
    for line in _commands():
        words = shlex.split(line)
        if words[0] == "make":
            assert words[1] in targets, line
            continue
        assert words[:2] == ["python", "-m"], f"README command not run through python -m: {line}"
        module = words[2]
        assert module in parsers, line
        parsers[module]().parse_args(words[3:])
        seen.add(module)
    assert seen == set(parsers), seen  # README shows each command
