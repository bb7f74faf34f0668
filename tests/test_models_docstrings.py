"""The examples in the docstrings of labrig.models run and print what they say."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = ["", "ansys", "beam", "gramians", "harwell_boeing", "mesh_view", "piezo", "plant_table",
           "plate", "reduction", "structure"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(f"labrig.models.{name}" if name else "labrig.models")
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
