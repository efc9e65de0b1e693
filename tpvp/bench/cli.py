"""``tpvp bench [planning|registration] ...``: the benchmark commands.

``tpvp bench`` alone runs the paper's view-planning benchmark (``planning``);
``tpvp bench registration`` runs the registration benchmark; the upper layers add theirs through
the ``tpvp.bench`` entry points (``tpvp bench reliability``, from the service).
"""

from __future__ import annotations

import argparse
import importlib

_SUITES = {
    "planning": ("tpvp.bench.planning", "the paper's view-planning benchmark (default)"),
    "registration": ("tpvp.bench.registration", "non-rigid registration and next-best view"),
    "large-space": ("tpvp.bench.large_space", "one plant planned over 1000 Poisson-disk box or shell candidates"),
    "rows": ("tpvp.bench.rows", "crop rows of 3 and 5 real plants planned in one pass vs the alternatives"),
    "fusion": ("tpvp.bench.fusion", "a cycle's depth frames fused into one surface: seconds, accuracy, pose fixes"),
    "arm": ("tpvp.bench.arm", "plants and a row planned for a UR arm: reachable views, joint-space routes, scan time"),
}


def register(subparsers: argparse._SubParsersAction) -> None:
    bench = subparsers.add_parser("bench", help="run a benchmark and print its figures")
    suites = bench.add_subparsers(dest="suite", metavar="SUITE")
    for name, (module_name, help_text) in _SUITES.items():
        _add_suite(suites, name, importlib.import_module(module_name), help_text)
    # Suites of the upper layers (``tpvp bench reliability`` from the service), through the
    # ``tpvp.bench`` entry-point group: this package never imports them itself.
    from ..cli import installed_entry_points

    for name, module in installed_entry_points("tpvp.bench"):
        _add_suite(suites, name, module, (module.__doc__ or name).splitlines()[0])


def _add_suite(suites: argparse._SubParsersAction, name: str, module, help_text: str) -> None:  # noqa: ANN001
    parser = suites.add_parser(name, help=help_text)
    module.add_arguments(parser)
    parser.set_defaults(func=module.run)
