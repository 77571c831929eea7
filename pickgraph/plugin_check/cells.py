"""The checks of a cell (sim) plugin: reset, observe, execute planned moves, faults, close."""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from pickgraph.plugin_check.motion import (
    BESIDE_TOL_M,
    fingertip_at_pick_and_place,
    grasp_and_release,
    samples_well_formed,
)
from pickgraph.plugin_check.report import Failed, Rows, Stop, raised
from pickgraph.plugin_check.scenes import Layout, physical, xyz
from pickgraph.plugins import registry
from pickgraph.proto.cell import CellDescription
from pickgraph.proto.messages import EntityMsg, Pose, SceneGraph
from pickgraph.proto.motion import (
    ExecutionReport,
    GripperCommand,
    JointTrajectory,
    MotionRequest,
    Segment,
)
from pickgraph.proto.plugins import InjectsFaults

RELEASE_ABOVE_M = 0.007
"""The cell checks release the cube this far above where it must come to rest."""
SETTLED_TOL_M = 0.002
"""A released cube rests within 2 mm of its resting height (the table top, or the cube under it)."""
SETTLED_XY_TOL_EDGES = 0.25
"""... and within a quarter edge of where it was put, in the table's plane."""
MOVED_M = 0.005
"""A cube that moved farther than this was moved: ``knocked`` must name it."""
STILL_M = 0.0005
"""A cube that moved less than this stayed put: ``knocked`` must not name it."""
JOINTS_TOL = 0.02
"""After ``execute`` the cell's joints are within this (rad or m) of the trajectory's end."""
PATH_SPEED_M_S = 0.2
"""The fingertip's speed on the checker's own path (cells without a motion plugin that pairs)."""


def _cell_task(layout: Layout) -> SceneGraph:
    """Four cubes (a stack of two, two alone) and three goals (a stack of two, one alone)."""
    cube = layout.cube
    return SceneGraph(
        entities=[
            cube("a", "object", 0, -1.0, -1.0),
            cube("b0", "object", 1, 1.0, 1.0),
            cube("b1", "object", 0, 1.0, 1.0, 1),
            cube("c", "object", 1, -1.0, 1.0),
            cube("g0", "goal", 0, 0.0, -1.0),
            cube("g1", "goal", 1, 1.0, -1.0),
            cube("g2", "goal", 0, 1.0, -1.0, 1),
        ]
    )


def _same_cubes(got: SceneGraph, want: list[EntityMsg], by_id: bool, what: str) -> tuple[SceneGraph, str]:
    """``got`` holds the cubes of ``want``: same types, within SETTLED_TOL_M (by id, or by place)."""
    if not isinstance(got, SceneGraph):
        raise Failed(f"returned {type(got).__name__}, not SceneGraph")
    if len(got.entities) != len(want):
        raise Failed(f"{len(got.entities)} entities for the task's {len(want)} {what}")
    for w in want:
        if by_id:
            match = next((e for e in got.entities if e.id == w.id), None)
            if match is None:
                raise Failed(f"no entity with id {w.id!r}: ids stay those of the task")
        else:
            match = min(
                got.entities, key=lambda e: float(np.linalg.norm(np.subtract(e.position, w.position)))
            )
        off = float(np.linalg.norm(np.subtract(match.position, w.position)))
        if match.type != w.type or off > SETTLED_TOL_M:
            raise Failed(
                f"{w.id} (type {w.type} at {xyz(w.position)}) shows as type {match.type} at "
                f"{xyz(match.position)}"
            )
    if by_id and any(e.kind != "object" for e in got.entities):
        raise Failed("observe() returns entities of kind object")
    return got, f"{len(want)} {what} where the task put them"


def _joint_positions(cell: Any) -> tuple[list[float], str]:
    q = cell.joint_positions
    if not isinstance(q, list) or not q or not all(isinstance(v, float) and math.isfinite(v) for v in q):
        raise Failed(f"joint_positions is {q!r}: a non-empty list of finite floats")
    return q, f"{len(q)} joints"


Planner = Callable[[MotionRequest], JointTrajectory]


def _path_of(request: MotionRequest, joint_names: list[str]) -> JointTrajectory:
    """The checker's own trajectory for cells that follow the fingertip path: the joints stay where
    they are; the fingertip flies over everything, down onto the cube, grasps, up, over, down to the
    place and lets go, up again, at PATH_SPEED_M_S."""
    pick, place = np.asarray(request.pick.position), np.asarray(request.place.position)
    tops = [pick[2], place[2], *(o[2] for o in request.obstacles)]
    high = max(tops) + 0.05
    waypoints = [
        np.array([*pick[:2], high]),
        pick,
        pick,
        np.array([*pick[:2], high]),
        np.array([*place[:2], high]),
        place,
        place,
        np.array([*place[:2], high]),
    ]
    legs = [max(float(np.linalg.norm(b - a)) / PATH_SPEED_M_S, 0.2) for a, b in itertools.pairwise(waypoints)]
    arrivals = np.concatenate([[0.0], np.cumsum(legs)])
    times = np.append(np.arange(0.0, arrivals[-1], 0.01), arrivals[-1])
    tcp = np.stack([np.interp(times, arrivals, [w[k] for w in waypoints]) for k in range(3)], axis=1)
    still = [list(request.joint_positions)] * len(times)
    zeros = [[0.0] * len(request.joint_positions)] * len(times)
    down = (0.0, 1.0, 0.0, 0.0)
    return JointTrajectory(
        joint_names=joint_names,
        times=times.tolist(),
        positions=still,
        velocities=zeros,
        accelerations=zeros,
        gripper=[
            GripperCommand(t=0.0, width=0.08),
            GripperCommand(t=float(arrivals[1]), width=0.02, force=20.0),
            GripperCommand(t=float(arrivals[5]), width=0.08),
        ],
        segments=[Segment(name="pick_and_place", t_start=0.0, t_end=float(arrivals[-1]))],
        tcp_positions=[(p[0], p[1], p[2]) for p in tcp.tolist()],
        tcp_quaternions=[down] * len(times),
    )


def _pair(
    cell_name: str,
    description: CellDescription,
    context: Mapping[str, Any],
    motion: str | None,
    first: MotionRequest,
) -> tuple[Planner, str]:
    """What plans the moves the cell executes: ``--motion``, or the first installed motion plugin
    (the one named like the cell first) whose plan of the first move from the cell's joints keeps
    the contract (well-formed samples, the fingertip at the pick and the place), or else the
    checker's own fingertip path (for cells that move cubes along ``tcp_positions``)."""
    if motion is not None:
        plugin = registry.load("motion", motion, context)
        return plugin.plan, f"motion plugin {motion!r} (--motion)"
    for name in sorted(registry.available("motion"), key=lambda m: (m != cell_name, m)):
        try:
            plugin = registry.load("motion", name, context)
            trajectory = plugin.plan(first)
            samples_well_formed(trajectory, first)
            grasp, release = grasp_and_release(trajectory)[0]
            fingertip_at_pick_and_place(trajectory, first, grasp, release, description)
        except Exception:  # not this cell's robot, or not a motion to trust: try the next
            continue
        return plugin.plan, f"motion plugin {name!r}: it plans the first move from the cell's joints"
    names = [f"joint{k}" for k in range(len(first.joint_positions))]
    return functools.partial(_path_of, joint_names=names), (
        "the checker's fingertip path (no installed motion plugin plans from the cell's joints; "
        "the joints stay still: only cells that follow tcp_positions pass with it)"
    )


@dataclass
class _Move:
    label: str
    cube: str
    place: tuple[float, float, float]
    rest_z: float


def _execute(cell: Any, planner: Planner, move: _Move) -> tuple[tuple[SceneGraph, JointTrajectory], str]:
    """Plan the move from what the cell shows, execute it, and hold the report against what moved."""
    before = cell.observe()
    where = {e.id: e for e in before.entities}
    picked = where[move.cube]
    request = MotionRequest.among(
        Pose(position=picked.position, orientation=picked.orientation),
        Pose(position=move.place),
        cell.joint_positions,
        before,
    )
    try:
        trajectory = planner(request)
    except Exception as exc:
        raise Failed(f"the motion could not be planned, so nothing was executed: {raised(exc)}") from None
    report = cell.execute(trajectory)
    if not isinstance(report, ExecutionReport):
        raise Failed(f"execute() returned {type(report).__name__}, not ExecutionReport")
    after = cell.observe()
    now = {e.id: e for e in after.entities}
    if report.carried != move.cube:
        raise Failed(
            f"the report says it carried {report.carried!r}; the cube picked was {move.cube!r} "
            f"({report.message})"
        )
    moved = {
        i: float(np.linalg.norm(np.subtract(now[i].position, e.position)))
        for i, e in where.items()
        if i in now and i != move.cube
    }
    unnamed = sorted(i for i, d in moved.items() if d > MOVED_M and i not in report.knocked)
    if unnamed:
        raise Failed(f"cubes {unnamed} moved but knocked names {report.knocked}")
    still = sorted(i for i in report.knocked if moved.get(i, 0.0) < STILL_M)
    if still:
        raise Failed(f"knocked names {still}, which did not move")
    if report.released_at is not None:
        off = float(np.linalg.norm(np.subtract(report.released_at, now[move.cube].position)))
        if off > BESIDE_TOL_M:
            raise Failed(
                f"released_at {xyz(report.released_at)} is {1e3 * off:.1f} mm from where the cube is"
            )
    knocked = ", ".join(report.knocked) or "none"
    return (
        after,
        trajectory,
    ), f"carried {move.cube}, knocked {knocked}, {report.duration_s:.1f} s robot time"


def _settled(after: SceneGraph, move: _Move, edge: float) -> tuple[None, str]:
    cube = next(e for e in after.entities if e.id == move.cube)
    high = cube.position[2] - move.rest_z
    beside = float(np.linalg.norm(np.subtract(cube.position[:2], move.place[:2])))
    if abs(high) > SETTLED_TOL_M or beside > SETTLED_XY_TOL_EDGES * edge:
        raise Failed(
            f"{move.cube}, let go {1e3 * RELEASE_ABOVE_M:.0f} mm above its resting place, is at "
            f"{xyz(cube.position)}: {1e3 * high:+.1f} mm off its resting height, {1e3 * beside:.1f} mm "
            "beside the place"
        )
    return (
        None,
        f"{move.cube} rests {1e3 * high:+.1f} mm off its resting height, {1e3 * beside:.1f} mm beside",
    )


def _joints_after(cell: Any, trajectory: JointTrajectory) -> tuple[None, str]:
    q, _ = _joint_positions(cell)
    end = np.asarray(trajectory.positions[-1])
    if len(q) != len(end):
        raise Failed(f"{len(q)} joints after a trajectory of {len(end)}")
    off = float(np.max(np.abs(np.asarray(q) - end)))
    if off > JOINTS_TOL:
        raise Failed(f"the joints are {off:.4g} from where the trajectory ended (at most {JOINTS_TOL})")
    return None, f"within {off:.2g} of the trajectory's end"


def _stacks(cubes: SceneGraph, edge: float) -> list[tuple[str, str]]:
    """(top, under) of every cube resting on another."""
    return [
        (top.id, under.id)
        for top in cubes.entities
        for under in cubes.entities
        if np.linalg.norm(np.subtract(top.position[:2], under.position[:2])) < edge / 2
        and 0.5 * edge < top.position[2] - under.position[2] < 1.5 * edge
    ]


def _knocked(cell: Any, edge: float) -> tuple[None, str]:
    shown = cell.observe()
    stacks = ", ".join(f"{top} on {under}" for top, under in _stacks(shown, edge))
    before = {e.id: e.position for e in shown.entities}
    named = cell.knock()
    if not isinstance(named, list) or not all(isinstance(i, str) for i in named):
        raise Failed(f"knock() returned {named!r}, not a list of ids")
    after = {e.id: e.position for e in cell.observe().entities}
    moved = {i: float(np.linalg.norm(np.subtract(after[i], p))) for i, p in before.items() if i in after}
    if not named and stacks:
        raise Failed(f"knock() moved nothing, though stacks stand in the cell ({stacks})")
    unnamed = sorted(i for i, d in moved.items() if d > MOVED_M and i not in named)
    still = sorted(i for i in named if moved.get(i, 0.0) < STILL_M)
    if unnamed or still:
        raise Failed(f"knock() names {named}; moved: {sorted(i for i, d in moved.items() if d > STILL_M)}")
    return None, f"moved {', '.join(named) or 'nothing (no stack)'}"


def _dropped(cell: Any, planner: Planner, layout: Layout) -> tuple[None, str]:
    """After ``drop_next()`` the next move drops its cube on the way: it does not reach the place.
    The move: the cube most apart from the others, to the free spot most apart from them."""
    shown = cell.observe()
    covered = {under for _, under in _stacks(shown, layout.edge)}
    xy = {e.id: np.asarray(e.position[:2]) for e in shown.entities}

    def room(point: np.ndarray, but: str = "") -> float:
        return min((float(np.linalg.norm(point - p)) for i, p in xy.items() if i != but), default=math.inf)

    cube = max((e for e in shown.entities if e.id not in covered), key=lambda e: room(xy[e.id], e.id))
    spots = [layout.at(dx, dy) for dx, dy in ((0.0, -1.0), (1.0, -1.0), (0.0, 0.0), (-1.0, 0.0), (1.0, 0.0))]
    place = max(spots, key=lambda spot: room(np.asarray(spot[:2])))
    request = MotionRequest.among(
        Pose(position=cube.position, orientation=cube.orientation),
        Pose(position=place),
        cell.joint_positions,
        shown,
    )
    try:
        trajectory = planner(request)
    except Exception as exc:
        raise Failed(f"the move could not be planned, so nothing was executed: {raised(exc)}") from None
    cell.drop_next()
    report = cell.execute(trajectory)
    if not isinstance(report, ExecutionReport):
        raise Failed(f"execute() returned {type(report).__name__}, not ExecutionReport")
    now = next(e for e in cell.observe().entities if e.id == cube.id)
    short = float(np.linalg.norm(np.subtract(now.position[:2], place[:2])))
    if short < layout.edge:
        raise Failed(f"after drop_next() {cube.id} still reached its place")
    return None, f"{cube.id} fell {1e3 * short:.0f} mm short of its place ({report.message or 'no message'})"


def check_cell(
    rows: Rows,
    cell: Any,
    name: str,
    description: CellDescription,
    context: Mapping[str, Any],
    motion: str | None,
) -> None:
    layout = Layout(description, int(context["n_types"]))
    task = _cell_task(layout)
    objects = [e for e in task.entities if e.kind == "object"]
    goals = [e for e in task.entities if e.kind == "goal"]
    edge = layout.edge
    try:
        rows.need("reset", lambda: (cell.reset(task), f"{len(objects)} cubes, {len(goals)} goals"))
        rows.check(
            "goal_configuration: the task's goals",
            lambda: _same_cubes(cell.goal_configuration(), goals, False, "goals"),
        )
        rows.need("observe: the task's cubes", lambda: _same_cubes(cell.observe(), objects, True, "cubes"))
        start = rows.need("joint_positions", functools.partial(_joint_positions, cell))
        on_table = _Move(
            "onto the table", "a", layout.at(0.0, -1.0, 0, RELEASE_ABOVE_M), layout.at(0.0, -1.0)[2]
        )
        on_cube = _Move(
            "onto a cube", "a", layout.at(-1.0, 1.0, 1, RELEASE_ABOVE_M), layout.at(-1.0, 1.0, 1)[2]
        )
        first = MotionRequest.among(
            Pose(position=objects[0].position, orientation=objects[0].orientation),
            Pose(position=on_table.place),
            start,
            cell.observe(),
        )
        planner = rows.need("motion", functools.partial(_pair, name, description, context, motion, first))
        last: JointTrajectory | None = None
        for move in (on_table, on_cube):
            done = rows.need(f"execute ({move.label})", functools.partial(_execute, cell, planner, move))
            after, last = done
            rows.check(
                f"  settles {move.label} (let go {1e3 * RELEASE_ABOVE_M:.0f} mm above)",
                functools.partial(_settled, after, move, edge),
            )
        rows.check("observe: a physical scene", lambda: physical(cell.observe(), description))
        if last is not None:
            rows.check(
                "joint_positions: where the trajectory ended", functools.partial(_joints_after, cell, last)
            )
        if isinstance(cell, InjectsFaults):
            # The knock first: the drop's falling cube could topple the stacks it needs.
            rows.check(
                "InjectsFaults: knock names the cubes that moved", functools.partial(_knocked, cell, edge)
            )
            rows.check(
                "InjectsFaults: drop_next drops the cube", functools.partial(_dropped, cell, planner, layout)
            )
        else:
            rows.add("InjectsFaults", "SKIP", "not offered (optional: knock, drop_next)")
    except Stop as stop:
        rows.stopped(stop)
    finally:  # the contract: close is called once, also after a failure
        rows.check("close", lambda: (cell.close(), "closed"))
