"""docs/options.md is PlannerConfig's JSON schema rendered: every setting, nested, with its default."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, Field

from tpvp_service.reference import options_page, planner_config_class, render_options

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "docs" / "options.md"


def test_checked_in_options_page_matches_the_models():
    assert PAGE.read_text() == options_page(), "docs/options.md drifted from PlannerConfig: run `make openapi`"


def _leaves(model: type[BaseModel], prefix: str = "") -> list[str]:
    paths = []
    for name, field in model.model_fields.items():
        kind = field.annotation
        if isinstance(kind, type) and issubclass(kind, BaseModel):
            paths += _leaves(kind, f"{prefix}{name}.")
        else:
            paths.append(prefix + name)
    return paths


def test_every_setting_of_the_tree_has_its_row():
    page = PAGE.read_text()
    leaves = _leaves(planner_config_class())
    assert "setcover.target_coverage" in leaves and "registration.graph.node_voxel" in leaves
    missing = [path for path in leaves if f"| `{path}` |" not in page]
    assert not missing, f"settings without a row in docs/options.md: {missing}"


class _Inner(BaseModel):
    size: float = Field(0.5, gt=0, le=2, description="An edge, metres.")


class _Outer(BaseModel):
    """Two levels."""

    scale: float | str = Field("auto", description="s.")
    inner: _Inner = Field(default_factory=lambda: _Inner(size=1.0), description="The inner part.")
    count: int | None = Field(None, ge=1)


def test_nested_models_get_a_linked_section_with_dotted_paths():
    text = render_options(_Outer.model_json_schema())
    assert "## Top level\n\n`_Outer`: Two levels.\n" in text
    assert "| `inner` | [_Inner](#inner) |  |  | The inner part. |" in text
    assert "## inner\n" in text
    assert "| `inner.size` | number | `0.5` | > 0; <= 2 | An edge, metres. |" in text
    assert "| `count` | integer or null | `null` | >= 1 |  |" in text
    assert text.index("## Top level") < text.index("## inner")


def test_the_default_instance_gives_the_defaults_a_factory_changes():
    text = render_options(_Outer.model_json_schema(), _Outer().model_dump(mode="json"))
    assert "| `inner.size` | number | `1.0` | > 0; <= 2 |" in text
    assert '| `scale` | number or string | `"auto"` |' in text
