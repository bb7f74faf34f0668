"""The examples in the docstrings of the rig, the control loop, the acquire and show commands and
the beam-modes experiment run and print what they say."""

from __future__ import annotations

import doctest
import importlib
import importlib.util
from pathlib import Path

import pytest

MODULES = ["labrig.rig", "labrig.loop", "labrig.commands.acquire", "labrig.commands.show"]
BEAM_MODES = Path(__file__).resolve().parents[1] / "experiments" / "beam_modes.py"


def _check(module) -> None:
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name: str) -> None:
    _check(importlib.import_module(name))


def test_beam_modes_docstring_examples() -> None:
    spec = importlib.util.spec_from_file_location("beam_modes_doctest", BEAM_MODES)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    _check(module)
