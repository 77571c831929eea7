"""Entry-point plugin discovery: the one place that finds perception, motion and sim backends.

A backend is any installed distribution that declares, in its own ``pyproject.toml``::

    [project.entry-points."pickgraph.perception"]
    mycam = "mypackage.module:MyPerception"

The object behind the entry point is a factory (usually a class); calling it with the plugin's
keyword options returns the plugin. pickgraph never imports a backend by module path.
"""

from __future__ import annotations

from importlib.metadata import EntryPoint, entry_points
from typing import Any

GROUPS = ("pickgraph.perception", "pickgraph.motion", "pickgraph.sim")


class PluginError(LookupError):
    """A plugin could not be found or built; the message names what is installed."""


def _group(kind: str) -> str:
    group = kind if kind.startswith("pickgraph.") else f"pickgraph.{kind}"
    if group not in GROUPS:
        raise PluginError(f"unknown plugin kind {kind!r}; kinds are {', '.join(g[10:] for g in GROUPS)}")
    return group


def _entry_points(kind: str) -> dict[str, EntryPoint]:
    return {ep.name: ep for ep in entry_points(group=_group(kind))}


def available(kind: str) -> list[str]:
    """Names of the installed plugins of one kind (``perception``, ``motion`` or ``sim``)."""
    return sorted(_entry_points(kind))


def load(kind: str, name: str, **options: Any) -> Any:
    """Build the plugin ``name`` of ``kind`` with ``options``."""
    eps = _entry_points(kind)
    if name not in eps:
        names = ", ".join(sorted(eps)) or "none"
        raise PluginError(f"no {kind} plugin named {name!r} is installed (installed: {names})")
    try:
        factory = eps[name].load()
    except Exception as exc:  # a broken backend must not take the caller down with an obscure trace
        raise PluginError(f"{kind} plugin {name!r} failed to import: {exc}") from exc
    return factory(**options)
