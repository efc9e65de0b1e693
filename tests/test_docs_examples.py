"""The library examples of the docs run and print what the pages say (doctest)."""

import doctest
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"


@pytest.mark.parametrize("page", ["simulator.md"])
def test_the_examples_of_a_page_give_its_outputs(page):
    result = doctest.testfile(str(DOCS / page), module_relative=False, optionflags=doctest.ELLIPSIS,
                              verbose=False, report=True)
    assert result.attempted > 10, f"{page}: no examples found"
    assert result.failed == 0, f"{page}: {result.failed} of {result.attempted} examples differ (see the output)"
