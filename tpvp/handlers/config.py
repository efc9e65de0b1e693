"""A request's planner config: its ``config`` overrides merged onto a base and bounded.

The one place a request's overrides become a :class:`~tpvp.cycle.PlannerConfig`, for the
service and the SDK's in-process backend alike. The models' own constraints bound every setting
(:mod:`tpvp.bounds`); a time limit the request sets may not exceed the request's own limit.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Iterator, Mapping

from pydantic import BaseModel, ValidationError

from tpvp.bounds import REQUEST_TIME_LIMIT, bound_message

if TYPE_CHECKING:  # the planner (torch) loads on first use
    from tpvp.cycle import PlannerConfig

__all__ = ["request_config", "with_path_metric"]


def request_config(overrides: Mapping[str, Any] | None, *, base: PlannerConfig | None = None,
                   max_seconds: float | None = None) -> PlannerConfig:
    """The :class:`~tpvp.cycle.PlannerConfig` of ``overrides`` (a partial, nested dict; a
    ``"profile"`` key picks the base profile, else ``base``, else the default profile:
    :func:`tpvp.cycle.config_with_overrides`).

    Raises:
        ValueError: On an unknown setting or profile; on a value out of its bounds, naming the
            setting (``config.setcover.num_workers=64 exceeds 16``); on a time limit the
            overrides set above ``max_seconds``; on any other invalid value (``config: ...``
            with pydantic's account).
    """
    from tpvp.cycle import PlannerConfig, config_with_overrides

    try:
        config = config_with_overrides(overrides, base=base)
    except ValidationError as exc:
        raise ValueError(_config_error(PlannerConfig, exc)) from None
    if max_seconds is not None:
        for path, seconds in _time_limits(config, overrides or {}, "config"):
            if seconds > max_seconds:
                raise ValueError(f"{path}={seconds:g} exceeds the request time limit of {max_seconds:g} s")
    return config


def with_path_metric(overrides: Mapping[str, Any] | None, metric: str | None) -> dict[str, Any]:
    """``overrides`` with a request's own ``path_metric`` (None: as they are) set in ``path.metric``."""
    out = dict(overrides or {})
    if metric is not None:
        out["path"] = {**out.get("path", {}), "metric": metric}
    return out


def _config_error(model: type[BaseModel], exc: ValidationError) -> str:
    """The message of an invalid config: the first violated bound (:func:`tpvp.bounds.bound_message`)
    by the setting's path, else pydantic's account of every error."""
    for error in exc.errors():
        message = bound_message(_setting_path(model, error["loc"]), error)
        if message is not None:
            return message
    return f"config: {exc}"


def _setting_path(model: Any, loc: tuple) -> str:
    """``config.<section>...<field>`` of an error's location (without the union members pydantic
    adds to it)."""
    parts = ["config"]
    for name in loc:
        fields = getattr(model, "model_fields", {})
        if name not in fields:
            break
        parts.append(name)
        model = fields[name].annotation
    return ".".join(parts)


def _time_limits(config: BaseModel, overrides: Mapping[str, Any], path: str) -> Iterator[tuple[str, float]]:
    """``(path, seconds)`` of every time limit (a field marked REQUEST_TIME_LIMIT) ``overrides``
    set: the values of ``config``, which the overrides made."""
    fields = type(config).model_fields
    for key, value in overrides.items():
        if key not in fields:  # "profile"
            continue
        current = getattr(config, key)
        if isinstance(value, Mapping) and isinstance(current, BaseModel):
            yield from _time_limits(current, value, f"{path}.{key}")
        elif REQUEST_TIME_LIMIT in fields[key].metadata:
            yield f"{path}.{key}", float(current)
