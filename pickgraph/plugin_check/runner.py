"""``check_plugin``: load an installed plugin as pickgraph does and run the checks of its kind."""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from importlib.metadata import entry_points
from typing import Any

from pickgraph.plugin_check.cells import check_cell
from pickgraph.plugin_check.motion import check_motion
from pickgraph.plugin_check.perception import check_perception
from pickgraph.plugin_check.report import CheckReport, Rows, SetUpError, Stop
from pickgraph.plugins import registry
from pickgraph.proto.cell import CellDescription

KINDS = ("perception", "motion", "sim")
DEFAULT_TYPES = 5
"""The shipped model's types: what a plugin is built with unless ``--types`` says otherwise."""


def check_plugin(
    kind: str,
    name: str,
    options: Mapping[str, Any] | None = None,
    *,
    motion: str | None = None,
    joints: Sequence[float] | None = None,
    cell: CellDescription | None = None,
    n_types: int = DEFAULT_TYPES,
) -> CheckReport:
    """Check the installed plugin ``name`` of ``kind`` (perception, motion or sim) against the contract.

    ``options`` go to its factory (as ``--option K=V``); ``cell`` (default: the default cell) and
    ``n_types`` are what pickgraph gives every factory that takes them. ``motion`` (sim only): the
    motion plugin whose trajectories the cell executes (default: the first that pairs with it).
    ``joints`` (motion only): the arm's joints to start from (default: an installed cell's).
    Raises SetUpError for a mistake in what was asked; everything the plugin does is a row."""
    cell = cell or CellDescription.default()
    if kind not in KINDS:
        raise SetUpError(f"unknown plugin kind {kind!r}; kinds are {', '.join(KINDS)}")
    installed = registry.available(kind)
    if name not in installed:
        raise SetUpError(
            f"no {kind} plugin named {name!r} is installed (installed: {', '.join(installed) or 'none'}); "
            "pip install -e your package, then check again"
        )
    if motion is not None and kind != "sim":
        raise SetUpError("--motion names the motion plugin of a sim check")
    if motion is not None and motion not in registry.available("motion"):
        raise SetUpError(f"no motion plugin named {motion!r} is installed")
    if joints is not None and kind != "motion":
        raise SetUpError("--joints starts the motions of a motion check")
    if not 1 <= n_types <= len(cell.palette):
        raise SetUpError(f"--types must be 1..{len(cell.palette)} (the cell's palette), got {n_types}")
    context = {"cell": cell, "n_types": n_types}
    report = CheckReport(kind, name)
    rows = Rows(report)
    plugin = rows.check("load", functools.partial(_load, kind, name, context, dict(options or {})))
    if plugin is None:
        return report
    try:
        if kind == "perception":
            check_perception(rows, plugin, cell, n_types)
        elif kind == "motion":
            check_motion(rows, plugin, name, cell, context, joints)
        else:
            check_cell(rows, plugin, name, cell, context, motion)
    except Stop as stop:
        rows.stopped(stop)
    return report


def _load(kind: str, name: str, context: Mapping[str, Any], options: dict[str, Any]) -> tuple[Any, str]:
    plugin = registry.load(kind, name, context, **options)
    point = next(ep for ep in entry_points(group=f"pickgraph.{kind}") if ep.name == name)
    dist = f" of {point.dist.name} {point.dist.version}" if point.dist is not None else ""
    given = ", ".join(f"{k}={v!r}" for k, v in options.items()) or "no options"
    return plugin, f"{point.value}{dist}, {given}"
