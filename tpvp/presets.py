"""Named settings shipped as YAML data files: the presets of a config model.

A package's presets are the files ``<package>/presets/<name>.yaml``, each a nested mapping of the
settings that differ from the model's defaults; one more name, the default, stands for the
defaults themselves and has no file. :mod:`tpvp.cycle.config` (the planner's presets) and
:mod:`tpvp.registration.config` (the registration's) read theirs through :class:`Presets`.
"""

from __future__ import annotations

from importlib import resources

import yaml

__all__ = ["Presets"]


class Presets:
    """The presets of ``package``: :attr:`names` (``default`` and one per YAML file, sorted) and
    :meth:`settings` of each."""

    def __init__(self, package: str, *, default: str) -> None:
        self._folder = resources.files(package) / "presets"
        self.default = default
        files = {f.name.removesuffix(".yaml") for f in self._folder.iterdir() if f.name.endswith(".yaml")}
        self.names: tuple[str, ...] = tuple(sorted({default} | files))

    def check(self, name: str) -> str:
        """``name``, or ValueError when it is not one of :attr:`names`."""
        if name not in self.names:
            raise ValueError(f"name must be one of {sorted(self.names)}, got {name!r}")
        return name

    def settings(self, name: str) -> dict:
        """The settings preset ``name`` sets (``{}`` for the default), a nested dict."""
        if self.check(name) == self.default:
            return {}
        settings = yaml.safe_load((self._folder / f"{name}.yaml").read_text(encoding="utf-8")) or {}
        if not isinstance(settings, dict):
            raise ValueError(f"preset {name!r} must hold a mapping of settings, got {type(settings).__name__}")
        return settings
