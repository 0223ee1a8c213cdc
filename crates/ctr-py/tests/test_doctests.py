"""The examples in the package's docstrings run and give what they print."""

from __future__ import annotations

import doctest
import importlib

import pytest

# every module of the package whose docstrings hold examples; the front page must hold some
MODULES = ["ctr", "ctr._sweep", "ctr._errors", "ctr.plot", "ctr.envs"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_pass(name: str) -> None:
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0, f"{name}: {result.failed} of {result.attempted} examples failed"
    if name == "ctr":
        assert result.attempted >= 8, f"the front page lost its example ({result.attempted} lines)"
