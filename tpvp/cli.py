"""The ``tpvp`` command.

Commands of the algorithm library are defined here; the service and the clients add their own
(``serve``, ``keys``, ``openapi``, ``simulate`` ...) through the ``tpvp.commands`` entry-point
group, so this package never imports the upper layers.
"""

from __future__ import annotations

import argparse
import sys
from importlib import metadata
from typing import Any, Callable, Iterator, Sequence

# name -> "module:function" of a function(subparsers) that adds one sub-command.
_LIBRARY_COMMANDS: dict[str, str] = {
    "scan": "tpvp.sim.demo:register",
    "bench": "tpvp.bench.cli:register",
    "import-bag": "tpvp.data.bag_cli:register",
}


def _load(spec: str) -> Callable[[argparse._SubParsersAction], None]:
    module_name, _, attr = spec.partition(":")
    module = __import__(module_name, fromlist=[attr])
    return getattr(module, attr)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``tpvp`` parser; with ``command``, only what that command needs is imported.

    Library commands import heavy modules (torch, open3d) when registered, so a call such as
    ``tpvp keys list`` registers only the upper layers' commands.
    """
    parser = argparse.ArgumentParser(
        prog="tpvp", description="TPVP: temporal-prior-guided view planning for periodic 3D plant reconstruction"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, spec in _LIBRARY_COMMANDS.items():
        if command is None or command == name:
            _load(spec)(sub)
    if command in _LIBRARY_COMMANDS:
        return parser
    for _, register in installed_entry_points("tpvp.commands"):
        register(sub)
    return parser


def installed_entry_points(group: str) -> Iterator[tuple[str, Any]]:
    """``(name, loaded object)`` of each entry point of ``group`` whose layer is installed."""
    for entry in metadata.entry_points(group=group):
        module_name = entry.value.partition(":")[0]
        try:
            loaded = entry.load()
        except ModuleNotFoundError as exc:
            if exc.name != module_name:  # a real import error inside the module
                raise
            continue  # that layer is not installed
        yield entry.name, loaded


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = argv[0] if argv and not argv[0].startswith("-") else None
    parser = build_parser(command)
    if argv[:1] == ["bench"] and (len(argv) == 1 or argv[1].startswith("-")) and argv[1:2] not in (["-h"], ["--help"]):
        argv.insert(1, "planning")  # `tpvp bench --quick` runs the paper's benchmark
    return run_parsed(parser.parse_args(argv))


def run_parsed(args: argparse.Namespace) -> int:
    """Run a parsed sub-command; bad input ends with one line on stderr and exit status 2."""
    try:
        return int(args.func(args) or 0)
    except (ValueError, OSError) as exc:
        print(f"tpvp {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
