"""The commands offer exactly the mappings and corrections the mapper knows.

The commands keep their own copies of the names so that building the command
line does not import the mapper (numba); this keeps the copies honest.
"""

from irmap_gui.cli import build_parser
from irmap_gui.commands import evaluate, replay
from irmap_gui.core import mapper


def _choices(command: str, option: str) -> set:
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    act = next(a for a in sub.choices[command]._actions if option in a.option_strings)
    return set(act.choices)


def test_command_choices_match_the_mapper():
    for module in (replay, evaluate):
        assert set(module.MAPPINGS) == set(mapper.MAPPINGS), module.__name__
        assert set(module.CORRECTIONS) == set(mapper.CORRECTIONS), module.__name__
    for command in ("replay", "bench"):
        assert _choices(command, "--mapping") == set(mapper.MAPPINGS), command
        assert _choices(command, "--correction") == set(mapper.CORRECTIONS), command
