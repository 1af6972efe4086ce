"""The numpydoc ``Examples`` of the main entry points run as doctests (they must stay true)."""

from __future__ import annotations

import doctest
import importlib

import pytest

ENTRY_POINTS = [
    ("facegeo.render.raster", "rasterize"),
    ("facegeo.flow.maps", "backward_map"),
    ("facegeo.fit.single", "fit_single"),
    ("facegeo.fit.mixture", "fit_joint_mixture"),
    ("facegeo.apps.transfer", "transfer"),
]


@pytest.mark.parametrize("module, name", ENTRY_POINTS, ids=[n for _, n in ENTRY_POINTS])
def test_docstring_examples_run(module, name):
    func = getattr(importlib.import_module(module), name)
    tests = doctest.DocTestFinder(recurse=False).find(func, name, globs={})
    assert tests and tests[0].examples, f"{module}.{name} has no Examples section"
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for t in tests:
        runner.run(t)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples of {name} failed (see output)"
