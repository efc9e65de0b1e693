"""``tpvp bench [planning|registration] ...``: the benchmark commands.

``tpvp bench`` alone runs the paper's view-planning benchmark (``planning``);
``tpvp bench registration`` runs the registration benchmark.
"""

from __future__ import annotations

import argparse
import importlib

_SUITES = {
    "planning": ("tpvp.bench.planning", "the paper's view-planning benchmark (default)"),
    "registration": ("tpvp.bench.registration", "non-rigid registration and next-best view"),
    "large-space": ("tpvp.bench.large_space", "one plant planned over 1000 Poisson-disk box candidates"),
    "rows": ("tpvp.bench.rows", "crop rows of 3 and 5 real plants planned in one pass vs the alternatives"),
}


def register(subparsers: argparse._SubParsersAction) -> None:
    bench = subparsers.add_parser("bench", help="run a benchmark and print its figures")
    suites = bench.add_subparsers(dest="suite", metavar="SUITE")
    for name, (module_name, help_text) in _SUITES.items():
        parser = suites.add_parser(name, help=help_text)
        module = importlib.import_module(module_name)
        module.add_arguments(parser)
        parser.set_defaults(func=module.run)
