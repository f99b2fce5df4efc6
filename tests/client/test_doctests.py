"""The client's docstring examples run: those that need no server are doctests, and pass."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

from spectator import client

MODULES = sorted(m.name for m in pkgutil.iter_modules(client.__path__, prefix="client."))


@pytest.mark.parametrize("name", ["client", *MODULES])
def test_doctests_pass(name: str) -> None:
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"


def test_some_examples_are_doctests() -> None:
    finder = doctest.DocTestFinder()
    examples = sum(
        len(t.examples) for name in MODULES for t in finder.find(importlib.import_module(name))
    )
    assert examples >= 5
