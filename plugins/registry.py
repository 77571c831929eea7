"""Entry-point plugin discovery: the one place that finds perception, motion and sim backends.

A backend is any installed distribution that declares, in its own ``pyproject.toml``::

    [project.entry-points."pickgraph.perception"]
    mycam = "mypackage.module:MyPerception"

The object behind the entry point is a factory (usually a class); calling it with the plugin's
keyword options returns the plugin. pickgraph never imports a backend by module path.

Like pluggy's hook validation, a plugin is checked when it is loaded: built with its options (a
failure is a PluginError naming the plugin, not a raw ``TypeError``), then held against its kind's
Protocol (``pickgraph.proto.plugins``): every method present, and what each method returns is
checked against the Protocol's return type on every call, so a backend that returns garbage is
named at once instead of failing somewhere downstream.
"""

from __future__ import annotations

import functools
import inspect
import json
import typing
from collections.abc import Mapping, Sequence
from importlib.metadata import EntryPoint, entry_points
from typing import Any

from pickgraph.proto import plugins

GROUPS = ("pickgraph.perception", "pickgraph.motion", "pickgraph.sim")
PROTOCOLS: dict[str, type] = {
    "pickgraph.perception": plugins.PerceptionPlugin,
    "pickgraph.motion": plugins.MotionPlugin,
    "pickgraph.sim": plugins.CellPlugin,
}


class PluginError(LookupError, ValueError):
    """A plugin could not be found, built (its options refused: hence also a ValueError), or does not
    do what its interface says; the message names the plugin."""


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


def _members(protocol: type) -> dict[str, Any]:
    """The Protocol's methods and properties -> their declared return type (None: not checked)."""
    hints_of = typing.get_type_hints
    out: dict[str, Any] = {}
    for name, member in vars(protocol).items():
        if name.startswith("_"):
            continue
        if isinstance(member, property) and member.fget is not None:
            out[name] = None
        elif inspect.isfunction(member):
            returned = hints_of(member).get("return")
            out[name] = returned if isinstance(returned, type) and returned is not type(None) else None
    return out


class _Checked:
    """The plugin itself, with every Protocol method's return value checked against its type."""

    def __init__(self, plugin: Any, label: str, returns: dict[str, type]):
        object.__setattr__(self, "_plugin", plugin)
        object.__setattr__(self, "_label", label)
        object.__setattr__(self, "_returns", returns)

    def __setattr__(self, name: str, value: Any) -> None:
        setattr(self._plugin, name, value)

    def __getattr__(self, name: str) -> Any:
        attribute = getattr(self._plugin, name)
        expected = self._returns.get(name)
        if expected is None or not callable(attribute):
            return attribute

        @functools.wraps(attribute)
        def checked(*args: Any, **kwargs: Any) -> Any:
            result = attribute(*args, **kwargs)
            if not isinstance(result, expected):
                raise PluginError(
                    f"{self._label}: {name}() returned {type(result).__name__}, not {expected.__name__}"
                )
            return result

        return checked


def load(kind: str, name: str, context: Mapping[str, Any] | None = None, **options: Any) -> Any:
    """Build the plugin ``name`` of ``kind`` with ``options``, checked against its Protocol.

    ``context`` is what pickgraph knows of the cell (``cell``: the cell description, ``n_types``:
    the model's types): each entry is given to a factory that takes a parameter of that name (or
    ``**kwargs``), so a backend needs no options by hand for what the cell already says, and a
    backend that wants none of it is built as before. ``options`` win over ``context``."""
    group = _group(kind)
    eps = _entry_points(kind)
    label = f"{group[10:]} plugin {name!r}"
    if name not in eps:
        names = ", ".join(sorted(eps)) or "none"
        raise PluginError(f"no {group[10:]} plugin named {name!r} is installed (installed: {names})")
    try:
        factory = eps[name].load()
    except Exception as exc:  # a broken backend must not take the caller down with an obscure trace
        raise PluginError(f"{label} failed to import: {exc}") from exc
    options = {**_accepted(factory, context or {}), **options}
    try:
        plugin = factory(**options)
    except Exception as exc:
        given = ", ".join(f"{k}={_short(v)}" for k, v in options.items()) or "no options"
        raise PluginError(f"{label} could not be built with {given}: {exc}") from exc
    members = _members(PROTOCOLS[group])
    # Looked up statically: a property (a cell's joint_positions) may only work after reset.
    missing = [member for member in members if not _has_member(plugin, member)]
    if missing:
        raise PluginError(
            f"{label} ({type(plugin).__name__}) lacks {', '.join(missing)} of {PROTOCOLS[group].__name__}"
        )
    returns = {member: kind for member, kind in members.items() if kind is not None}
    return _Checked(plugin, label, returns) if returns else plugin


def _has_member(plugin: Any, member: str) -> bool:
    try:
        inspect.getattr_static(plugin, member)
    except AttributeError:
        return False
    return True


def _accepted(factory: Any, context: Mapping[str, Any]) -> dict[str, Any]:
    """The entries of ``context`` that ``factory`` takes by name."""
    try:
        parameters = inspect.signature(factory).parameters
    except (TypeError, ValueError):  # a builtin or C factory: give it nothing it did not ask for
        return {}
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values()):
        return dict(context)
    return {k: v for k, v in context.items() if k in parameters}


def _short(value: object) -> str:
    """An option's value as an error names it: its repr, or its type where the repr is long."""
    text = repr(value)
    return text if len(text) <= 60 else f"<{type(value).__name__}>"


def parse_options(pairs: Sequence[str], flag: str) -> dict[str, Any]:
    """``KEY=VALUE`` pairs (a ``--...-option`` flag's) as a plugin's options: each VALUE read as
    JSON (``3``, ``0.5``, ``true``, ``"x"``, ``[1, 2]``), else taken as a string. ValueError names
    ``flag`` for a pair without ``=``."""
    options: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"{flag} wants KEY=VALUE, got {pair!r}")
        try:
            options[key] = json.loads(value)
        except ValueError:
            options[key] = value
    return options
