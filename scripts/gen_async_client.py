"""Write the SDK's asyncio classes from their blocking twins, so each is described once.

``AsyncClient`` (``clients/tpvp_client/_async_client.py``) is written from ``Client``
(``client.py``), and ``AsyncTransport`` (``_async_transport.py``) from ``SyncTransport``
(``_transport.py``): the class's source, line for line, with every method but ``__init__`` made a
coroutine, the calls in :data:`AWAITED` awaited, the text of :data:`REWRITES` replaced by its
asyncio form and the names of :data:`RENAMES` renamed (continuation lines kept aligned). Each
generated module starts with its own docstring and imports (:data:`TWINS`).

    python scripts/gen_async_client.py          # rewrite the generated modules
    python scripts/gen_async_client.py --check  # exit 1, naming them, when one is stale

``tests/clients/test_async_twins.py`` fails while a generated module differs from what this
script writes.
"""

from __future__ import annotations

import argparse
import ast
import io
import re
import sys
import tokenize
from dataclasses import dataclass
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "clients" / "tpvp_client"

#: Names of the blocking code -> their asyncio twins (whole words, outside docstrings).
RENAMES = {
    "Client": "AsyncClient",  # the class itself, and httpx.Client -> httpx.AsyncClient
    "SyncTransport": "AsyncTransport",
    "__enter__": "__aenter__",
    "__exit__": "__aexit__",
}

#: Calls that become awaited (patterns of their start, up to the opening parenthesis).
AWAITED = (
    r"self\._call(?:_all)?\(",
    r"self\._transport\.(?:request|close)\(",
    r"self\.close\(",
    r"self\._client\.send\(",
)

#: Blocking text -> its asyncio form, where the names differ too.
REWRITES = {
    "self._client.close()": "await self._client.aclose()",
    "response.read()": "await response.aread()",
    "time.sleep(": "await asyncio.sleep(",
    # The in-process backend blocks: it runs in a worker thread.
    "local(self._local, ": "await asyncio.to_thread(local, self._local, ",
}

_NOTICE = """Written by ``scripts/gen_async_client.py`` from {source}: do not edit. Change the blocking
class and run the script (``tests/clients/test_async_twins.py`` fails while this file is stale)."""


@dataclass(frozen=True)
class Twin:
    """One blocking class and the module its asyncio twin is written to."""

    source: str
    """Module of the blocking class, in the package."""
    name: str
    target: str
    """The generated module, in the package."""
    header: str
    """The generated module's docstring (``{notice}`` is filled in) and imports."""
    docstring: str
    """The asyncio class's docstring."""
    refer: bool
    """Each method's docstring becomes ``As :meth:`<name>.<method>`.`` (else it is kept)."""


TWINS = (
    Twin(
        source="client.py",
        name="Client",
        target="_async_client.py",
        header='''"""The asyncio TPVP client, :class:`AsyncClient`: the methods of :class:`tpvp_client.Client` as
coroutines.

{notice}
"""

from __future__ import annotations

import asyncio
import os
from pathlib import Path
from typing import Any, Callable, Concatenate, Mapping, ParamSpec, Sequence, TypeVar

import httpx
import numpy as np

from tpvp_client import _ops
from tpvp_client._async_transport import AsyncTransport
from tpvp_client._facade import Facade
from tpvp_client.local import LocalBackend
from tpvp_client.models import (NBV, Frame, FrameIn, Fusion, Health, Page, PathPlan, Plan, Plant, PriorVersion, Ready,
                                Registration, RowNBV, RowPlan, Scan)

__all__ = ["AsyncClient"]

P = ParamSpec("P")
T = TypeVar("T")
''',
        docstring='''Asyncio TPVP client: the methods of :class:`Client` as coroutines, with the same results.

    Same arguments as :class:`Client`; ``http_client`` is an ``httpx.AsyncClient``. The
    in-process backend runs each call in a worker thread (``asyncio.to_thread``).
    ''',
        refer=True,
    ),
    Twin(
        source="_transport.py",
        name="SyncTransport",
        target="_async_transport.py",
        header='''"""The asyncio HTTP transport, :class:`AsyncTransport` (the retry rules are ``_transport``'s).

{notice}
"""

from __future__ import annotations

import asyncio
from typing import Mapping

import httpx

from tpvp_client._transport import RequestSpec, _Base, _map_exception, _status_error

__all__ = ["AsyncTransport"]
''',
        docstring="Asyncio transport over an :class:`httpx.AsyncClient` (injectable; closed only if owned).",
        refer=False,
    ),
)


def _class(tree: ast.Module, name: str) -> ast.ClassDef:
    for node in tree.body:
        if isinstance(node, ast.ClassDef) and node.name == name:
            return node
    raise ValueError(f"no class {name} at the top level")


def _docstring_lines(node: ast.AST) -> tuple[int, int] | None:
    """First and last line (1-based) of ``node``'s docstring, if it has one."""
    body = getattr(node, "body", [])
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
            and isinstance(body[0].value.value, str):
        return body[0].lineno, body[0].end_lineno
    return None


def _asyncio_line(line: str) -> str:
    """One line of the blocking code in its asyncio form."""
    line = re.sub(r"^(\s*)def (?!__init__\b)", r"\1async def ", line)
    for old, new in REWRITES.items():
        line = line.replace(old, new)
    for pattern in AWAITED:
        line = re.sub(rf"(?<!await )\b({pattern})", r"await \1", line)
    for old, new in RENAMES.items():
        line = re.sub(rf"\b{re.escape(old)}\b", new, line)
    return line


def _open_brackets(line: str) -> list[int]:
    """Columns of the brackets that ``line`` opens and leaves open (outside strings)."""
    stack: list[int] = []
    quote = None
    for col, char in enumerate(line):
        if quote:
            quote = None if char == quote else quote
        elif char in "'\"":
            quote = char
        elif char == "#":
            break
        elif char in "([{":
            stack.append(col)
        elif char in ")]}" and stack:
            stack.pop()
    return stack


def _logical_lines(source: str) -> list[tuple[int, int]]:
    """First and last line (1-based) of each logical line of ``source`` that spans several."""
    spans, start = [], None
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if start is None and token.type not in (tokenize.NL, tokenize.COMMENT, tokenize.INDENT, tokenize.DEDENT):
            start = token.start[0]
        if token.type == tokenize.NEWLINE:
            if token.start[0] > start:
                spans.append((start, token.start[0]))
            start = None
    return spans


def _convert(lines: list[str], first: int, last: int) -> list[str]:
    """Lines ``first``..``last`` (1-based) of one logical line in asyncio form; a continuation
    line aligned with a bracket of the first line moves with that bracket."""
    head = lines[first - 1]
    moved = {col + 1: len(_asyncio_line(head[:col + 1])) for col in _open_brackets(head)}
    out = [_asyncio_line(head)]
    for line in lines[first:last]:
        indent = len(line) - len(line.lstrip(" "))
        if line.strip() and indent in moved:
            line = " " * moved[indent] + line[indent:]
        out.append(_asyncio_line(line))
    return out


def render(twin: Twin) -> str:
    """The source of ``twin``'s generated module."""
    path = PACKAGE / twin.source
    source = path.read_text()
    cls = _class(ast.parse(source), twin.name)
    lines = source.splitlines()
    docstrings = {_docstring_lines(cls): twin.docstring}
    for node in cls.body:
        span = _docstring_lines(node) if isinstance(node, ast.FunctionDef) else None
        if span is not None and twin.refer:
            docstrings[span] = f"As :meth:`{twin.name}.{node.name}`."
    continued = {first: last for first, last in _logical_lines(source)}
    out: list[str] = []
    number = cls.lineno
    while number <= cls.end_lineno:
        span = next((s for s in docstrings if s and s[0] == number), None)
        if span is not None:
            indent = lines[number - 1][: len(lines[number - 1]) - len(lines[number - 1].lstrip())]
            out.append(f'{indent}"""{docstrings[span]}"""')
            number = span[1] + 1
            continue
        last = continued.get(number, number)
        out += _convert(lines, number, last)
        number = last + 1
    header = twin.header.format(notice=_NOTICE.format(source=f"``{twin.source}``"))
    return header + "\n\n" + "\n".join(out) + "\n"


def stale() -> list[Path]:
    """The generated modules that differ from what :func:`render` writes."""
    return [PACKAGE / t.target for t in TWINS
            if not (PACKAGE / t.target).exists() or (PACKAGE / t.target).read_text() != render(t)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 when a module is stale")
    args = parser.parse_args(argv)
    if args.check:
        for path in stale():
            print(f"stale: {path} (run scripts/gen_async_client.py)")
        return 1 if stale() else 0
    for twin in TWINS:
        (PACKAGE / twin.target).write_text(render(twin))
        print(f"wrote {PACKAGE / twin.target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
