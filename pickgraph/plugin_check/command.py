"""``pickgraph plugin check KIND NAME``: the command's arguments, and its table and exit status."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pickgraph.plugin_check.report import SetUpError
from pickgraph.plugin_check.runner import DEFAULT_TYPES, KINDS, check_plugin
from pickgraph.plugins import registry
from pickgraph.proto.cell import CellError

CHECK_HELP = """\
Check an installed plugin against pickgraph's plugin contract (pickgraph/proto/plugins.py).

The plugin is loaded as pickgraph loads it: by its entry point (group pickgraph.KIND), built
with your --option values and, when its factory takes them, the cell description (cell=) and
the model's types (n_types=). Then it is called on scenes whose truth the check knows. One row
per check: PASS, FAIL (with what was seen) or SKIP (an optional capability not offered).

perception  perceive() on a ray-cast frame of 5 cubes in the cell's fixed camera (and, in the
            default cell, the shipped example frames): a SceneGraph of objects; every cube
            seen once, within a quarter edge of a true cube of its type; the scene passes the
            service's physical checks on the cell's table; an empty table gives no cubes or a
            refusal (ValueError, RuntimeError); answers in time. FusesViews, if offered:
            perceive_views() on two views of one scene.
motion      plan() of three pick-and-places in the workspace, from the joints of an installed
            cell (the one named like the plugin first) or --joints: a JointTrajectory or a
            MotionRefusal with a FailureCode (anything else fails); samples well-formed, times
            from 0 and increasing, the first sample the request's joints; positions continuous,
            velocities and accelerations those of the positions; a grasp (with force) with the
            fingertip at the cube, a release over the place; a cube 3 m away refused.
            StatesHandRoom and ReachCheck, if offered.
sim         reset() with a 4-cube task; goal_configuration() and observe() show it;
            joint_positions is a list of floats; execute() of two moves, planned by a motion
            plugin (--motion, or the first that plans from the cell's joints, or else the
            checker's own fingertip path), returns a true ExecutionReport; a cube let go 7 mm
            above its resting place settles on the table and on a cube; the scene stays
            physical; InjectsFaults, if offered; close().

Exit status: 0 when every check passes, 1 when one fails, 2 for a mistake in the command.
From pytest: pickgraph.plugin_check.check_plugin(KIND, NAME, options).assert_ok().

examples:
  pickgraph plugin check motion gantry
  pickgraph plugin check perception hsv --option min_pixels=40
  pickgraph plugin check sim gantry --motion gantry
"""


def _joints(text: str) -> list[float]:
    """argparse type of --joints: comma-separated numbers."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not comma-separated numbers") from None
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r} holds a number that is not finite")
    return values


HELP = "check an installed perception, motion or sim plugin against pickgraph's contract"
DESCRIPTION = """\
Tools for plugin authors. pickgraph plugin check KIND NAME loads an installed plugin as
pickgraph does and runs it on scenes whose truth it knows, one PASS/FAIL/SKIP row per check
(pickgraph plugin check --help says what each kind is checked on).

example:
  pickgraph plugin check motion panda
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    check = actions.add_parser(
        "check",
        help="check an installed plugin against the contract",
        description=CHECK_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    check.add_argument("kind", choices=KINDS, metavar="KIND", help="perception, motion or sim")
    check.add_argument("name", metavar="NAME", help="the plugin's entry-point name (in pyproject.toml)")
    check.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an option for the plugin's factory, repeatable; VALUE is JSON, or a string "
        "(as serve --perception-option)",
    )
    check.add_argument(
        "--motion",
        metavar="NAME",
        help="sim: the motion plugin that plans the moves (default: the first that pairs)",
    )
    check.add_argument(
        "--joints",
        type=_joints,
        metavar="Q1,Q2,...",
        help="motion: the arm's joints to start from (default: a cell's)",
    )
    check.add_argument(
        "--cell-file",
        type=Path,
        metavar="PATH",
        help="the cell description (JSON or TOML; see proto/cell.py); default: the default cell",
    )
    check.add_argument(
        "--types",
        type=int,
        default=DEFAULT_TYPES,
        metavar="N",
        help=f"the model's types (default {DEFAULT_TYPES})",
    )


def options_of(pairs: Sequence[str]) -> dict[str, Any]:
    """``--option KEY=VALUE`` pairs as factory options, parsed as every plugin's options are."""
    try:
        return registry.parse_options(pairs, "--option")
    except ValueError as exc:
        raise SetUpError(str(exc)) from None


def run(args: argparse.Namespace) -> int:
    from pickgraph.proto.cell import load_cell

    try:
        options = options_of(args.option)
        cell = load_cell(args.cell_file) if args.cell_file else None
        report = check_plugin(
            args.kind,
            args.name,
            options,
            motion=args.motion,
            joints=args.joints,
            cell=cell,
            n_types=args.types,
        )
    except (SetUpError, CellError) as exc:
        print(f"pickgraph plugin check: {exc}", file=sys.stderr)
        return 2
    print(report.table())
    return 0 if report.ok else 1
