"""``python -m tpvp_service serve|keys|openapi|service-bench``: the service's commands without the
library's (the same functions ``tpvp`` loads through its entry point)."""

from __future__ import annotations

import argparse
import sys

from tpvp.cli import run_parsed

from .cli import register


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tpvp_service", description="TPVP planning service commands")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    register(sub)
    return run_parsed(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
