"""The examples in labrig.ident's docstrings run and print what they show."""

import doctest
import importlib

import pytest

MODULES = ["signals", "data", "subspace", "prediction_error", "modal", "validation", "_filter"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(f"labrig.ident.{name}")
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
