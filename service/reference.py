"""The reference pages rendered from the models, so they cannot drift from them.

docs/api.md, from the OpenAPI document: every operation (method, path, parameters, request
bodies, answers) and every schema of ``components/schemas`` with its fields (type, required,
limits, default, description). docs/options.md, from ``PlannerConfig``'s JSON schema: every
planner setting by its dotted path (``python -m tpvp_service.reference FILE`` writes it).
"""

from __future__ import annotations

import json
from typing import Any

HEADER = """# HTTP API reference

Generated from [openapi/openapi.json](../openapi/openapi.json) by `make openapi`; do not edit.
What the routes do and how errors, versions and idempotency work: [service.md](service.md).
"""

_LIMITS = (("minimum", ">= {}"), ("exclusiveMinimum", "> {}"), ("maximum", "<= {}"),
           ("exclusiveMaximum", "< {}"), ("minItems", "at least {} items"), ("maxItems", "at most {} items"),
           ("minLength", "at least {} characters"), ("maxLength", "at most {} characters"),
           ("minProperties", "at least {} entries"), ("maxProperties", "at most {} entries"),
           ("pattern", "matches `{}`"), ("format", "format `{}`"), ("contentEncoding", "encoding `{}`"))


def _anchor(name: str) -> str:
    return name.lower()


def _cell(text: Any) -> str:
    """Text safe inside a markdown table cell (one line, pipes escaped)."""
    return " ".join(str(text).split()).replace("|", "\\|")


def type_name(schema: dict[str, Any]) -> str:
    """A short reading of a schema's type: ``number``, ``array of View``, ``A or B``, ..."""
    if "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[-1]
        return f"[{name}](#{_anchor(name)})"
    for key in ("oneOf", "anyOf"):
        if key in schema:
            parts = [type_name(s) for s in schema[key]]
            return " or ".join(dict.fromkeys(parts))
    if "allOf" in schema and len(schema["allOf"]) == 1:
        return type_name(schema["allOf"][0])
    if "const" in schema:
        return f"`{json.dumps(schema['const'])}`"
    if "enum" in schema:
        return "one of " + ", ".join(f"`{json.dumps(v)}`" for v in schema["enum"])
    kind = schema.get("type")
    if kind == "array":
        items = schema.get("items")
        if isinstance(items, dict) and items:
            return f"array of {type_name(items)}"
        if "prefixItems" in schema:
            return "[" + ", ".join(type_name(s) for s in schema["prefixItems"]) + "]"
        return "array"
    if kind == "object" and isinstance(schema.get("additionalProperties"), dict):
        return f"object of {type_name(schema['additionalProperties'])}"
    if isinstance(kind, list):
        return " or ".join(kind)
    return kind or "any"


def limits(schema: dict[str, Any]) -> str:
    """The schema's limits, formats and patterns, with those of the one non-null branch."""
    parts = [template.format(schema[key]) for key, template in _LIMITS if key in schema]
    branches = [s for s in schema.get("anyOf", ()) if s.get("type") != "null"]
    if len(branches) == 1:
        inner = limits(branches[0])
        parts += [inner] if inner else []
    items = schema.get("items")
    if isinstance(items, dict):
        inner = limits(items)
        parts += [f"each {inner}"] if inner else []
    return "; ".join(parts)


def _default(schema: dict[str, Any]) -> str:
    return f"`{json.dumps(schema['default'])}`" if "default" in schema else ""


def _branches(schema: dict[str, Any]) -> list[dict[str, Any]]:
    """The object branches of a ``oneOf`` body (each a whole object schema), else none."""
    branches = schema.get("oneOf") or []
    return branches if branches and all("properties" in b for b in branches) else []


def render_schema(name: str, schema: dict[str, Any]) -> str:
    lines = [f"### {name}", ""]
    if schema.get("description"):
        lines += [" ".join(schema["description"].split()), ""]
    properties = dict(schema.get("properties") or {})
    required = set(schema.get("required") or ())
    choices: list[list[str]] = []
    if branches := _branches(schema):
        # one table of every branch's fields; "required" where every branch requires it, and
        # the branches told apart by the fields each one alone requires
        for branch in branches:
            for field, sub in branch["properties"].items():
                properties.setdefault(field, sub)
        needs = [set(b.get("required") or ()) for b in branches]
        required |= set.intersection(*needs)
        choices = [[f for f in branch["properties"] if f in need - required] for branch, need in zip(branches, needs)]
    else:
        for key in ("oneOf", "anyOf"):
            rules = [s for s in schema.get(key, ()) if "required" in s or "not" in s]
            if rules and properties:
                choices = [list(s.get("required", ())) for s in rules]
    if properties:
        lines += ["| field | type | required | limits | default | description |", "|---|---|---|---|---|---|"]
        for field, sub in properties.items():
            lines.append(f"| `{field}` | {_cell(type_name(sub))} | {'yes' if field in required else ''} | "
                         f"{_cell(limits(sub))} | {_cell(_default(sub))} | {_cell(sub.get('description', ''))} |")
        lines.append("")
    else:
        rule = limits(schema)
        lines += [f"Type: {type_name(schema)}" + (f" ({rule})" if rule else ""), ""]
    if choices:
        lines += ["Exactly one of: " + "; ".join(" + ".join(f"`{f}`" for f in c) or "none" for c in choices) + ".", ""]
    return "\n".join(lines)


def _bodies(content: dict[str, Any]) -> str:
    parts = []
    for media, body in content.items():
        schema = body.get("schema") or {}
        parts.append(f"`{media}`: {type_name(schema)}")
    return "; ".join(parts)


def render_operation(method: str, path: str, op: dict[str, Any]) -> str:
    lines = [f"### {method.upper()} `{path}`", ""]
    text = op.get("description") or op.get("summary") or ""
    if text:
        lines += [" ".join(text.split()), ""]
    lines += [f"Operation id `{op.get('operationId', '')}`" + ("; needs the Bearer key." if op.get("security") else "."), ""]
    params = op.get("parameters") or []
    if params:
        lines += ["| parameter | in | type | required | limits | description |", "|---|---|---|---|---|---|"]
        for p in params:
            schema = p.get("schema") or {}
            lines.append(f"| `{p['name']}` | {p['in']} | {_cell(type_name(schema))} | "
                         f"{'yes' if p.get('required') else ''} | {_cell(limits(schema))} | "
                         f"{_cell(p.get('description', ''))} |")
        lines.append("")
    body = op.get("requestBody")
    if body:
        lines += [f"Request body{' (required)' if body.get('required') else ''}: {_bodies(body.get('content', {}))}", ""]
    lines += ["| status | body | meaning |", "|---|---|---|"]
    for status, answer in op.get("responses", {}).items():
        lines.append(f"| {status} | {_cell(_bodies(answer.get('content', {})))} | {_cell(answer.get('description', ''))} |")
    lines.append("")
    return "\n".join(lines)


def render_reference(document: dict[str, Any]) -> str:
    """The markdown reference of an OpenAPI ``document``."""
    out = [HEADER, "## Operations", ""]
    out += ["| method | path | operation |", "|---|---|---|"]
    operations = [(path, method, op) for path, item in document.get("paths", {}).items()
                  for method, op in item.items() if isinstance(op, dict) and "responses" in op]
    for path, method, op in operations:
        out.append(f"| {method.upper()} | `{path}` | {_cell(op.get('summary', ''))} |")
    out.append("")
    for path, method, op in operations:
        out.append(render_operation(method, path, op))
    out += ["## Bodies", ""]
    for name, schema in sorted(document.get("components", {}).get("schemas", {}).items()):
        out.append(render_schema(name, schema))
    return "\n".join(out).rstrip() + "\n"


# --------------------------------------------------------------------------------------------
# The planner's options (docs/options.md), rendered from PlannerConfig's JSON schema

OPTIONS_HEADER = """# Planner options

Generated from `PlannerConfig.model_json_schema()` by `make openapi`; do not edit.
Every setting of one planning cycle, by its dotted path: the library takes them as
`PlannerConfig(...)`, a request's `config` over HTTP as a partial tree merged onto the
profile it names ([service.md](service.md#semantics)). The default is what `PlannerConfig()`
holds; the profiles ([planning.md](planning.md#profiles)) change some of them. Lengths are
metres at plant scale 1, multiplied by the cycle's plant scale
([planning.md](planning.md#one-plant-scale)).
"""


def _model_of(schema: dict[str, Any], models: dict[str, Any]) -> str | None:
    """The name of the nested model a property holds (``$ref``, or ``allOf`` of one ``$ref``)."""
    ref = schema.get("$ref") or next((s["$ref"] for s in schema.get("allOf", ()) if "$ref" in s), None)
    name = ref.rsplit("/", 1)[-1] if ref else None
    return name if name in models else None


def _option_limits(schema: dict[str, Any]) -> str:
    """:func:`limits`, or where a choice of several branches has none of its own, each branch's
    (``"auto"`` or a number > 0: ``> 0``)."""
    return limits(schema) or "; ".join(filter(None, (limits(s) for s in schema.get("anyOf", ()))))


def _options_section(path: str, schema: dict[str, Any], models: dict[str, Any], defaults: dict[str, Any] | None,
                     out: list[str]) -> None:
    """Append the table of one model at ``path`` to ``out``, then those of its nested models."""
    out += [f"## {path or 'Top level'}", "", f"`{schema.get('title', '')}`: " + " ".join(schema.get("description", "").split()), ""]
    out += ["| setting | type | default | limits | description |", "|---|---|---|---|---|"]
    nested = []
    for field, sub in (schema.get("properties") or {}).items():
        name = f"{path}.{field}" if path else field
        if model := _model_of(sub, models):
            nested.append((name, model, (defaults or {}).get(field)))
            kind, default = f"[{model}](#{name.replace('.', '')})", ""
        else:
            kind = type_name(sub)
            default = f"`{json.dumps(defaults[field])}`" if defaults and field in defaults else _default(sub)
        out.append(f"| `{name}` | {_cell(kind)} | {_cell(default)} | {_cell(_option_limits(sub))} | "
                   f"{_cell(sub.get('description', ''))} |")
    out.append("")
    for name, model, values in nested:
        _options_section(name, models[model], models, values, out)


def render_options(schema: dict[str, Any], defaults: dict[str, Any] | None = None) -> str:
    """The markdown reference of a settings model's JSON ``schema``: one table per model, the
    top level first, then each nested model in field order; every setting's dotted path, type,
    default, limits and description.

    ``defaults`` (the default instance dumped as JSON) gives the default column where it is
    given: a nested model built by a default factory may hold other values than its own
    schema's defaults.
    """
    out = [OPTIONS_HEADER]
    _options_section("", schema, schema.get("$defs", {}), defaults, out)
    return "\n".join(out).rstrip() + "\n"


def planner_config_class() -> type:
    """``tpvp.cycle.PlannerConfig``, the planner's config tree."""
    from tpvp.cycle import PlannerConfig

    return PlannerConfig


def options_page() -> str:
    """docs/options.md: every setting of the planner's config tree."""
    config = planner_config_class()
    return render_options(config.model_json_schema(), config().model_dump(mode="json"))


if __name__ == "__main__":  # `python -m tpvp_service.reference FILE`: write the options page (make openapi)
    import sys
    from pathlib import Path

    Path(sys.argv[1]).write_text(options_page())
    print(f"wrote {sys.argv[1]}")
