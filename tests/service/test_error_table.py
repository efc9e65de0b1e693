"""The error table of docs/service.md says the status the code answers, for every code it names.

Each documented ``(status, code)`` is looked up where the service decides it: the HTTP
exception map, the store's failure table, an ``APIError(status, "code", ...)`` of the routes, a
``NotFound(what, ...)`` of the store (``{what}_not_found``, 404), or a library code
(``tpvp.errors``: 422, 503 where a retry may cure it). A code the docs name that the code never
answers fails too, and so does an ``APIError`` of the routes that the table leaves out.
"""

from __future__ import annotations

import ast
import functools
import re
from pathlib import Path

import pytest

import tpvp.errors as library_errors
from tpvp_service import errors as service_errors

ROOT = Path(__file__).resolve().parents[2]
SERVICE = ROOT / "service"
LIBRARY = ROOT / "tpvp"


#: Codes of the HTTP map that no route answers with a body of its own (Starlette's defaults).
_UNDOCUMENTED = {"forbidden", "not_acceptable", "too_many_requests"}


def documented() -> dict[str, int]:
    """``code -> status`` of the table under "Error codes" in docs/service.md."""
    text = (ROOT / "docs" / "service.md").read_text()
    section = text.split("### Error codes", 1)[1].split("\n\n", 2)[1]
    table: dict[str, int] = {}
    for line in section.splitlines():
        match = re.match(r"\|\s*(\d{3})\s*\|(.*)\|\s*$", line)
        if not match:
            continue
        # code names in backticks, outside the parenthesised remarks
        cells = re.sub(r"\([^()]*(\([^()]*\)[^()]*)*\)", "", match.group(2))
        for code in re.findall(r"`([a-z][a-z0-9_]*)`", cells):
            assert code not in table, f"{code} is in the table twice"
            table[code] = int(match.group(1))
    return table


def _calls(folder: Path, *names: str):
    """``(name, constant positional args, constant keywords)`` of every call of ``names``."""
    for path in sorted(folder.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if not isinstance(node, ast.Call):
                continue
            func = node.func.id if isinstance(node.func, ast.Name) else getattr(node.func, "attr", None)
            if func in names:
                args = [a.value if isinstance(a, ast.Constant) else None for a in node.args]
                keywords = {k.arg: k.value.value for k in node.keywords if isinstance(k.value, ast.Constant)}
                yield func, args, keywords


@functools.cache
def answered() -> dict[str, set[int]]:
    """``code -> statuses`` the service can answer it with, read where each is decided."""
    codes: dict[str, set[int]] = {}

    def add(code: str, status: int) -> None:
        codes.setdefault(code, set()).add(status)

    for status, code in service_errors._HTTP_CODES.items():
        add(code, status)
    for _, status, code in service_errors._STORE_ERRORS:
        add(code, status)
    for func, args, keywords in _calls(SERVICE, "APIError", "NotFound", "not_found"):
        if func == "APIError" and len(args) >= 2 and isinstance(args[0], int) and isinstance(args[1], str):
            add(args[1], args[0])
        elif func != "APIError" and args and isinstance(args[0], str):
            add(f"{args[0]}_not_found", 404)
    add("not_found", 404)  # a path no route matches (the HTTP map's 404)
    # the library's codes: its error types' class attributes, and the code each InputError names
    for kind in vars(library_errors).values():
        if isinstance(kind, type) and issubclass(kind, Exception) and isinstance(getattr(kind, "code", None), str):
            add(kind.code, service_errors.library_status(kind.retryable))
    for folder in (LIBRARY, SERVICE):
        for _, args, keywords in _calls(folder, "InputError"):
            code = keywords.get("code", args[1] if len(args) > 1 else "invalid_input")
            if isinstance(code, str):
                add(code, service_errors.library_status(False))
    return codes


def test_the_table_parses():
    table = documented()
    assert table["unauthorized"] == 401 and table["queue_full"] == 503 and len(table) > 40


@pytest.mark.parametrize("code,status", sorted(documented().items()))
def test_each_documented_code_is_answered_with_its_documented_status(code, status):
    statuses = answered().get(code)
    assert statuses, f"docs/service.md names {code!r}, which the code never answers"
    assert statuses == {status}, f"docs/service.md says {status} for {code!r}; the code answers {sorted(statuses)}"


def test_every_route_and_library_error_is_in_the_table():
    table = documented()
    missing = sorted(code for code in answered() if code not in table and code not in _UNDOCUMENTED)
    assert not missing, f"answered by the routes but not in docs/service.md's error table: {missing}"
