"""Check an installed perception, motion or cell plugin against pickgraph's plugin contract.

``pickgraph plugin check KIND NAME``: a conformance run for plugin authors. It loads the plugin
the way pickgraph does (its entry point, through ``pickgraph.plugins.registry``, with the cell
description and the model's types), calls it on scenes whose truth it knows, and prints one row
per check: PASS, FAIL or SKIP (an optional capability not offered), with a detail. The contract is
``pickgraph/proto/plugins.py``; docs/plugins.md walks through one plugin of each kind.

From pytest, in a plugin's own package::

    from pickgraph.plugin_check import check_plugin

    def test_my_plugin_keeps_the_contract():
        check_plugin("motion", "gantry").assert_ok()  # AssertionError with the table
"""

from __future__ import annotations

import argparse
import functools
import itertools
import math
import sys
import time
import traceback
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, Literal, TypeVar, cast

import numpy as np

from pickgraph.plugins import registry
from pickgraph.plugins.sim.camera import RayCastCamera
from pickgraph.proto.cell import CellDescription, CellError, look_at
from pickgraph.proto.frames import RgbdFrame, check_scene_frame
from pickgraph.proto.geometry import yaw_quaternion
from pickgraph.proto.messages import CameraInfo, EntityMsg, Pose, SceneGraph
from pickgraph.proto.motion import (
    ExecutionReport,
    FailureCode,
    GripperCommand,
    JointTrajectory,
    MotionRefusal,
    MotionRequest,
    Segment,
)
from pickgraph.proto.plugins import FusesViews, InjectsFaults, Reach, ReachCheck, StatesHandRoom

KINDS = ("perception", "motion", "sim")
DEFAULT_TYPES = 5
"""The shipped model's types: what a plugin is built with unless ``--types`` says otherwise."""
FAILURE_CODES = frozenset(typing.get_args(FailureCode))

# Tolerances, in the cell's cube edges or in metres; each says what it allows.
SEEN_TOL_EDGES = 0.25
"""A perceived cube within a quarter edge (5 mm with 2 cm cubes) of a true cube of its type."""
GRASP_TOL_EDGES = 0.4
"""The fingertip closes within 0.4 edge of the cube's centre (the kinematic cell takes it there)."""
BESIDE_TOL_M = 0.003
"""The fingertip over the pick and the place: within 3 mm in the table's plane."""
RELEASE_TOL_M = 0.005
"""The fingertip lets go at the height it grasped at over the place, within 5 mm (a drop)."""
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
FAR_M = 3.0
"""A cube this far beyond the workspace is out of any table-top robot's reach."""
PERCEIVE_LIMIT_S = 3.0
"""The contract asks for an answer within a second on a 640x480 frame; this leaves room for a loaded
machine."""
PLAN_LIMIT_S = 10.0
"""The contract asks ``plan`` for an answer within a few seconds."""
PATH_SPEED_M_S = 0.2
"""The fingertip's speed on the checker's own path (cells without a motion plugin that pairs)."""

Status = Literal["PASS", "FAIL", "SKIP"]
T = TypeVar("T")


@dataclass(frozen=True)
class Check:
    """One row of a report: what was checked, its result and what was seen."""

    name: str
    status: Status
    detail: str = ""


@dataclass
class CheckReport:
    """The rows of one plugin's check; ``ok`` when none failed."""

    kind: str
    name: str
    checks: list[Check] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return bool(self.checks) and not self.failed

    @property
    def failed(self) -> list[Check]:
        return [c for c in self.checks if c.status == "FAIL"]

    def table(self) -> str:
        """The report as a table, one row per check, and a count."""
        width = max([len("check"), *(len(c.name) for c in self.checks)])
        lines = [f"{self.kind} plugin {self.name!r}", f"{'check':<{width}}  result  detail"]
        lines += [f"{c.name:<{width}}  {c.status:<6}  {c.detail}" for c in self.checks]
        counts = {s: sum(c.status == s for c in self.checks) for s in ("PASS", "FAIL", "SKIP")}
        lines.append(
            f"{len(self.checks)} check{'' if len(self.checks) == 1 else 's'}: {counts['PASS']} passed, "
            f"{counts['FAIL']} failed, {counts['SKIP']} skipped"
        )
        return "\n".join(lines)

    def assert_ok(self) -> None:
        """Raise AssertionError with the table when a check failed."""
        if not self.ok:
            raise AssertionError(f"the plugin does not keep the contract:\n{self.table()}")


class SetUpError(ValueError):
    """A mistake in what was asked (an unknown kind, a plugin that is not installed, an option
    that is not KEY=VALUE): nothing was checked. ``pickgraph plugin check`` exits 2 on it."""


class _Failed(Exception):
    """An expectation the plugin did not meet; the message is the row's detail."""


class _Stop(Exception):
    """A check that later ones need failed: the run ends there."""


def _raised(exc: BaseException) -> str:
    """A plugin's exception as a row's detail: its type, message and where it was raised."""
    if isinstance(exc, registry.PluginError):  # a wrong return type: the registry's words
        return str(exc)
    frames = traceback.extract_tb(exc.__traceback__)
    where = f" (at {Path(frames[-1].filename).name}:{frames[-1].lineno})" if frames else ""
    return f"raised {type(exc).__name__}: {exc}{where}"


class _Rows:
    """Runs checks into a report: an exception from the plugin is a FAIL row, never a traceback."""

    def __init__(self, report: CheckReport) -> None:
        self.report = report

    def add(self, name: str, status: Status, detail: str = "") -> None:
        self.report.checks.append(Check(name, status, detail[:400]))

    def attempt(self, name: str, run: Callable[[], tuple[T, str]]) -> tuple[bool, T | None]:
        """Whether ``run`` passed, and its value if it did."""
        try:
            value, detail = run()
        except (_Failed, _Stop) as failed:
            self.add(name, "FAIL", str(failed))
            return False, None
        except Exception as exc:  # the plugin's own fault, whatever it is
            self.add(name, "FAIL", _raised(exc))
            return False, None
        self.add(name, "PASS", detail)
        return True, value

    def stopped(self, stop: _Stop) -> None:
        self.add("(stopped)", "SKIP", f"the checks left need {str(stop)!r}")

    def check(self, name: str, run: Callable[[], tuple[T, str]]) -> T | None:
        """The value of ``run`` if it passed, else None (its row failed)."""
        return self.attempt(name, run)[1]

    def need(self, name: str, run: Callable[[], tuple[T, str]]) -> T:
        """Like ``check``, but a failure ends the run (``_Stop``): later checks need the value."""
        ok, value = self.attempt(name, run)
        if not ok:
            raise _Stop(name)
        return cast(T, value)


# --- the entry point ---------------------------------------------------------------------------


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
    rows = _Rows(report)
    plugin = rows.check("load", functools.partial(_load, kind, name, context, dict(options or {})))
    if plugin is None:
        return report
    try:
        if kind == "perception":
            _check_perception(rows, plugin, cell, n_types)
        elif kind == "motion":
            _check_motion(rows, plugin, name, cell, context, joints)
        else:
            _check_cell(rows, plugin, name, cell, context, motion)
    except _Stop as stop:
        rows.stopped(stop)
    return report


def _load(kind: str, name: str, context: Mapping[str, Any], options: dict[str, Any]) -> tuple[Any, str]:
    plugin = registry.load(kind, name, context, **options)
    point = next(ep for ep in entry_points(group=f"pickgraph.{kind}") if ep.name == name)
    dist = f" of {point.dist.name} {point.dist.version}" if point.dist is not None else ""
    given = ", ".join(f"{k}={v!r}" for k, v in options.items()) or "no options"
    return plugin, f"{point.value}{dist}, {given}"


# --- scenes --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Layout:
    """Where the checks put cubes: around the centre of the cell's workspace."""

    cell: CellDescription
    n_types: int

    @property
    def edge(self) -> float:
        return self.cell.cube_edge_m

    @property
    def centre(self) -> tuple[float, float]:
        (x0, x1), (y0, y1) = self.cell.workspace_x_m, self.cell.workspace_y_m
        return (x0 + x1) / 2, (y0 + y1) / 2

    @property
    def step(self) -> float:
        """A quarter of the workspace's shorter side: 10 cm in the default cell."""
        (x0, x1), (y0, y1) = self.cell.workspace_x_m, self.cell.workspace_y_m
        return min(x1 - x0, y1 - y0) / 4

    def at(self, dx: float, dy: float, level: int = 0, above: float = 0.0) -> tuple[float, float, float]:
        """A cube centre ``dx``, ``dy`` steps from the centre, ``level`` cubes up, ``above`` higher."""
        x, y = self.centre
        z = self.cell.table_z_m + (level + 0.5) * self.edge + above
        return (x + dx * self.step, y + dy * self.step, z)

    def cube(
        self, name: str, kind: Literal["object", "goal"], t: int, dx: float, dy: float, level: int = 0
    ) -> EntityMsg:
        yaw = 0.37 * (len(name) + 3 * level + t)  # some yaw, the same every run
        return EntityMsg(
            id=name,
            kind=kind,
            type=t % self.n_types,
            position=self.at(dx, dy, level),
            orientation=yaw_quaternion(yaw),
        )


def _physical(graph: SceneGraph, cell: CellDescription) -> tuple[None, str]:
    """The service's physical checks on the cell's table (``service.requests``' for perception)."""
    from pickgraph.policy.geometry import SceneError
    from pickgraph.policy.scene import Scene
    from pickgraph.policy.table import table_of

    objects = [e for e in graph.entities if e.kind == "object"]
    if not objects:
        return None, "no cubes"
    scene = Scene.from_arrays(
        [e.id for e in objects],
        len(objects),
        np.array([e.type for e in objects]),
        np.array([e.position for e in objects]),
        np.array([e.orientation for e in objects]),
        graph.cube_edge_m or cell.cube_edge_m,
    )
    try:
        scene.validate(workspace=table_of(cell).workspace, table_z=cell.table_z_m)
    except SceneError as error:
        raise _Failed(f"{error.code}: {error.message}") from None
    return None, f"{len(objects)} cubes on the table, none floating, sunk, tilted or interpenetrating"


def _xyz(position: Sequence[float]) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in position) + ")"


# --- perception ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Sight:
    label: str
    frame: RgbdFrame
    truth: list[EntityMsg]


def _perception_scene(layout: _Layout) -> list[EntityMsg]:
    """Two stacks of two (one of a single type) and a cube alone, apart enough to be seen whole."""
    cube = layout.cube
    return [
        cube("a0", "object", 0, -0.8, -1.0),
        cube("a1", "object", 1, -0.8, -1.0, 1),
        cube("b", "object", 2, 0.8, -0.5),
        cube("c0", "object", 1, 0.0, 1.2),
        cube("c1", "object", 1, 0.0, 1.2, 1),
    ]


def _cameras(cell: CellDescription) -> tuple[RayCastCamera, RayCastCamera]:
    """The ray casters of the cell's fixed camera (or one in front) and of its mirror image across
    the workspace, with a little noise: what ``demo --rgbd`` shows a perception plugin."""
    noise = {"colour_noise": 2.0, "depth_noise_m": 0.0005}
    fixed = cell.fixed_cameras()
    layout = _Layout(cell, 1)
    x, y = layout.centre
    target = (x, y, cell.table_z_m + 0.1)
    if fixed:
        front = RayCastCamera.of(cell, fixed[0].name, **noise)
    else:
        from pickgraph.proto.cell import default_fixed_camera

        spec = default_fixed_camera()
        info = CameraInfo(
            intrinsics=spec.intrinsics, pose=look_at((x, y - 0.45, cell.table_z_m + 0.85), target)
        )
        front = RayCastCamera(info, spec.width, spec.height, cell=cell, **noise)
    px, py, pz = front.camera.pose.position
    mirrored = CameraInfo(intrinsics=front.camera.intrinsics, pose=look_at((px, 2 * y - py, pz), target))
    back = RayCastCamera(mirrored, front.width, front.height, cell=cell, **noise)
    return front, back


def _sights(cell: CellDescription, n_types: int) -> list[_Sight]:
    """The frames a perception plugin is checked on, with what they show."""
    front, _ = _cameras(cell)
    truth = _perception_scene(_Layout(cell, n_types))
    sights = [_Sight("ray-cast, 5 cubes", front.render(SceneGraph(entities=truth)), truth)]
    if cell == CellDescription.default() and n_types >= 3:  # the shipped pictures show types 0 and 2
        from pickgraph.clients.inputs import load_frame

        examples = Path(__file__).resolve().parent / "examples"
        for name, scene in (("goal", "goal_configuration_4.json"), ("current", "current_4.json")):
            rgbd = examples / "rgbd"
            frame = load_frame(rgbd / f"{name}_colour.png", rgbd / f"{name}_depth.png", rgbd / "camera.json")
            shown = SceneGraph.model_validate_json((examples / scene).read_bytes()).entities
            sights.append(_Sight(f"example {name}", frame, shown))
    return sights


def _perceive(plugin: Any, frame: RgbdFrame, timings: list[float]) -> tuple[SceneGraph, str]:
    start = time.perf_counter()
    graph = plugin.perceive(check_scene_frame(frame))
    timings.append(time.perf_counter() - start)
    if not isinstance(graph, SceneGraph):
        raise _Failed(f"perceive() returned {type(graph).__name__}, not SceneGraph")
    goals = [e.id for e in graph.entities if e.kind != "object"]
    if goals:
        raise _Failed(f"entities {goals} are not of kind object (the service decides which become goals)")
    ids = [e.id for e in graph.entities]
    if len(set(ids)) != len(ids):
        raise _Failed(f"two entities share an id: {sorted(ids)}")
    return graph, f"{len(ids)} cubes in {1e3 * timings[-1]:.0f} ms"


def _seen_as_true(seen: Sequence[EntityMsg], truth: Sequence[EntityMsg], edge: float) -> tuple[None, str]:
    """Every cube seen is a true cube of its type, within SEEN_TOL_EDGES; every true cube is seen once."""
    tol = SEEN_TOL_EDGES * edge

    def gap(a: EntityMsg, b: EntityMsg) -> float:
        return float(np.linalg.norm(np.subtract(a.position, b.position)))

    worst = 0.0
    for s in seen:
        same = [gap(s, t) for t in truth if t.type == s.type]
        nearest = min(same, default=math.inf)
        if nearest > tol:
            far = f"{1e3 * nearest:.1f} mm away" if same else "none"
            raise _Failed(
                f"{s.id} (type {s.type} at {_xyz(s.position)}) is no true cube: nearest of its type {far}"
            )
        worst = max(worst, nearest)
    for t in truth:
        count = sum(s.type == t.type and gap(s, t) <= tol for s in seen)
        if count != 1:
            how = "not seen" if count == 0 else f"seen {count} times"
            raise _Failed(
                f"the type-{t.type} cube at {_xyz(t.position)} is {how} (within {1e3 * tol:.0f} mm)"
            )
    return None, f"{len(truth)} of {len(truth)} cubes, each once, within {1e3 * worst:.1f} mm"


def _empty_table(plugin: Any, frame: RgbdFrame) -> tuple[None, str]:
    try:
        graph = plugin.perceive(check_scene_frame(frame))
    except registry.PluginError:
        raise
    except (ValueError, RuntimeError) as exc:  # a refusal: the service answers perception_failed
        return None, f"refused: {type(exc).__name__}: {exc}"
    if graph.entities:
        raise _Failed(f"saw {len(graph.entities)} cubes on an empty table")
    return None, "an empty scene graph"


def _fused(
    plugin: Any, front: RgbdFrame, back: RgbdFrame, truth: list[EntityMsg], edge: float
) -> tuple[None, str]:
    views = [("front", check_scene_frame(front)), ("back", check_scene_frame(back))]
    answer = plugin.perceive_views(views)
    if not (isinstance(answer, tuple) and len(answer) == 2):
        raise _Failed(f"perceive_views() returned {type(answer).__name__}, not (SceneGraph, dict)")
    graph, seen_in = answer
    if not isinstance(graph, SceneGraph) or not isinstance(seen_in, dict):
        raise _Failed(f"perceive_views() returned ({type(graph).__name__}, {type(seen_in).__name__})")
    _seen_as_true(graph.entities, truth, edge)
    ids, names = {e.id for e in graph.entities}, {name for name, _ in views}
    strangers = sorted(set(seen_in) - ids)
    if strangers:
        raise _Failed(f"views named for ids not in the graph: {strangers}")
    unknown = sorted({v for seen in seen_in.values() for v in seen} - names)
    if unknown:
        raise _Failed(f"views {unknown} were not given (given: front, back)")
    return None, f"{len(ids)} cubes from two views, each once"


def _check_perception(rows: _Rows, plugin: Any, cell: CellDescription, n_types: int) -> None:
    timings: list[float] = []
    sights = _sights(cell, n_types)
    for sight in sights:
        graph = rows.check(
            f"perceive ({sight.label})", functools.partial(_perceive, plugin, sight.frame, timings)
        )
        if graph is None:
            continue
        seen = graph.entities
        rows.check(
            f"  every cube seen once, where it is ({sight.label})",
            functools.partial(_seen_as_true, seen, sight.truth, cell.cube_edge_m),
        )
        rows.check(f"  a physical scene ({sight.label})", functools.partial(_physical, graph, cell))
    front, back = _cameras(cell)
    rows.check(
        "empty table: no cubes, or a refusal",
        functools.partial(_empty_table, plugin, front.render(SceneGraph(entities=[]))),
    )

    def timely() -> tuple[None, str]:
        if not timings:
            raise _Failed("no frame was perceived")
        slowest = max(timings)
        if slowest > PERCEIVE_LIMIT_S:
            raise _Failed(f"the slowest frame took {slowest:.1f} s (the contract: a second at 640x480)")
        return None, f"slowest {1e3 * slowest:.0f} ms"

    rows.check(f"answers within {PERCEIVE_LIMIT_S:.0f} s", timely)
    if isinstance(plugin, FusesViews):
        truth = sights[0].truth
        scene = SceneGraph(entities=truth)
        rows.check(
            "FusesViews: two views of one scene",
            functools.partial(
                _fused, plugin, front.render(scene), back.render(scene), truth, cell.cube_edge_m
            ),
        )
    else:
        rows.add("FusesViews", "SKIP", "not offered (optional: perceive_views)")


# --- motion --------------------------------------------------------------------------------------


def _motion_scene(layout: _Layout) -> list[EntityMsg]:
    """A cube alone, a stack of two and another cube alone, 10 cm and more apart (default cell)."""
    cube = layout.cube
    return [
        cube("a", "object", 0, -1.0, -1.0),
        cube("b0", "object", 1, -0.5, 1.0),
        cube("b1", "object", 2, -0.5, 1.0, 1),
        cube("d", "object", 3, 1.0, 1.0),
    ]


def _motion_requests(layout: _Layout, start: list[float]) -> list[tuple[str, MotionRequest]]:
    """Three pick-and-places in the workspace, each among all the scene's cubes."""
    cubes = SceneGraph(entities=_motion_scene(layout))
    where = {e.id: Pose(position=e.position, orientation=e.orientation) for e in cubes.entities}
    moves = [
        ("a cube to a table spot", "a", Pose(position=layout.at(1.0, -1.0))),
        ("a stack's top onto a cube", "b1", Pose(position=layout.at(1.0, 1.0, 1))),
        ("a cube onto a stack", "a", Pose(position=layout.at(-0.5, 1.0, 2))),
    ]
    return [(label, MotionRequest.among(where[cube], place, start, cubes)) for label, cube, place in moves]


def _far_request(layout: _Layout, start: list[float]) -> MotionRequest:
    cubes = SceneGraph(entities=_motion_scene(layout)[1:])
    far = Pose(position=layout.at(FAR_M / layout.step, 0.0))
    return MotionRequest.among(far, Pose(position=layout.at(1.0, -1.0)), start, cubes)


def _cells_first(name: str) -> list[str]:
    """Installed cells, the one named like the plugin first (a ``gantry`` cell for a ``gantry`` arm)."""
    cells = registry.available("sim")
    return sorted(cells, key=lambda cell: (cell != name, cell))


def _start_joints(
    plugin: Any, name: str, layout: _Layout, context: Mapping[str, Any], joints: Sequence[float] | None
) -> tuple[list[float], str]:
    """The joints the motions start from: ``--joints``, or the joints of the first installed cell
    (after reset) that the plugin plans from. A cell whose joints made ``plan`` fail with anything
    but a refusal is used too: the plan rows then show the failure."""
    if joints is not None:
        return list(joints), f"--joints ({len(joints)} values)"
    buggy: tuple[list[float], str] | None = None
    tried = []
    for cell_name in _cells_first(name):
        try:
            cell = registry.load("sim", cell_name, context)
            try:
                cell.reset(SceneGraph(entities=_motion_scene(layout)))
                start = [float(q) for q in cell.joint_positions]
            finally:
                cell.close()
        except Exception:  # a cell that cannot start here is not the one to start from
            continue
        tried.append(f"{cell_name} ({len(start)} joints)")
        try:
            trajectory = plugin.plan(_motion_requests(layout, start)[0][1])
        except MotionRefusal:
            continue
        except Exception:
            buggy = buggy or (start, f"from cell {cell_name!r} ({len(start)} joints; its plan failed)")
            continue
        if isinstance(trajectory, JointTrajectory) and len(trajectory.joint_names) == len(start):
            return start, f"from cell {cell_name!r} after reset ({len(start)} joints)"
    if buggy is not None:
        return buggy
    raise _Failed(
        f"the plugin planned from the joints of no installed cell (tried: {', '.join(tried) or 'none'}); "
        "give the arm's joints with --joints Q1,Q2,..."
    )


def _plan(plugin: Any, request: MotionRequest, timings: list[float]) -> tuple[JointTrajectory | None, str]:
    start = time.perf_counter()
    try:
        trajectory = plugin.plan(request)
    except MotionRefusal as refusal:
        timings.append(time.perf_counter() - start)
        if refusal.code not in FAILURE_CODES:
            raise _Failed(f"refused with code {refusal.code!r}, not a FailureCode") from None
        return None, f"refused ({refusal.code}, stage {refusal.stage}): {refusal.message}"
    timings.append(time.perf_counter() - start)
    if not isinstance(trajectory, JointTrajectory):
        raise _Failed(f"plan() returned {type(trajectory).__name__}, not JointTrajectory")
    return trajectory, f"{trajectory.duration:.2f} s of motion, planned in {1e3 * timings[-1]:.0f} ms"


def _samples(trajectory: JointTrajectory, request: MotionRequest) -> tuple[None, str]:
    """One row per time for every array, finite; times from 0, increasing; starts at the request's joints."""
    n, joints = len(trajectory.times), len(trajectory.joint_names)
    if n < 2:
        raise _Failed(f"{n} samples: a motion has at least two")
    if joints != len(request.joint_positions):
        raise _Failed(f"{joints} joint names for a start of {len(request.joint_positions)} joints")
    arrays = {
        "positions": trajectory.positions,
        "velocities": trajectory.velocities,
        "accelerations": trajectory.accelerations,
    }
    if trajectory.jerks:
        arrays["jerks"] = trajectory.jerks
    for name, rows in arrays.items():
        if len(rows) != n or any(len(row) != joints for row in rows):
            raise _Failed(f"{name} is not {n} rows (the times) of {joints} values (the joints)")
    for name, rows in (
        ("tcp_positions", trajectory.tcp_positions),
        ("tcp_quaternions", trajectory.tcp_quaternions),
    ):
        if len(rows) != n:
            raise _Failed(f"{name} has {len(rows)} rows for {n} times")
    for name, rows in [
        *arrays.items(),
        ("times", trajectory.times),
        ("tcp_quaternions", trajectory.tcp_quaternions),
    ]:
        if not np.all(np.isfinite(np.asarray(rows, dtype=float))):
            raise _Failed(f"{name} holds a value that is not finite")
    times = np.asarray(trajectory.times)
    if abs(times[0]) > 1e-9:
        raise _Failed(f"times start at {times[0]:.6g} s, not 0")
    steps = np.diff(times)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0))
        raise _Failed(f"times do not increase: sample {k + 1} at {times[k + 1]:.6g} s after {times[k]:.6g} s")
    first = np.asarray(trajectory.positions[0]) - np.asarray(request.joint_positions)
    if np.max(np.abs(first)) > 1e-6:
        k = int(np.argmax(np.abs(first)))
        raise _Failed(
            f"the first sample is not the request's joints: {trajectory.joint_names[k]} is "
            f"{trajectory.positions[0][k]:.6g}, the request's {request.joint_positions[k]:.6g}"
        )
    norms = np.linalg.norm(np.asarray(trajectory.tcp_quaternions), axis=1)
    if np.max(np.abs(norms - 1.0)) > 1e-3:
        raise _Failed(f"a tcp quaternion has length {norms[np.argmax(np.abs(norms - 1.0))]:.4f}, not 1")
    return None, f"{n} samples of {joints} joints over {times[-1]:.2f} s"


def _derivatives(trajectory: JointTrajectory) -> tuple[None, str]:
    """Positions continuous; velocities and accelerations those of the positions (trapezoid rule).

    Between samples k and k+1 the trapezoid rule ``Δq ≈ (v_k + v_k+1) Δt / 2`` holds to 2% of the
    step, plus the error a jump of the acceleration within the step makes
    (``(|a_k| + |a_k+1|) Δt² / 4``: trapezoidal profiles jump); the step of a joint is at most what
    its velocities and accelerations there allow (10% and 1e-6 to spare); likewise ``Δv`` from the
    accelerations, plus half the largest change of the acceleration over this step and its two
    neighbours times Δt (a jerk-limited profile switches its jerk within a step), and nothing
    checked across the join of two segments (the acceleration may jump there)."""
    t = np.asarray(trajectory.times)
    q, v, a = (
        np.asarray(x, dtype=float)
        for x in (trajectory.positions, trajectory.velocities, trajectory.accelerations)
    )
    dt = np.diff(t)[:, None]
    dq, dv = np.diff(q, axis=0), np.diff(v, axis=0)
    names = trajectory.joint_names

    def worst(excess: np.ndarray) -> tuple[int, int] | None:
        if not np.any(excess > 0):
            return None
        k, j = np.unravel_index(int(np.argmax(excess)), excess.shape)
        return int(k), int(j)

    abs_v, abs_a = np.abs(v), np.abs(a)
    residual = np.abs(dq - 0.5 * (v[:-1] + v[1:]) * dt)
    if (
        at := worst(residual - (1e-6 + 0.02 * np.abs(dq) + 0.25 * (abs_a[:-1] + abs_a[1:]) * dt**2))
    ) is not None:
        k, j = at
        raise _Failed(
            f"the velocities of {names[j]} are not those of its positions at {t[k]:.4f} s: it moves "
            f"{dq[k, j]:.4g} in {1e3 * dt[k, 0]:.2f} ms, its velocities say "
            f"{0.5 * (v[k, j] + v[k + 1, j]) * dt[k, 0]:.4g}"
        )
    allowed = (np.maximum(abs_v[:-1], abs_v[1:]) + 0.5 * np.maximum(abs_a[:-1], abs_a[1:]) * dt) * dt
    if (at := worst(np.abs(dq) - (1.1 * allowed + 1e-6))) is not None:
        k, j = at
        raise _Failed(
            f"{names[j]} jumps {dq[k, j]:.4g} between {t[k]:.4f} s and {t[k + 1]:.4f} s; its velocities "
            f"there allow {allowed[k, j]:.4g}"
        )
    residual = np.abs(dv - 0.5 * (a[:-1] + a[1:]) * dt)
    # Where one segment ends and the next begins, the acceleration may jump between two samples.
    bounds = np.array([s.t_start for s in trajectory.segments], dtype=float)
    joins = np.any((t[:-1, None] < bounds[None, :]) & (bounds[None, :] < t[1:, None]), axis=1)
    residual[joins] = 0.0
    # Within a step the acceleration may turn (a jerk switching sign): as far as the neighbouring
    # steps show it moving.
    turn = np.abs(np.diff(a, axis=0))
    turn[1:] = np.maximum(turn[1:], turn[:-1].copy())
    turn[:-1] = np.maximum(turn[:-1], turn[1:].copy())
    if (at := worst(residual - (1e-6 + 0.02 * np.abs(dv) + 0.5 * turn * dt))) is not None:
        k, j = at
        raise _Failed(
            f"the accelerations of {names[j]} are not those of its velocities at {t[k]:.4f} s: its velocity "
            f"changes {dv[k, j]:.4g} in {1e3 * dt[k, 0]:.2f} ms, its accelerations say "
            f"{0.5 * (a[k, j] + a[k + 1, j]) * dt[k, 0]:.4g}"
        )
    return None, f"steepest step {np.max(np.abs(dq)):.4g} per sample, fastest joint {np.max(abs_v):.3g}/s"


def _gripper(trajectory: JointTrajectory) -> tuple[tuple[GripperCommand, GripperCommand], str]:
    duration = trajectory.duration
    outside = [c.t for c in trajectory.gripper if not -1e-9 <= c.t <= duration + 1e-9]
    if outside:
        raise _Failed(f"gripper commands at {outside} s lie outside the trajectory (0..{duration:.3f} s)")
    ordered = sorted(trajectory.gripper, key=lambda c: c.t)
    grasp = next((c for c in ordered if c.force is not None), None)
    if grasp is None:
        raise _Failed("no grasp: a command with force closes the fingers on the cube")
    release = next((c for c in ordered if c.force is None and c.t > grasp.t), None)
    if release is None:
        raise _Failed("no command opens the fingers after the grasp")
    return (grasp, release), f"grasp at {grasp.t:.2f} s ({grasp.force:g} N), release at {release.t:.2f} s"


def _fingertip(
    trajectory: JointTrajectory,
    request: MotionRequest,
    grasp: GripperCommand,
    release: GripperCommand,
    cell: CellDescription,
) -> tuple[None, str]:
    """The fingertip grasps at the cube, lets go over the place, stays above the table, never leaps."""
    times, tcp = np.asarray(trajectory.times), np.asarray(trajectory.tcp_positions, dtype=float)

    def at(t: float) -> np.ndarray:
        return np.array([np.interp(t, times, tcp[:, k]) for k in range(3)])

    edge = cell.cube_edge_m
    held = at(grasp.t) - np.asarray(request.pick.position)
    beside, off = float(np.linalg.norm(held[:2])), float(np.linalg.norm(held))
    if beside > BESIDE_TOL_M or off > GRASP_TOL_EDGES * edge:
        raise _Failed(
            f"at the grasp ({grasp.t:.2f} s) the fingertip is {1e3 * beside:.1f} mm beside and "
            f"{1e3 * held[2]:+.1f} mm above the cube's centre (at most {1e3 * BESIDE_TOL_M:.0f} mm beside, "
            f"{1e3 * GRASP_TOL_EDGES * edge:.0f} mm away)"
        )
    let_go = at(release.t) - np.asarray(request.place.position)
    beside_place, higher = float(np.linalg.norm(let_go[:2])), float(let_go[2] - held[2])
    if beside_place > BESIDE_TOL_M or abs(higher) > RELEASE_TOL_M:
        raise _Failed(
            f"at the release ({release.t:.2f} s) the fingertip is {1e3 * beside_place:.1f} mm beside the "
            f"place and {1e3 * higher:+.1f} mm off the height it held the cube at (at most "
            f"{1e3 * BESIDE_TOL_M:.0f} and {1e3 * RELEASE_TOL_M:.0f} mm)"
        )
    lowest = float(tcp[:, 2].min())
    if lowest < cell.table_z_m - 1e-3:
        raise _Failed(f"the fingertip goes {1e3 * (cell.table_z_m - lowest):.1f} mm into the table top")
    leaps = np.linalg.norm(np.diff(tcp, axis=0), axis=1)
    if np.max(leaps) > edge:
        k = int(np.argmax(leaps))
        raise _Failed(
            f"the fingertip leaps {1e3 * leaps[k]:.1f} mm between {times[k]:.3f} and {times[k + 1]:.3f} s"
        )
    if tcp[-1, 2] < tcp[np.searchsorted(times, release.t).clip(0, len(times) - 1), 2] - 1e-3:
        raise _Failed("the fingertip ends lower than where it let the cube go")
    return None, (
        f"grasp {1e3 * beside:.1f} mm beside, {1e3 * held[2]:+.1f} mm above the cube's centre; "
        f"release {1e3 * beside_place:.1f} mm beside the place, {1e3 * higher:+.1f} mm higher"
    )


def _far_refused(plugin: Any, request: MotionRequest) -> tuple[None, str]:
    try:
        plugin.plan(request)
    except MotionRefusal as refusal:
        if refusal.code not in FAILURE_CODES:
            raise _Failed(f"refused with code {refusal.code!r}, not a FailureCode") from None
        return None, f"refused ({refusal.code}): {refusal.message}"
    raise _Failed(f"planned a motion to a cube {FAR_M:.0f} m beyond the workspace")


def _hand_room(plugin: Any) -> tuple[None, str]:
    values = {name: getattr(plugin, name) for name in ("stack_room_m", "footprint_radius_m")}
    for name, value in values.items():
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise _Failed(f"{name} is {value!r}: a positive number of metres")
    return None, ", ".join(f"{k} {1e3 * v:.1f} mm" for k, v in values.items())


def _reach(plugin: Any, layout: _Layout) -> tuple[None, str]:
    near = plugin.can_reach(layout.at(0.0, 0.0))
    far = plugin.can_reach(layout.at(FAR_M / layout.step, 0.0))
    for answer in (near, far):
        if not isinstance(answer, Reach):
            raise _Failed(f"can_reach() returned {type(answer).__name__}, not Reach")
    if not near.ok:
        raise _Failed(f"a cube at the workspace's centre is out of reach: {near.code}: {near.reason}")
    if far.ok:
        raise _Failed(f"a cube {FAR_M:.0f} m beyond the workspace is within reach")
    if far.code not in FAILURE_CODES:
        raise _Failed(f"the far cube's code {far.code!r} is not a FailureCode")
    return None, f"the workspace's centre: reachable; {FAR_M:.0f} m away: {far.code}"


def _check_motion(
    rows: _Rows,
    plugin: Any,
    name: str,
    cell: CellDescription,
    context: Mapping[str, Any],
    joints: Sequence[float] | None,
) -> None:
    layout = _Layout(cell, int(context["n_types"]))
    start = rows.need("start joints", functools.partial(_start_joints, plugin, name, layout, context, joints))
    timings: list[float] = []
    planned = 0
    for label, request in _motion_requests(layout, start):
        trajectory = rows.check(f"plan ({label})", functools.partial(_plan, plugin, request, timings))
        if trajectory is None:  # refused (a pass) or failed
            continue
        planned += 1
        well_formed, _ = rows.attempt("  samples", functools.partial(_samples, trajectory, request))
        if not well_formed:
            rows.add("  (the rest of this motion)", "SKIP", "needs well-formed samples")
            continue
        rows.check(
            "  continuous; velocities, accelerations match", functools.partial(_derivatives, trajectory)
        )
        commands = rows.check("  gripper commands", functools.partial(_gripper, trajectory))
        if commands is not None:
            rows.check(
                "  fingertip at the pick and the place",
                functools.partial(_fingertip, trajectory, request, *commands, cell),
            )

    def some_planned() -> tuple[None, str]:
        if planned == 0:
            raise _Failed("every pick-and-place in the workspace was refused or failed")
        return None, f"{planned} of 3 planned"

    rows.check("plans pick-and-places in the workspace", some_planned)
    rows.check(
        f"refuses a cube {FAR_M:.0f} m away",
        functools.partial(_far_refused, plugin, _far_request(layout, start)),
    )

    def timely() -> tuple[None, str]:
        slowest = max(timings, default=0.0)
        if slowest > PLAN_LIMIT_S:
            raise _Failed(f"the slowest plan took {slowest:.1f} s (the contract: a few seconds)")
        return None, f"slowest {1e3 * slowest:.0f} ms"

    rows.check(f"answers within {PLAN_LIMIT_S:.0f} s", timely)
    if isinstance(plugin, StatesHandRoom):
        rows.check("StatesHandRoom: positive lengths", functools.partial(_hand_room, plugin))
    else:
        rows.add("StatesHandRoom", "SKIP", "not offered (optional: stack_room_m, footprint_radius_m)")
    if isinstance(plugin, ReachCheck):
        rows.check("ReachCheck: near yes, far no", functools.partial(_reach, plugin, layout))
    else:
        rows.add("ReachCheck", "SKIP", "not offered (optional: can_reach)")


# --- cells ---------------------------------------------------------------------------------------


def _cell_task(layout: _Layout) -> SceneGraph:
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
        raise _Failed(f"returned {type(got).__name__}, not SceneGraph")
    if len(got.entities) != len(want):
        raise _Failed(f"{len(got.entities)} entities for the task's {len(want)} {what}")
    for w in want:
        if by_id:
            match = next((e for e in got.entities if e.id == w.id), None)
            if match is None:
                raise _Failed(f"no entity with id {w.id!r}: ids stay those of the task")
        else:
            match = min(
                got.entities, key=lambda e: float(np.linalg.norm(np.subtract(e.position, w.position)))
            )
        off = float(np.linalg.norm(np.subtract(match.position, w.position)))
        if match.type != w.type or off > SETTLED_TOL_M:
            raise _Failed(
                f"{w.id} (type {w.type} at {_xyz(w.position)}) shows as type {match.type} at "
                f"{_xyz(match.position)}"
            )
    if by_id and any(e.kind != "object" for e in got.entities):
        raise _Failed("observe() returns entities of kind object")
    return got, f"{len(want)} {what} where the task put them"


def _joint_positions(cell: Any) -> tuple[list[float], str]:
    q = cell.joint_positions
    if not isinstance(q, list) or not q or not all(isinstance(v, float) and math.isfinite(v) for v in q):
        raise _Failed(f"joint_positions is {q!r}: a non-empty list of finite floats")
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
            _samples(trajectory, first)
            _fingertip(trajectory, first, *_gripper(trajectory)[0], description)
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
        raise _Failed(f"the motion could not be planned, so nothing was executed: {_raised(exc)}") from None
    report = cell.execute(trajectory)
    if not isinstance(report, ExecutionReport):
        raise _Failed(f"execute() returned {type(report).__name__}, not ExecutionReport")
    after = cell.observe()
    now = {e.id: e for e in after.entities}
    if report.carried != move.cube:
        raise _Failed(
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
        raise _Failed(f"cubes {unnamed} moved but knocked names {report.knocked}")
    still = sorted(i for i in report.knocked if moved.get(i, 0.0) < STILL_M)
    if still:
        raise _Failed(f"knocked names {still}, which did not move")
    if report.released_at is not None:
        off = float(np.linalg.norm(np.subtract(report.released_at, now[move.cube].position)))
        if off > BESIDE_TOL_M:
            raise _Failed(
                f"released_at {_xyz(report.released_at)} is {1e3 * off:.1f} mm from where the cube is"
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
        raise _Failed(
            f"{move.cube}, let go {1e3 * RELEASE_ABOVE_M:.0f} mm above its resting place, is at "
            f"{_xyz(cube.position)}: {1e3 * high:+.1f} mm off its resting height, {1e3 * beside:.1f} mm "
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
        raise _Failed(f"{len(q)} joints after a trajectory of {len(end)}")
    off = float(np.max(np.abs(np.asarray(q) - end)))
    if off > JOINTS_TOL:
        raise _Failed(f"the joints are {off:.4g} from where the trajectory ended (at most {JOINTS_TOL})")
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
        raise _Failed(f"knock() returned {named!r}, not a list of ids")
    after = {e.id: e.position for e in cell.observe().entities}
    moved = {i: float(np.linalg.norm(np.subtract(after[i], p))) for i, p in before.items() if i in after}
    if not named and stacks:
        raise _Failed(f"knock() moved nothing, though stacks stand in the cell ({stacks})")
    unnamed = sorted(i for i, d in moved.items() if d > MOVED_M and i not in named)
    still = sorted(i for i in named if moved.get(i, 0.0) < STILL_M)
    if unnamed or still:
        raise _Failed(f"knock() names {named}; moved: {sorted(i for i, d in moved.items() if d > STILL_M)}")
    return None, f"moved {', '.join(named) or 'nothing (no stack)'}"


def _dropped(cell: Any, planner: Planner, layout: _Layout) -> tuple[None, str]:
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
        raise _Failed(f"the move could not be planned, so nothing was executed: {_raised(exc)}") from None
    cell.drop_next()
    report = cell.execute(trajectory)
    if not isinstance(report, ExecutionReport):
        raise _Failed(f"execute() returned {type(report).__name__}, not ExecutionReport")
    now = next(e for e in cell.observe().entities if e.id == cube.id)
    short = float(np.linalg.norm(np.subtract(now.position[:2], place[:2])))
    if short < layout.edge:
        raise _Failed(f"after drop_next() {cube.id} still reached its place")
    return None, f"{cube.id} fell {1e3 * short:.0f} mm short of its place ({report.message or 'no message'})"


def _check_cell(
    rows: _Rows,
    cell: Any,
    name: str,
    description: CellDescription,
    context: Mapping[str, Any],
    motion: str | None,
) -> None:
    layout = _Layout(description, int(context["n_types"]))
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
        rows.check("observe: a physical scene", lambda: _physical(cell.observe(), description))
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
    except _Stop as stop:
        rows.stopped(stop)
    finally:  # the contract: close is called once, also after a failure
        rows.check("close", lambda: (cell.close(), "closed"))


# --- the command ---------------------------------------------------------------------------------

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
