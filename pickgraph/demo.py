"""Run the main job: one pick-and-place task in closed loop through the decision service.

Starts a planner service (the shipped model, guard on) on a loopback port, with zenoh's multicast
scouting off; opens a client; lays out a task in a robot cell (the ``sapien`` physics cell by default,
any ``pickgraph.sim`` plugin by name); shows the service the goal configuration once; then, until
every goal is filled, asks the service which cube to pick and where to put it — into a goal, or
set aside on a free spot of the table when no direct move can finish the task — plans the
pick-and-place with the ``panda`` motion plugin (any ``pickgraph.motion`` plugin by name), and
executes it in the cell, which reports what it carried where. Each step is printed; the end
compares the cell with the goal configuration.
Tasks are drawn as a user sets them up (object stacks, goal stacks and types independent: three
in four 12-cube tasks need set-asides); ``--filtered`` draws only tasks direct moves can finish.

With ``--rgbd`` the client sees the cell only through the cameras of its cell description (ray-cast
by ``pickgraph.plugins.sim.camera``, or with ``--render`` drawn by the cell: SAPIEN's rasteriser,
with shading, shadows and the robot in view): the ``--perception`` plugin (``hsv`` by default)
reads the picture of the goal configuration once (``perceive``), and each step's decision is
asked with the current picture.
When the fixed camera's picture cannot be right (a cube cut by its border, or fewer cubes of a type
than the goals need: a cube hidden behind a stack), the loop looks again with the wrist camera from
poses around the stacks (``pickgraph.looking``), says what it did, and asks with the fused scene.

A cube knocked or dropped anywhere on the table stays in the task: the service takes objects on the
whole table top (goals and set-aside spots lie in the workspace). Left out of the scenes sent to
the service, each with its reason printed, are only the cubes that cannot be picked: off the table
(out of its extent or below its top), tilted (resting on an edge: no top-down grasp takes it), or
where the motion plugin says the arm cannot reach (its ``ReachCheck`` capability, where it has
one). The task goes on with the cubes that remain while they are enough for the goals; when they
are not, the episode ends ``needs_help``, naming the cube. So it does when cubes block each other's
picks (every motion refused for the other) and the moves left cannot finish the task without them.
A plugin's bug is not a refusal: a motion plugin refuses with ``MotionRefusal``; any other
exception, a wrong return type or a call over its time budget ends the episode at once with one
line naming the plugin and the call (``plugin_failed``). Every plugin takes options
(``--perception-option``, ``--motion-option``, ``--cell-option`` KEY=VALUE). The episode itself is
``pickgraph.episode.Episode``.

Exit codes: 0 when every goal is filled, 3 when a person must help (``needs_help``), 4 when a plugin
failed, 1 when the loop stopped otherwise, 2 for a set-up error.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from pydantic import ValidationError

from pickgraph.cmdline.flags import add_flag, flag_error, values
from pickgraph.episode import (
    EXIT_NEEDS_HELP,
    EXIT_PLUGIN_FAILED,
    MAX_DEMO_OBJECTS,
    DemoSettings,
    Episode,
    EpisodeReport,
    SetUpError,
    draw_task,
)

if TYPE_CHECKING:
    from pickgraph.policy.planner import Planner
    from pickgraph.policy.scene import Scene
    from pickgraph.proto.cell import CellDescription

__all__ = [
    "EXIT_NEEDS_HELP", "EXIT_PLUGIN_FAILED", "MAX_DEMO_OBJECTS", "DemoSettings", "EpisodeReport",
    "SetUpError", "add_arguments", "draw_task", "play", "run", "settings_of",
]  # fmt: skip

HELP = "run one pick-and-place task in closed loop through the decision service"
DESCRIPTION = """\
Run one pick-and-place task in closed loop: a planner service on a loopback port, a robot
cell (the sapien physics cell by default) with a task laid out in it, and a loop that asks
the service which cube to pick and where to put it (a goal, or a free spot to set it aside),
plans the move with a motion plugin and executes it, until every goal is filled. Each step
is printed; the end compares the cell with the goal configuration.

Main options: --objects, --types, --seed, --filtered (the task drawn), --cell, --motion,
--perception (the plugins, each with --*-option KEY=VALUE), --rgbd (the service sees only
camera pictures), --no-guard, --fault knock|drop, --record FOLDER (a rosbag2 bag),
--view FILE.rrd, --gif FILE.gif, --still FILE.png (pictures of every step).

Exit status: 0 every goal filled, 3 a person must help (needs_help), 4 a plugin failed,
1 the loop stopped otherwise, 2 a set-up error.

examples:
  pickgraph demo
  pickgraph demo --objects 8 --types 3 --cell kinematic --rgbd --gif episode.gif
"""

_FLAGS = {
    "--objects": "objects", "--types": "types", "--seed": "seed", "--filtered": "filtered", "--cell": "cell",
    "--cell-option": "cell_option", "--cell-file": "cell_file", "--motion": "motion",
    "--motion-option": "motion_option", "--robot": "robot", "--perception": "perception",
    "--perception-option": "perception_option",
    "--model": "model", "--no-guard": "guard", "--rgbd": "rgbd", "--render": "render", "--fault": "fault",
    "--fault-step": "fault_step", "--record": "record", "--view": "view", "--gif": "gif", "--still": "still",
}  # fmt: skip
"""Flag -> DemoSettings field: defaults and help come from the field."""
_METAVARS = {
    "cell": "NAME", "cell_file": "FILE", "motion": "NAME", "perception": "NAME", "model": "PATH",
    "record": "FOLDER", "view": "FILE.rrd", "gif": "FILE.gif", "still": "FILE.png",
    "cell_option": "KEY=VALUE", "motion_option": "KEY=VALUE", "perception_option": "KEY=VALUE",
}  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    for flag, field in _FLAGS.items():
        extra = {"metavar": _METAVARS[field]} if field in _METAVARS else {}
        add_flag(parser, flag, DemoSettings, field, negate=field == "guard", **extra)


def settings_of(args: argparse.Namespace) -> DemoSettings:
    """The parsed flags as settings; ValidationError names the field (see :func:`flag_error`)."""
    return DemoSettings(**values(args, DemoSettings))


def play(
    options: DemoSettings,
    description: CellDescription,
    planner: Planner,
    say: Callable[[str], None] = print,
    judge: bool = False,
    task: Scene | None = None,
) -> EpisodeReport:
    """One closed-loop episode (``pickgraph.episode.Episode``). Raises SetUpError before it starts."""
    return Episode(options, description, planner, say=say, judge=judge, task=task).run()


def run(args: argparse.Namespace) -> int:
    try:
        options = settings_of(args)
    except ValidationError as exc:
        print(f"error: {flag_error(exc, {field: flag for flag, field in _FLAGS.items()})}", file=sys.stderr)
        return 2
    from pickgraph.policy.planner import Planner
    from pickgraph.policy.table import table_of
    from pickgraph.policy.threads import configure_threads
    from pickgraph.proto.cell import CellDescription, CellError, load_cell

    try:
        description = load_cell(options.cell_file) if options.cell_file else CellDescription.default()
    except CellError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    configure_threads(1)
    planner = Planner.load(options.model, table=table_of(description))
    try:
        report = play(options, description, planner)
    except SetUpError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if report.ended == "plugin_failed":  # one line, on stderr: the episode's log says the rest
        print(f"plugin_failed: {report.stopped}", file=sys.stderr)
        return report.exit_code
    planned = f" of {report.planned_set_asides} planned" if report.planned_set_asides is not None else ""
    reached = "goal configuration reached" if report.completed else "goal configuration not reached"
    print(
        f"{reached}: {report.filled}/{report.goals} goals filled by a cube of their type; "
        f"{report.set_asides} set-aside{'' if report.set_asides == 1 else 's'} executed{planned}; "
        f"decide p50 {np.median(report.decide_ms) if report.decide_ms else float('nan'):.1f} ms "
        f"(client round trip), motion planning p50 "
        f"{np.median(report.plan_ms) if report.plan_ms else float('nan'):.0f} ms, "
        f"robot time {report.robot_s:.1f} s"
    )
    if not report.completed and report.stopped:
        print(f"ended {report.ended}: {report.stopped}")
    return report.exit_code
