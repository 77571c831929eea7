"""Run the main job: one pick-and-place task in closed loop through the decision service.

Starts a planner service (the shipped model, guard on) on a loopback port, with zenoh's multicast
scouting off; opens a client; lays out a task in a robot cell (the ``sapien`` physics cell by default,
any ``pickgraph.sim`` plugin by name); shows the service the goal configuration once; then, until
every goal is filled, asks the service which cube to pick and where to put it — into a goal, or
set aside on a free spot of the table when no direct move can finish the task — plans the
pick-and-place with the ``panda`` motion plugin, and executes it in the cell, which reports what
it carried where. Each step is printed; the end compares the cell with the goal configuration.
Tasks are drawn as a user sets them up (object stacks, goal stacks and types independent: three
in four 12-cube tasks need set-asides); ``--filtered`` draws only tasks direct moves can finish.

With ``--rgbd`` the client sees the cell only through the cameras of its cell description (ray-cast
by ``pickgraph.plugins.sim.camera``, or with ``--render`` drawn by the cell: SAPIEN's rasteriser, with
shading, shadows and the robot in view): the service's ``hsv`` perception plugin reads the picture of the
goal configuration once (``perceive``), and each step's decision is asked with the current picture.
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
Exit codes: 0 when every goal is filled, 3 when a person must help (``needs_help``), 1 when the loop
stopped otherwise, 2 for a set-up error.
"""

from __future__ import annotations

import argparse
import dataclasses
import socket
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator
from pydantic_core import PydanticCustomError

from pickgraph.proto.flags import add_flag, flag_error, values
from pickgraph.proto.messages import TILT_TOL_DEG, AvoidMove, DecideReply, SceneGraph
from pickgraph.proto.plugins import InjectsFaults, Reach, ReachCheck, RendersPictures, StatesHandRoom

if TYPE_CHECKING:
    from pickgraph.policy.planner import Planner
    from pickgraph.policy.scene import Scene
    from pickgraph.proto.cell import CellDescription

MAX_DEMO_OBJECTS = 40
"""Cubes a demo task may have (the paper's largest tests); what fits is set by the cell's tallest stack
and the four stacks of each kind (a set-up error says so)."""
DEFAULT_FOOTPRINT_M = 0.12
"""How near a taller stack may wall a site in, for a motion plugin that does not say
(``footprint_radius_m``; the Panda's is 0.114 m with 2 cm cubes)."""
MAX_REFUSALS_PER_STEP = 8
"""Motions refused in one step before the demo gives up (each refused move is avoided next)."""
MAX_VISITS = 2
"""Steps that may start with the cubes where they are (each within half an edge of one of its type)
before the loop ends: no move can make progress if the moves between bring them back each time."""
EXIT_NEEDS_HELP = 3
"""``pickgraph demo``'s exit code when the episode ended ``needs_help``."""

EndCode = Literal[
    "done",
    "needs_help",
    "deadlock",
    "no_goals",
    "service_error",
    "motion_refused",
    "no_progress",
    "out_of_steps",
]
"""How an episode ended: ``done`` the service found every goal filled; ``needs_help`` a cube the
goals need cannot be picked (``EpisodeReport.help`` holds it, ``stopped`` names it); ``deadlock`` /
``no_goals`` the
service's status; ``service_error`` the service refused a step; ``motion_refused`` every move of a
step was refused; ``no_progress`` the cubes came back to where they were twice before (with no
refused pick to name: else it is ``needs_help``); ``out_of_steps`` the loop ran out of steps."""
UnpickableCode = Literal["off_table", "tilted", "unreachable", "blocked"]
"""Why a cube cannot be picked: ``off_table``, ``tilted`` and ``unreachable`` (the arm alone cannot:
the cube is left out of the scenes sent to the service), ``blocked`` (every motion to pick it was
refused for the cubes around it, and no move left can finish the task)."""


class DemoSettings(BaseModel):
    """Everything ``pickgraph demo`` is run with: the one definition of each flag's default and help."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    objects: int = Field(
        12, ge=1, le=MAX_DEMO_OBJECTS, description=f"cubes in the task, 1..{MAX_DEMO_OBJECTS}"
    )
    types: int = Field(4, ge=1, description="cube types (colours) in the task, 1..--objects")
    seed: int = Field(0, description="seed of the task layout")
    filtered: bool = Field(
        False,
        description="draw only tasks that direct moves can finish (the paper's generator); "
        "default: unfiltered",
    )
    cell: str = Field(
        "sapien",
        description="robot cell: a pickgraph.sim plugin (sapien: physics; kinematic moves cubes exactly)",
    )
    cell_file: Path | None = Field(
        None,
        description="the cell description (JSON or TOML; see proto/cell.py): cube edge, table, palette, "
        "cameras; default: the world of proto/world.py",
    )
    motion: str = Field("panda", description="motion backend: a pickgraph.motion plugin")
    model: Path | None = Field(None, description="model path (default: the shipped model)")
    guard: bool = Field(True, description="execute the raw GNN's decisions (the guard off)")
    rgbd: bool = Field(
        False,
        description="show the service pictures, not scene graphs: RGB-D frames of the cell's cameras "
        "(ray-cast; drawn by the cell with --render), read by the service's hsv perception plugin; "
        "when the fixed camera's view cannot be right, the loop looks again with the wrist camera",
    )
    render: bool = Field(
        False,
        description="with --rgbd: pictures drawn by the cell's renderer (sapien: SAPIEN's rasteriser, "
        "the robot in view; the first picture of a process takes 10-50 s) instead of ray casting",
    )
    fault: Literal["knock", "drop"] | None = Field(
        None,
        description="sapien cell: knock a stack over (knock) or drop the carried cube on its way (drop) at "
        "step --fault-step, seeded by --seed; the loop looks again and goes on (a cube it cannot pick is "
        "left out; if the goals need it, the episode ends needs_help, exit code 3)",
    )
    fault_step: int = Field(3, description="the step --fault happens at")

    @field_validator("types")
    @classmethod
    def _one_cube_per_type_at_least(cls, types: int, info: ValidationInfo) -> int:
        objects = info.data.get("objects")  # absent: --objects itself was refused
        if objects is not None and types > objects:
            raise PydanticCustomError(
                "too_many_types",
                "must be 1..{objects} (the cubes), got {types}",
                {"objects": objects, "types": types},
            )
        return types

    @field_validator("render")
    @classmethod
    def _pictures_need_rgbd(cls, render: bool, info: ValidationInfo) -> bool:
        if render and not info.data.get("rgbd"):
            raise PydanticCustomError("render_without_rgbd", "needs --rgbd (pictures are only shown with it)")
        return render


_FLAGS = {
    "--objects": "objects", "--types": "types", "--seed": "seed", "--filtered": "filtered", "--cell": "cell",
    "--cell-file": "cell_file", "--motion": "motion", "--model": "model", "--no-guard": "guard",
    "--rgbd": "rgbd", "--render": "render", "--fault": "fault", "--fault-step": "fault_step",
}  # fmt: skip
"""Flag -> DemoSettings field: defaults and help come from the field."""
_METAVARS = {"cell": "NAME", "cell_file": "FILE", "motion": "NAME", "model": "PATH"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    for flag, field in _FLAGS.items():
        extra = {"metavar": _METAVARS[field]} if field in _METAVARS else {}
        add_flag(parser, flag, DemoSettings, field, negate=field == "guard", **extra)


def settings_of(args: argparse.Namespace) -> DemoSettings:
    """The parsed flags as settings; ValidationError names the field (see :func:`flag_error`)."""
    return DemoSettings(**values(args, DemoSettings))


def _at(cubes: SceneGraph, spot: Sequence[float] | None, edge: float) -> str | None:
    """The id of the cube at ``spot`` (within half an edge), if one is there."""
    if spot is None:
        return None
    for e in cubes.entities:
        if e.kind == "object" and np.linalg.norm(np.subtract(e.position, spot)) < edge / 2:
            return e.id
    return None


@dataclasses.dataclass
class HeldBack:
    """Cubes taken out of their goals to clear the way for refused moves (the guard sets placed
    cubes aside when a refusal names one, or one under them). Until one of the refused cubes has
    been moved, every move of a held cube is avoided, and so is refilling the goal it came out of —
    else the guard would build straight back what was in the way. Cubes are found again by where
    they are (a camera's ids are its own from one picture to the next)."""

    entries: list[tuple[tuple[float, ...], str, int, list[tuple[float, ...]]]] = dataclasses.field(
        default_factory=list
    )
    """(where the held cube was set aside, the goal it came out of, that goal's type, where the
    cubes whose moves were refused stood)."""

    def hold(
        self, reply: DecideReply, shown: SceneGraph, refused: list[AvoidMove], cubes: SceneGraph, edge: float
    ) -> None:
        """After a set-aside: hold the cube back if it came out of a goal, for the ``refused`` moves
        (of the ``cubes`` as they were) that named something in the way."""
        from pickgraph.service.convert import GOAL_ID_PREFIX

        assert reply.object is not None and reply.target is not None
        here = np.asarray(reply.object.position)
        where = {e.id: e.position for e in cubes.entities}
        # Its own refused moves (a set-aside spot it could not be put on) are not what it clears the
        # way for: as it moves they would end the hold at once.
        waiting = [
            where[m.object]
            for m in refused
            if m.blocker is not None and m.object in where and m.object != reply.object.id
        ]
        for goal in shown.entities:
            if np.linalg.norm(np.asarray(goal.position) - here) < edge / 2 and waiting:
                self.entries.append((reply.target.position, GOAL_ID_PREFIX + goal.id, goal.type, waiting))

    def avoid(self, cubes: SceneGraph, edge: float) -> list[AvoidMove]:
        """What the holds rule out now; a hold ends once one of its refused cubes has moved."""
        self.entries = [e for e in self.entries if all(_at(cubes, p, edge) for p in e[3])]
        out = []
        for spot, goal, goal_type, _ in self.entries:
            if (cube := _at(cubes, spot, edge)) is not None:
                why = "held back: it was taken out of a goal to clear the way for another move"
                out.append(AvoidMove(object=cube, stage="pick", reason=why))
            why = f"held open: {goal} was emptied to clear the way for another move"
            same_type = [c for c in cubes.entities if c.kind == "object" and c.type == goal_type]
            out += [AvoidMove(object=c.id, goal=goal, reason=why) for c in same_type]
        return out

    def waiting(self, cubes: SceneGraph, edge: float) -> list[str]:
        """The cubes the holds cleared the way for."""
        ids = (_at(cubes, p, edge) for _, _, _, positions in self.entries for p in positions)
        return sorted({cube for cube in ids if cube is not None})

    def release(self) -> None:
        self.entries.clear()


@dataclasses.dataclass
class Standing:
    """Motions the cell refused because a cube was in the way, kept from step to step while that
    cube and the refused one stay put (the refusal would come again), and the goals each would wall
    in: a refused placement into a goal (or a refused pick) defers placements into the unfilled goals
    above that site's level within the hand's ``footprint`` — built first, they would leave the hand
    no way in."""

    footprint: float
    entries: list[tuple[AvoidMove, tuple[float, ...], tuple[float, ...] | None]] = dataclasses.field(
        default_factory=list
    )
    """Each refusal with where its object and its blocker were."""

    def add(self, refused: list[AvoidMove], cubes: SceneGraph) -> None:
        where = {e.id: e.position for e in cubes.entities}
        known = {(m.goal, m.stage, m.target, position) for m, position, _ in self.entries}
        for move in refused:
            if move.blocker is None or move.object not in where:
                continue
            key = (move.goal, move.stage, move.target, where[move.object])
            if key not in known:
                known.add(key)
                self.entries.append((move, where[move.object], where.get(move.blocker)))

    def moves(self, cubes: SceneGraph, edge: float) -> list[AvoidMove]:
        """The refusals that stand, with the cubes' ids of this picture; the rest are dropped."""
        out, kept = [], []
        for move, position, blocker in self.entries:
            cube, in_way = _at(cubes, position, edge), _at(cubes, blocker, edge)
            if cube is not None and in_way is not None:
                kept.append((move, position, blocker))
                out.append(move.model_copy(update={"object": cube, "blocker": in_way}))
        self.entries = kept
        return out

    def deferred(self, cubes: SceneGraph, shown: SceneGraph, edge: float) -> list[AvoidMove]:
        """Placements into the unfilled goals that would wall in a standing refused goal."""
        from pickgraph.service.convert import GOAL_ID_PREFIX

        goals = {GOAL_ID_PREFIX + g.id: g for g in shown.entities}
        walled: list[tuple[str, tuple[float, ...]]] = []  # (what was refused, the site)
        for move, position, _ in self.entries:
            if move.stage == "pick":  # the refused cube's site, while it is there
                walled.append((f"the pick of {move.object}", position))
            elif move.goal in goals and _at(cubes, goals[move.goal].position, edge) is None:
                walled.append((f"goal {goals[move.goal].id}", goals[move.goal].position))
        out = []
        for goal in shown.entities:
            if _at(cubes, goal.position, edge) is not None:
                continue
            for what, site in walled:
                near = np.linalg.norm(np.subtract(goal.position[:2], site[:2])) < self.footprint
                if near and goal.position[2] > site[2] + edge / 2:
                    why = f"deferred: built first, it would wall in {what} (refused)"
                    out += [
                        AvoidMove(object=c.id, goal=GOAL_ID_PREFIX + goal.id, reason=why)
                        for c in cubes.entities
                        if c.kind == "object" and c.type == goal.type
                    ]
                    break
        return out


def _report(sight, say: Callable[[str], None]) -> None:  # type: ignore[no-untyped-def]
    """Say what looking again did, and what is still in doubt."""
    for line in sight.result.looks:
        say(f"  looked again: {line}")
    for doubt in sight.result.doubts:
        say(f"  still in doubt: {doubt}")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class SetUpError(Exception):
    """The demo cannot start (a bad cell, task or plugin): a one-line reason; the exit code is 2."""


class _Stop(Exception):
    """The loop gives up before the goal configuration: how (``code``) and why (the message)."""

    def __init__(self, code: EndCode, message: str) -> None:
        super().__init__(message)
        self.code: EndCode = code


@dataclasses.dataclass(frozen=True)
class Unpickable:
    """A cube that cannot be picked, and why."""

    id: str
    type: int
    position: tuple[float, float, float]
    code: UnpickableCode
    reason: str
    """Why, for people: a clause that follows the cube's name and place."""

    def __str__(self) -> str:
        x, y, _ = self.position
        return f"cube {self.id} (type {self.type}) at x={x:.3f}, y={y:.3f} m {self.reason}"


@dataclasses.dataclass
class Pickable:
    """Which cubes of a scene can still be picked, by the checks a cube must pass, in order: on the
    cell's table (within its extent, and not below its top: a cube that fell off it is out), resting
    on a face (tilted by at most ``TILT_TOL_DEG``, as the service's scene check), and within the
    arm's reach where the motion plugin is a ``ReachCheck``. The table is the region, not the
    workspace: a cube beside the workspace is picked like any other."""

    cell: CellDescription
    reach: ReachCheck | None
    _answers: dict[tuple[float, ...], Reach] = dataclasses.field(default_factory=dict)
    """``can_reach``'s answers by pose (to 0.1 mm): a cube that stays put is not asked about again."""

    def left_out(self, cubes: SceneGraph) -> list[Unpickable]:
        from pickgraph.policy.scene import Scene

        if not cubes.entities:
            return []
        scene = Scene.from_arrays(
            [e.id for e in cubes.entities],
            len(cubes.entities),
            np.array([e.type for e in cubes.entities]),
            np.array([e.position for e in cubes.entities]),
            np.array([e.orientation for e in cubes.entities]),
        )
        out = []
        for e, tilt in zip(cubes.entities, scene.tilt_deg(), strict=True):  # tilt: the service's measure
            code, reason = self._why_not(e.position, e.orientation, float(tilt))
            if code is not None:
                out.append(Unpickable(e.id, e.type, tuple(e.position), code, reason))  # type: ignore[arg-type]
        return out

    def _why_not(
        self, position: Sequence[float], orientation: Sequence[float], tilt: float
    ) -> tuple[UnpickableCode | None, str]:
        x, y, z = position
        (x0, x1), (y0, y1) = self.cell.table_x_m, self.cell.table_y_m
        if not (x0 <= x <= x1 and y0 <= y <= y1) or z < self.cell.table_z_m:
            table = f"x {x0}..{x1}, y {y0}..{y1} m, top at z={self.cell.table_z_m} m"
            return "off_table", f"fell off the table (z={z:.3f} m; the table: {table})"
        if tilt > TILT_TOL_DEG:
            return "tilted", (
                f"is tilted {tilt:.0f}° from resting on a face (at most {TILT_TOL_DEG:.0f}°): "
                "a top-down grasp cannot take it"
            )
        if self.reach is None:
            return None, ""
        key = tuple(round(v, 4) for v in (*position, *orientation))
        if key not in self._answers:
            self._answers[key] = self.reach.can_reach(position, orientation)
        answer = self._answers[key]
        if answer.ok:
            return None, ""
        return "unreachable", f"where the arm cannot reach it ({answer.code}: {answer.reason})"


def _short(cubes: SceneGraph, goals: Counter[int]) -> dict[int, tuple[int, int]]:
    """The types with fewer cubes in ``cubes`` than the ``goals`` of that type: type -> (cubes, goals)."""
    have = Counter(e.type for e in cubes.entities)
    return {t: (have[t], n) for t, n in goals.items() if have[t] < n}


def _without(cubes: SceneGraph, out: Sequence[Unpickable]) -> SceneGraph:
    gone = {c.id for c in out}
    return cubes.model_copy(update={"entities": [e for e in cubes.entities if e.id not in gone]})


@dataclasses.dataclass
class EpisodeReport:
    """What one closed-loop episode did."""

    goals: int
    filled: int = 0
    set_asides: int = 0
    planned_set_asides: int | None = None
    decide_ms: list[float] = dataclasses.field(default_factory=list)
    plan_ms: list[float] = dataclasses.field(default_factory=list)
    robot_s: float = 0.0
    knocked: list[str] = dataclasses.field(default_factory=list)
    """Cubes the cell reports moved without being picked, over the whole episode."""
    judged: int = 0
    """Steps in a state that placements alone can finish, where the network's own pair was judged."""
    valid: int = 0
    """Of those, steps whose network pair was a valid move: the paper's accuracy with replay is
    ``valid / judged`` (a wrong pair is replaced, here by the guard's move)."""
    correct: int = 0
    """Of those, steps whose network pair was a good move (valid, and placements alone can still
    finish): strict accuracy."""
    stopped: str | None = None
    """Why the loop stopped before the goal configuration was reached, if it did."""
    ended: EndCode | None = None
    """How the episode ended, as a code (``stopped`` says why)."""
    left_out: list[Unpickable] = dataclasses.field(default_factory=list)
    """Every cube left out of the scenes sent to the service (each once, by id and code)."""
    help: list[Unpickable] = dataclasses.field(default_factory=list)
    """With ``ended`` ``needs_help``: the cubes a person must see to."""
    beside_workspace: list[str] = dataclasses.field(default_factory=list)
    """Cubes kept in the task while outside the workspace (knocked or dropped there), each once."""

    @property
    def completed(self) -> bool:
        return self.filled == self.goals

    @property
    def exit_code(self) -> int:
        """``pickgraph demo``'s: 0 completed, ``EXIT_NEEDS_HELP`` when a person must help, else 1."""
        if self.completed:
            return 0
        return EXIT_NEEDS_HELP if self.ended == "needs_help" else 1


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
    planned = f" of {report.planned_set_asides} planned" if report.planned_set_asides is not None else ""
    print(
        f"goal configuration reached: {report.filled}/{report.goals} goals filled by a cube of their type; "
        f"{report.set_asides} set-aside{'' if report.set_asides == 1 else 's'} executed{planned}; "
        f"decide p50 {np.median(report.decide_ms):.1f} ms (client round trip), motion planning p50 "
        f"{np.median(report.plan_ms) if report.plan_ms else float('nan'):.0f} ms, "
        f"robot time {report.robot_s:.1f} s"
    )
    if not report.completed and report.stopped:
        print(f"ended {report.ended}: {report.stopped}")
    return report.exit_code


def _visits(visited: list[SceneGraph], cubes: SceneGraph, edge: float) -> int:
    """How many of the ``visited`` scenes had these cubes: as many of each type, each within half an
    edge of one of its type."""

    def same(a: SceneGraph, b: SceneGraph) -> bool:
        return len(a.entities) == len(b.entities) and all(
            any(
                f.type == e.type and np.linalg.norm(np.subtract(f.position, e.position)) < edge / 2
                for f in b.entities
            )
            for e in a.entities
        )

    return sum(same(cubes, earlier) for earlier in visited)


def _blocked(avoid: list[AvoidMove], cubes: SceneGraph) -> list[Unpickable]:
    """The cubes whose every pick the motion plugin refused (the ``avoid`` moves at the pick stage,
    the demo's own holds aside), once each, with the refusal."""
    where = {e.id: e for e in cubes.entities}
    out: dict[str, Unpickable] = {}
    for move in avoid:
        if move.stage == "pick" and move.object in where and not move.reason.startswith("held "):
            e = where[move.object]
            why = f"cannot be picked ({move.reason})"
            out.setdefault(e.id, Unpickable(e.id, e.type, tuple(e.position), "blocked", why))  # type: ignore[arg-type]
    return list(out.values())


def _note_beside(report: EpisodeReport, cubes: SceneGraph, cell: CellDescription) -> None:
    """Add the ``cubes`` outside the cell's workspace to ``report.beside_workspace``."""
    (x0, x1), (y0, y1) = cell.workspace_x_m, cell.workspace_y_m
    for e in cubes.entities:
        x, y, _ = e.position
        if not (x0 <= x <= x1 and y0 <= y <= y1) and e.id not in report.beside_workspace:
            report.beside_workspace.append(e.id)


def _leave_out(
    report: EpisodeReport,
    out: list[Unpickable],
    short: dict[int, tuple[int, int]],
    say: Callable[[str], None],
) -> None:
    """Say which cubes are left out (each once); raise ``_Stop`` (``needs_help``) when the goals
    need one: its type has fewer cubes left than goals."""
    known = {(c.id, c.code) for c in report.left_out}
    for cube in out:
        if (cube.id, cube.code) not in known:
            report.left_out.append(cube)
            spare = "" if cube.type in short else "; a spare: the cubes left are enough for the goals"
            say(f"  left out: {cube}{spare}")
    if needed := [cube for cube in out if cube.type in short]:
        counts = ", ".join(
            f"{short[t][0]} type-{t} cubes left for {short[t][1]} goals" for t in sorted(short)
        )
        raise _needs_help(report, needed, "the goals need", f" ({counts})")


def _needs_help(report: EpisodeReport, cubes: list[Unpickable], clause: str, tail: str = "") -> _Stop:
    """The ``needs_help`` end naming ``cubes`` (kept in ``report.help``): '<cube>; <cube>; ``clause``
    it/them``tail``'."""
    report.help = cubes
    it = "it" if len(cubes) == 1 else "them"
    return _Stop("needs_help", f"{'; '.join(map(str, cubes))}; {clause} {it}{tail}")


def _judge(report: EpisodeReport, planner: Planner, goal: SceneGraph, truth: SceneGraph, edge: float) -> None:
    """Score the network's own pair on the cell's true state, where placements alone can finish it."""
    from pickgraph.policy.scene import Feasibility, TaskState
    from pickgraph.service.convert import scene_of_goal

    scene = scene_of_goal(goal, truth, edge)
    state = TaskState.of(scene)
    search = Feasibility(state.layout)
    if state.done or not search.completable(state):
        return
    raw = planner.decide(scene, guard=False)
    report.judged += 1
    if raw.object is not None and raw.goal is not None:
        obj, goal_index = scene.ids.index(raw.object.id), scene.ids.index(raw.goal.id) - scene.n_objects
        report.valid += state.is_valid(obj, goal_index)
        report.correct += (obj, goal_index) in search.good_moves(state)


def draw_task(
    options: DemoSettings, description: CellDescription, n_types: int, stack_room_m: float | None
) -> Scene:
    """The task of ``options`` as a user would set it up in the cell: no stack taller than the arm
    reaches, stacks as far apart as the hand needs to reach down between two (``stack_room_m``, a
    motion plugin's; the generator's spacing where it says none). Raises SetUpError."""
    from pickgraph.policy.generator import TaskSpec, sample_task, sample_unfiltered_task

    spec = TaskSpec(
        type_slots=n_types,
        types=(options.types,) * 2,
        objects=(options.objects,) * 2,
        region="anywhere",
        edge=description.cube_edge_m,
        table_z=description.table_z_m,
        max_stack=description.max_stack_cubes,
        stack_spacing=max(TaskSpec.stack_spacing, stack_room_m or 0.0),
    )
    draw = sample_task if options.filtered else sample_unfiltered_task
    try:
        return draw(spec, np.random.default_rng(options.seed))
    except ValueError as exc:  # e.g. more cubes than the cell's stacks can hold
        raise SetUpError(f"{exc} (the cell's max_stack_m is {description.max_stack_m} m)") from None


def play(
    options: DemoSettings,
    description: CellDescription,
    planner: Planner,
    say: Callable[[str], None] = print,
    judge: bool = False,
    task: Scene | None = None,
) -> EpisodeReport:
    """One closed-loop episode: the task of ``options`` in its cell (``task``: this one instead of the
    one drawn), through a service of ``planner`` (``judge``: also score the network's own pair at
    each step). Raises SetUpError before it starts; every other way it ends is in the report."""
    from pickgraph.clients.client import PickgraphClient, PickgraphError
    from pickgraph.looking import Camera, CellCameras, infer_placed
    from pickgraph.plugins import registry
    from pickgraph.plugins.perception.hsv import HsvDepthPerception
    from pickgraph.proto.frames import RgbdFrame
    from pickgraph.proto.messages import AvoidMove, Pose
    from pickgraph.proto.motion import MotionRequest
    from pickgraph.service.convert import graph_of
    from pickgraph.service.server import PlannerService
    from pickgraph.service.settings import ServiceSettings

    context = {"cell": description, "n_types": planner.n_types}  # for plugin factories that take them
    if options.types > planner.n_types:
        raise SetUpError(f"the model knows {planner.n_types} types, the task asks for {options.types}")
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    try:
        motion = registry.load("motion", options.motion, context)
    except registry.PluginError as exc:
        raise SetUpError(str(exc)) from None
    if task is None:
        room = motion.stack_room_m if isinstance(motion, StatesHandRoom) else None
        task = draw_task(options, description, planner.n_types, room)
    graph = graph_of(task)
    pickable = Pickable(description, motion if isinstance(motion, ReachCheck) else None)
    try:
        cell = registry.load(
            "sim",
            options.cell,
            context,
            **({"fault_seed": options.seed} if options.fault else {}),
            **({"render": True} if options.render else {}),
        )
    except registry.PluginError as exc:
        raise SetUpError(str(exc)) from None
    renders = cell if isinstance(cell, RendersPictures) else None
    faults = cell if isinstance(cell, InjectsFaults) else None
    for wanted, has, lacks in (
        (options.render, renders, "draws no pictures"),
        (options.fault, faults, "injects no faults"),
    ):
        if wanted and has is None:
            cell.close()
            raise SetUpError(f"cell {options.cell!r} {lacks}")

    def pictures(goal: bool) -> Camera:
        """The cell's own pictures: of the goal configuration, or of the cubes as they are."""
        assert renders is not None
        return lambda name, link_pose: renders.picture(name, goal=goal, link_pose=link_pose)

    settings = ServiceSettings(listen=(endpoint,), instance="demo")
    perception = registry.load("perception", "hsv", context) if options.rgbd else None
    eyes = (
        CellCameras(description, HsvDepthPerception(cell=description, n_types=planner.n_types))
        if options.rgbd
        else None
    )
    say(
        f"service on {endpoint} with model {planner.model_id}; "
        f"cell {options.cell!r}, motion {options.motion!r}"
    )
    with (
        PlannerService(planner, settings, perception, "hsv" if options.rgbd else None, description) as _,
        PickgraphClient(connect=[endpoint], timeout=10.0) as client,
    ):
        cell.reset(graph)
        if options.render:
            say(f"pictures drawn by: {getattr(cell, 'renderer', options.cell)}")
        goal = cell.goal_configuration()  # the one-shot picture of the goal configuration
        # With cameras, the client memorises the goal configuration as the service reads it, once.
        shown = goal
        if eyes:
            sight = eyes.see(pictures(goal=True) if options.render else goal)
            _report(sight, say)
            shown = sight.result.scene.graph() if sight.looked_again else client.perceive(sight.frame).scene
        expected = Counter(e.type for e in shown.entities)  # each goal needs one cube of its type
        n_types = len({e.type for e in graph.entities if e.kind == "object"})
        say(f"task: {task.n_objects} cubes of {n_types} types, {len(goal.entities)} goals shown once")
        report, outlook = EpisodeReport(goals=len(goal.entities)), None
        decide_ms, plan_ms = report.decide_ms, report.plan_ms
        placed: list[tuple[int, tuple[float, float, float]]] = []  # where cubes were put, by type
        held_back = HeldBack()
        visited: list[SceneGraph] = []  # the cubes at the start of each step
        standing = Standing(
            motion.footprint_radius_m if isinstance(motion, StatesHandRoom) else DEFAULT_FOOTPRINT_M
        )
        # A plan sets each cube aside at most once; clearing the way for refused motions takes more.
        try:
            for step in range(1, 5 * task.n_objects + 2):
                if options.fault and faults is not None and step == options.fault_step:
                    moved = faults.knock() if options.fault == "knock" else faults.drop_next()
                    say(f"  fault: {options.fault}" + (f" ({', '.join(moved)} moved)" if moved else ""))
                current: SceneGraph | RgbdFrame = cell.observe()
                if judge:
                    truth = _without(current, pickable.left_out(current))
                    if not _short(truth, expected):  # else the episode ends needs_help below
                        _judge(report, planner, goal, truth, description.cube_edge_m)
                around = current  # the cubes the motion keeps clear of: as the cameras see them, with --rgbd
                if eyes:  # the client knows the cubes only from the pictures
                    sight = eyes.see(pictures(goal=False) if options.render else current, expected)
                    _report(sight, say)
                    around = sight.result.scene.graph()
                    implied = infer_placed(around, expected, placed, description.cube_edge_m)
                    for cube in implied:
                        say(f"  inferred: a type-{cube.type} cube at {cube.position} (put there, unseen)")
                    around = around.model_copy(update={"entities": [*around.entities, *implied]})
                    current = around if sight.looked_again or implied else sight.frame
                out = pickable.left_out(around)
                kept = _without(around, out)
                _note_beside(report, kept, description)
                if out:
                    current = kept  # the motion still keeps clear of them: they are there
                    _leave_out(report, out, _short(kept, expected), say)
                edge = description.cube_edge_m
                # The moves refused at this step are added as they come.
                avoid = [*held_back.avoid(around, edge), *standing.moves(around, edge)]
                if _visits(visited, around, edge) >= MAX_VISITS:  # the guard goes round in circles
                    if blocked := _blocked(avoid, around):
                        raise _needs_help(report, blocked, "the moves left go round in circles without")
                    raise _Stop("no_progress", f"the cubes are where they were {MAX_VISITS} times before")
                visited.append(around)
                deferred = standing.deferred(around, shown, edge)
                refusals = 0
                while True:
                    t0 = time.perf_counter()
                    try:
                        reply = client.decide(
                            goal=shown, current=current, guard=options.guard, scores=False,
                            avoid=avoid + deferred, build_order="low_first",  # the hand needs room
                            clear_for=held_back.waiting(around, edge),
                        )  # fmt: skip
                    except PickgraphError as error:  # e.g. a camera that cannot see a cube behind a stack
                        hint = " (after looking again: see the doubts above)" if eyes else ""
                        raise _Stop(
                            "service_error", f"service refused the step: {error.code}: {error.message}{hint}"
                        ) from None
                    decide_ms.append((time.perf_counter() - t0) * 1e3)
                    if outlook is None and reply.outlook is not None:
                        outlook = reply.outlook
                        report.planned_set_asides = outlook.set_asides
                        needed = "none" if outlook.direct else f"{outlook.set_asides}"
                        exact = "" if outlook.exact else f" (bounded search: at least {outlook.lower_bound})"
                        complete = f"completable {outlook.completable}"
                        say(f"  outlook: {complete}, set-asides needed: {needed}{exact}")
                    if reply.status == "deadlock" and (deferred or held_back.entries):  # all that is left
                        say("  deferred and held-back moves taken up again: nothing else is left")
                        deferred, avoid = [], [m for m in avoid if not m.reason.startswith("held ")]
                        held_back.release()
                        continue
                    if reply.status != "ok":
                        break
                    assert reply.object is not None and reply.target is not None
                    where = reply.goal.id if reply.goal is not None else "the table (set aside)"
                    picked = Pose(position=reply.object.position, orientation=reply.object.orientation)
                    put = Pose(position=reply.target.position, orientation=reply.target.orientation)
                    request = MotionRequest.among(picked, put, cell.joint_positions, around)
                    t0 = time.perf_counter()
                    try:
                        trajectory = motion.plan(request)
                        break
                    except Exception as exc:  # a refusal carries a code: ask the service for another move
                        code = getattr(exc, "code", type(exc).__name__)
                        # A MotionError's str starts with its code; its message does not.
                        message = getattr(exc, "message", None) or str(exc)
                        say(f"  motion refused {reply.object.id} -> {where}: {code}: {message}")
                        refusals += 1
                        if refusals > MAX_REFUSALS_PER_STEP:
                            raise _Stop("motion_refused", f"{refusals} motions refused in one step") from None
                        # A refused set-aside rules out its spot; a refused placement, the move.
                        goal_id = reply.goal.id if reply.goal is not None else None
                        spot = reply.target.position if goal_id is None else None
                        why = f"{code}: {message}"[:500]
                        blocker = getattr(
                            exc, "entity", None
                        )  # the cube in the way, if the refusal names one
                        stage = "pick" if getattr(exc, "stage", None) == "pick" else "place"
                        refused = AvoidMove(
                            object=reply.object.id, goal=goal_id, target=spot, blocker=blocker, stage=stage,
                            reason=why,
                        )  # fmt: skip
                        avoid.append(refused)
                if reply.status != "ok":
                    say(f"  service: {reply.status}{': ' + reply.correction if reply.correction else ''}")
                    if reply.status == "deadlock" and (blocked := _blocked(avoid, around)):
                        raise _needs_help(report, blocked, "no move can finish the task without")
                    report.ended = reply.status
                    if reply.status != "done":
                        report.stopped = f"service: {reply.status}: {reply.correction}"
                    break
                plan_ms.append((time.perf_counter() - t0) * 1e3)
                standing.add(avoid, around)  # before the move: where the cubes were when refused
                done = cell.execute(trajectory)
                if reply.action == "place":
                    placed.append((reply.object.type, reply.target.position))
                else:
                    held_back.hold(reply, shown, avoid, around, edge)
                report.robot_s += done.duration_s
                report.set_asides += reply.action == "set_aside"
                report.knocked += done.knocked
                note = f"  [{'why' if reply.action == 'set_aside' else 'corrected'}: {reply.correction}]"
                say(
                    f"  {step:2d}. {reply.object.id} (type {reply.object.type}) -> {where}: "
                    f"decide {decide_ms[-1]:.1f} ms, plan {plan_ms[-1]:.0f} ms, robot {done.duration_s:.1f} s"
                    f"{'  ' + done.message if done.message else ''}{note if reply.corrected else ''}"
                )
            else:
                report.ended, report.stopped = "out_of_steps", f"no goal configuration after {step} steps"
        except _Stop as stop:
            report.ended, report.stopped = stop.code, str(stop)
            say(f"  {stop.code}: {stop}")
        final = cell.observe()
    cell.close()
    cubes = [(np.array(e.position), e.type) for e in final.entities]
    report.filled = sum(
        any(
            t == g.type and np.linalg.norm(p - np.array(g.position)) < description.cube_edge_m / 2
            for p, t in cubes
        )
        for g in goal.entities
    )
    return report
