"""One closed-loop episode through the decision service, driving any perception, motion and cell
plugin by name.

An ``Episode`` is made of named steps: **set up** (load the plugins, draw the task, start a service
on a loopback port), **show the goal** (the cell's one-shot goal configuration, perceived once with
``rgbd``), then at every step **observe** (the cell's cubes, or its cameras' pictures read by the
perception plugin), **ask** the service for a move, **plan** it with the motion plugin (a refusal
is avoided and the service asked again: ``pickgraph.refusals``), **execute** it in the cell, and
finally **report** (``EpisodeReport``: goals filled, set-asides, timings, how it ended).

Faults are told apart by kind. A motion plugin's ``MotionRefusal`` is a refusal; any other
exception from a plugin, a return of the wrong type, or a call over its time budget is a plugin
failure: the episode stops at once with one line naming the plugin, the call and the cause
(``plugin_failed``), and the cell is always closed. Optional capabilities are read through the
Protocols of ``pickgraph.proto.plugins``.
"""

from __future__ import annotations

import dataclasses
import socket
import time
from collections import Counter
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator
from pydantic_core import PydanticCustomError

from pickgraph.pickable import Pickable, Unpickable, blocked, short_types, without
from pickgraph.proto import messages as m
from pickgraph.proto.messages import AvoidMove, DecideReply, Pose, SceneGraph
from pickgraph.proto.motion import FailureCode, JointTrajectory, MotionRefusal, MotionRequest
from pickgraph.proto.plugins import InjectsFaults, ReachCheck, RendersPictures, StatesHandRoom
from pickgraph.refusals import HeldBack, Standing, picks_refused

if TYPE_CHECKING:
    from pickgraph.clients.client import PickgraphClient
    from pickgraph.looking import Camera, CellCameras
    from pickgraph.policy.planner import Planner
    from pickgraph.policy.scene import Scene
    from pickgraph.proto.cell import CellDescription
    from pickgraph.proto.frames import RgbdFrame

MAX_DEMO_OBJECTS = 40
"""Cubes a demo task may have (the paper's largest tests); what fits is set by the cell's tallest stack
and the four stacks of each kind (a set-up error says so)."""
DEFAULT_FOOTPRINT_M = 0.12
"""How near a taller stack may wall a site in, for a motion plugin that does not say
(``StatesHandRoom.footprint_radius_m``)."""
MAX_REFUSALS_PER_STEP = 8
"""Motions refused in one step before the episode gives up (each refused move is avoided next)."""
MAX_VISITS = 2
"""Steps that may start with the cubes where they are (each within half an edge of one of its type)
before the loop ends: no move can make progress if the moves between bring them back each time."""
EXIT_NEEDS_HELP = 3
"""``pickgraph demo``'s exit code when the episode ended ``needs_help``."""
EXIT_PLUGIN_FAILED = 4
"""``pickgraph demo``'s exit code when a plugin failed (a bug, not a refusal)."""
BUDGET_S = {"perceive": 10.0, "plan": 30.0, "execute": 300.0, "observe": 30.0, "reset": 300.0}
"""The longest a plugin call may take before it counts as a failure (seconds; others: 60)."""

EndCode = Literal[
    "done",
    "needs_help",
    "deadlock",
    "no_goals",
    "service_error",
    "motion_refused",
    "no_progress",
    "out_of_steps",
    "plugin_failed",
]
"""How an episode ended: ``done`` the service found every goal filled; ``needs_help`` a cube the
goals need cannot be picked (``EpisodeReport.help`` holds it, ``stopped`` names it); ``deadlock`` /
``no_goals`` the service's status; ``service_error`` the service refused a step; ``motion_refused``
every move of a step was refused; ``no_progress`` the cubes came back to where they were twice
before (with no refused pick to name: else it is ``needs_help``); ``out_of_steps`` the loop ran out
of steps; ``plugin_failed`` a plugin raised something other than a refusal, returned the wrong
type, or took longer than its budget."""


@dataclasses.dataclass(frozen=True)
class RobotPreset:
    """What ``--robot NAME`` stands for: the motion plugin and its options, and the options of the
    cells that can hold the robot (by cell plugin name)."""

    motion: str
    motion_options: tuple[str, ...] = ()
    cell_options: dict[str, tuple[str, ...]] = dataclasses.field(default_factory=dict)


ROBOT_PRESETS = {
    "panda": RobotPreset("panda"),
    "xarm6": RobotPreset("urdf", ('robot="xarm6"',), {"sapien": ('robot="xarm6"',)}),
}
"""The robots ``--robot`` names: the Franka Panda (the default plugins), and UFactory's xArm 6 from
its URDF (``plugins.motion.urdf``; needs the ``urdf`` extra)."""
RobotName = Literal["panda", "xarm6"]


class DemoSettings(BaseModel):
    """Everything an episode (``pickgraph demo``) is run with: the one definition of each flag's
    default and help."""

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
    cell_option: tuple[str, ...] = Field(
        (), description="an option for the cell plugin's factory, KEY=VALUE (VALUE read as JSON); repeatable"
    )
    cell_file: Path | None = Field(
        None,
        description="the cell description (JSON or TOML; see proto/cell.py): cube edge, table, palette, "
        "cameras; default: the world of proto/world.py",
    )
    motion: str = Field("panda", description="motion backend: a pickgraph.motion plugin")
    motion_option: tuple[str, ...] = Field(
        (), description="an option for the motion plugin's factory, KEY=VALUE; repeatable"
    )
    robot: RobotName | None = Field(
        None,
        description="the robot: its motion plugin with its options, and the cell's option that loads "
        "it (xarm6: --motion urdf, robot=xarm6 for the plugin and the sapien cell; needs "
        "pickgraph[urdf]); --motion-option and --cell-option add to them",
    )
    perception: str = Field(
        "hsv", description="with --rgbd: the pickgraph.perception plugin that reads the pictures"
    )
    perception_option: tuple[str, ...] = Field(
        (), description="an option for the perception plugin's factory, KEY=VALUE; repeatable"
    )
    model: Path | None = Field(None, description="model path (default: the shipped model)")
    guard: bool = Field(True, description="execute the raw GNN's decisions (the guard off)")
    rgbd: bool = Field(
        False,
        description="show the service pictures, not scene graphs: RGB-D frames of the cell's cameras "
        "(ray-cast; drawn by the cell with --render), read by the --perception plugin; when the fixed "
        "camera's view cannot be right, the loop looks again with the wrist camera",
    )
    render: bool = Field(
        False,
        description="with --rgbd: pictures drawn by the cell's renderer (sapien: SAPIEN's rasteriser, "
        "the robot in view; the first picture of a process takes 10-50 s) instead of ray casting",
    )
    fault: Literal["knock", "drop"] | None = Field(
        None,
        description="a cell that injects faults (sapien): knock a stack over (knock) or drop the carried "
        "cube on its way (drop) at step --fault-step, seeded by --seed; the loop looks again and goes "
        "on (a cube it cannot pick is left out; if the goals need it, the episode ends needs_help, "
        "exit code 3)",
    )
    fault_step: int = Field(3, description="the step --fault happens at")
    record: Path | None = Field(
        None,
        description="write the episode to this new folder as a rosbag2 bag (MCAP storage): camera frames, "
        "cube and goal poses (/tf, markers), each decision with its scores, the trajectories and joint "
        "states, stamped with the cell's time (pickgraph replay FILE asks every decision again)",
    )
    view: Path | None = Field(
        None,
        description="log every step to this rerun recording (.rrd; open it with `rerun FILE`): cubes, goals, "
        "each node's scores, the chosen move, the fingertip path and, with --rgbd, the camera's picture "
        "with the cubes read from it (needs pickgraph[view])",
    )
    gif: Path | None = Field(
        None,
        description="draw every step into this GIF: the camera's picture (ray-cast without --rgbd) with the "
        "cubes outlined and the move drawn, beside a top view with the scores",
    )
    still: Path | None = Field(None, description="draw the first step, as --gif does, into this PNG")

    @model_validator(mode="before")
    @classmethod
    def _robot_preset(cls, data: Any) -> Any:
        """``robot`` fills in its preset's motion plugin and options (``_robot_fits`` refuses a
        different ``motion``)."""
        if not isinstance(data, dict) or data.get("robot") not in ROBOT_PRESETS:
            return data
        preset = ROBOT_PRESETS[data["robot"]]
        if data.get("motion", preset.motion) not in (preset.motion, cls.model_fields["motion"].default):
            return data
        cell = data.get("cell", cls.model_fields["cell"].default)
        return {
            **data,
            "motion": preset.motion,
            "motion_option": (*preset.motion_options, *data.get("motion_option", ())),
            "cell_option": (*preset.cell_options.get(cell, ()), *data.get("cell_option", ())),
        }

    @field_validator("robot")
    @classmethod
    def _robot_fits(cls, robot: RobotName | None, info: ValidationInfo) -> RobotName | None:
        motion = info.data.get("motion")
        if robot is not None and motion is not None and motion != ROBOT_PRESETS[robot].motion:
            raise PydanticCustomError(
                "robot_motion",
                "{robot} is planned by --motion {wanted}, not {motion}",
                {"robot": robot, "wanted": ROBOT_PRESETS[robot].motion, "motion": motion},
            )
        return robot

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


class SetUpError(Exception):
    """The episode cannot start (a bad cell, task or plugin): a one-line reason; the exit code is 2."""


class PluginFailure(Exception):
    """A plugin did something its contract does not allow: ``kind`` ``name``'s ``call`` and why."""

    def __init__(self, kind: str, name: str, call: str, cause: str) -> None:
        super().__init__(f"{kind} {name!r}: {call}() {cause}")
        self.kind, self.name, self.call = kind, name, call


class _Stop(Exception):
    """The loop gives up before the goal configuration: how (``code``) and why (the message)."""

    def __init__(self, code: EndCode, message: str) -> None:
        super().__init__(message)
        self.code: EndCode = code


T = TypeVar("T")


def is_refusal(exc: BaseException) -> bool:
    """A ``MotionRefusal``, or (the contract of earlier releases) an exception whose ``code`` is a
    ``FailureCode``."""
    return isinstance(exc, MotionRefusal) or getattr(exc, "code", None) in FailureCode.__args__  # type: ignore[attr-defined]


def guarded(kind: str, name: str, call: str, method: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """``method(*args, **kwargs)`` of plugin ``kind`` ``name``, its bugs as ``PluginFailure``:
    anything it raises but a motion refusal, a wrong return type (the registry's check), and a
    call over ``BUDGET_S`` for ``call``."""
    from pickgraph.plugins.registry import PluginError

    start = time.perf_counter()
    try:
        result = method(*args, **kwargs)
    except PluginError as exc:  # the registry's return-type check: its message names the plugin
        raise PluginFailure(kind, name, call, str(exc).split(": ", 1)[-1].split("() ", 1)[-1]) from exc
    except Exception as exc:
        if kind == "motion" and is_refusal(exc):
            raise
        raise PluginFailure(kind, name, call, f"raised {type(exc).__name__}: {exc}") from exc
    took, budget = time.perf_counter() - start, BUDGET_S.get(call, 60.0)
    if took > budget:
        raise PluginFailure(kind, name, call, f"took {took:.1f} s, over its budget of {budget:.0f} s")
    return result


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
        """``pickgraph demo``'s: 0 completed, ``EXIT_NEEDS_HELP`` when a person must help,
        ``EXIT_PLUGIN_FAILED`` when a plugin failed, else 1."""
        if self.completed:
            return 0
        return {"needs_help": EXIT_NEEDS_HELP, "plugin_failed": EXIT_PLUGIN_FAILED}.get(self.ended or "", 1)


def draw_task(
    options: DemoSettings,
    description: CellDescription,
    n_types: int,
    stack_room_m: float | None,
    reach: ReachCheck | None = None,
) -> Scene:
    """The task of ``options`` as a user would set it up in the cell: no stack taller than the
    cell's ``max_stack_m``, stacks as far apart as the hand needs to reach down between two
    (``stack_room_m``, a motion plugin's; the generator's spacing where it says none), and with a
    motion plugin's ``reach``, every cube and goal where its arm can pick (or place) one, from above
    the task's tallest stack (``_within_reach``): tasks are
    drawn from the seed's generator until one fits (the first, for an arm that reaches the whole
    workspace), at most ``MAX_TASK_DRAWS``. Raises SetUpError."""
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
    rng = np.random.default_rng(options.seed)
    for _ in range(MAX_TASK_DRAWS):
        try:
            task = draw(spec, rng)
        except ValueError as exc:  # e.g. more cubes than the cell's stacks can hold
            raise SetUpError(f"{exc} (the cell's max_stack_m is {description.max_stack_m} m)") from None
        if reach is None or _within_reach(task, reach):
            return task
    raise SetUpError(f"no task of {MAX_TASK_DRAWS} drawn lies within the arm's reach")


MAX_TASK_DRAWS = 500
"""Tasks ``draw_task`` draws for an arm at most before it gives up: an arm whose reach ends inside
the workspace (the xArm 6's, near its far edge, sooner above tall stacks) needs several (docs/
results.md, "#24 motion")."""


def _within_reach(task: Scene, reach: ReachCheck) -> bool:
    """Whether the arm can pick every cube and goal of ``task`` where it lies, and reach above
    each stack at the height of the task's tallest (a cube there, as ``can_reach`` asks it: the
    motions carry cubes over the tallest stack, so an arm whose reach shrinks with height must
    come down onto every stack from there). The highest first: what an arm fails soonest."""
    cubes = sorted((*task.objects, *task.goals), key=lambda e: -e.position[2])
    top = cubes[0].position[2]
    sites = {(e.position[0], e.position[1], top): e.orientation for e in cubes}
    return all(reach.can_reach(site, orientation).ok for site, orientation in sites.items()) and all(
        reach.can_reach(cube.position, cube.orientation).ok for cube in cubes
    )


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclasses.dataclass
class Observation:
    """One step's view of the cell: what the service is asked about (``current``: a scene graph,
    or the fixed camera's frame), the cubes the motion keeps clear of (``around``), and the cubes
    the goals can use (``kept``: ``around`` less those left out)."""

    current: SceneGraph | RgbdFrame
    around: SceneGraph
    kept: SceneGraph


@dataclasses.dataclass
class Plugins:
    """The plugins an episode drives, by kind; ``perception`` reads pictures on the client's side
    (to look again with the wrist camera) and is loaded only with ``rgbd``."""

    motion: Any
    cell: Any
    perception: Any | None


class Episode:
    """One closed-loop episode: the task of ``options`` in its cell (``task``: this one instead of
    the one drawn), through a service of ``planner``; ``say`` gets one line per event, ``judge``
    also scores the network's own pair at each step (the paper's accuracies). ``run()`` raises
    SetUpError before it starts; every other way it ends is in the report."""

    def __init__(
        self,
        options: DemoSettings,
        description: CellDescription,
        planner: Planner,
        say: Callable[[str], None] = print,
        judge: bool = False,
        task: Scene | None = None,
    ) -> None:
        self.options, self.description, self.planner = options, description, planner
        self.say, self.judge, self.task = say, judge, task
        self.edge = description.cube_edge_m
        self.report = EpisodeReport(goals=0)
        self.held_back = HeldBack()
        self.visited: list[SceneGraph] = []  # the cubes at the start of each step
        self.placed: list[tuple[int, tuple[float, float, float]]] = []  # where cubes were put, by type
        self.recorder: Any | None = None  # an EpisodeRecorder with --record
        self.viewer: Any | None = None  # pickgraph.viewing.Views with --view, --gif or --still
        self.clock = 0.0
        """The cell's time (s): the robot time of the moves executed, and a little between events."""
        self._request: m.DecideRequest | None = None  # the last one asked on scene graphs

    # --- set up ---------------------------------------------------------------------------------

    def _load(self, kind: str, name: str, pairs: tuple[str, ...], flag: str, **extra: Any) -> Any:
        from pickgraph.plugins import registry

        try:
            options = {**extra, **registry.parse_options(pairs, flag)}
            context = {"cell": self.description, "n_types": self.planner.n_types}
            return registry.load(kind, name, context, **options)
        except (registry.PluginError, ValueError) as exc:
            raise SetUpError(f"--{'cell' if kind == 'sim' else kind} {name}: {exc}") from None

    def _set_up(self, stack: ExitStack) -> None:
        """The plugins, the task, the cell reset with it, and a service with a client."""
        from pickgraph.clients.client import PickgraphClient
        from pickgraph.looking import CellCameras
        from pickgraph.service.convert import graph_of
        from pickgraph.service.server import PlannerService
        from pickgraph.service.settings import ServiceSettings

        o = self.options
        if o.types > self.planner.n_types:
            raise SetUpError(f"the model knows {self.planner.n_types} types, the task asks for {o.types}")
        motion = self._load("motion", o.motion, o.motion_option, "--motion-option")
        if self.task is None:
            room = motion.stack_room_m if isinstance(motion, StatesHandRoom) else None
            reach = motion if isinstance(motion, ReachCheck) else None
            self.task = draw_task(o, self.description, self.planner.n_types, room, reach)
        self.top_z = max(e.position[2] for e in self.task.entities)
        """The centre height of the task's highest cube or goal (where ``_within_reach`` asks)."""
        extra = {"fault_seed": o.seed} if o.fault else {}
        cell = self._load(
            "sim", o.cell, o.cell_option, "--cell-option", **extra, **({"render": True} if o.render else {})
        )
        stack.callback(self._close_cell, cell)
        wants = (
            (o.render, RendersPictures, "draws no pictures"),
            (o.fault, InjectsFaults, "injects no faults"),
        )
        for wanted, capability, lacks in wants:
            if wanted and not isinstance(cell, capability):
                raise SetUpError(f"cell {o.cell!r} {lacks}")
        perception = (
            self._load("perception", o.perception, o.perception_option, "--perception-option")
            if o.rgbd
            else None
        )
        self.plugins = Plugins(motion, cell, perception)
        self.pickable = Pickable(self.description, motion if isinstance(motion, ReachCheck) else None)
        self.standing = Standing(
            motion.footprint_radius_m if isinstance(motion, StatesHandRoom) else DEFAULT_FOOTPRINT_M
        )
        self.cameras: CellCameras | None = CellCameras(self.description, perception) if o.rgbd else None
        endpoint = f"tcp/127.0.0.1:{_free_port()}"
        settings = ServiceSettings(listen=(endpoint,), instance="demo")
        service_perception = (
            self._load("perception", o.perception, o.perception_option, "--perception-option")
            if o.rgbd
            else None
        )
        name = o.perception if o.rgbd else None
        stack.enter_context(
            PlannerService(self.planner, settings, service_perception, name, self.description)
        )
        self.client: PickgraphClient = stack.enter_context(PickgraphClient(connect=[endpoint], timeout=10.0))
        self.say(
            f"service on {endpoint} with model {self.planner.model_id}; cell {o.cell!r}, motion {o.motion!r}"
        )
        if o.record is not None:
            self.recorder = stack.enter_context(self._recorder(o.record))
        if o.view is not None or o.gif is not None or o.still is not None:
            from pickgraph.viewing import ViewError, open_views

            try:
                views = open_views(self.description, view=o.view, gif=o.gif, still=o.still)
            except ViewError as exc:
                raise SetUpError(str(exc)) from None
            self.viewer = stack.enter_context(views)
        guarded("sim", o.cell, "reset", cell.reset, graph_of(self.task))
        if o.render:
            self.say(f"pictures drawn by: {cell.renderer}")

    def _recorder(self, path: Path) -> Any:
        try:
            from pickgraph.clients.ros2.recording import EpisodeRecorder, RecordingError
        except ImportError as exc:  # the ros2 extra is not installed
            raise SetUpError(f"--record needs rosbags: pip install 'pickgraph[ros2]' ({exc})") from None
        try:
            return EpisodeRecorder(path, cell=self.description)
        except (RecordingError, OSError) as exc:
            raise SetUpError(f"--record {path}: {exc}") from None

    def _tick(self) -> float:
        """The cell's time for the next event recorded (a millisecond after the last)."""
        self.clock += 1e-3
        return self.clock

    def _close_cell(self, cell: Any) -> None:
        try:
            cell.close()
        except Exception as exc:  # the episode's own end says what happened; this is one more line
            self.say(f"  cell {self.options.cell!r}: close() raised {type(exc).__name__}: {exc}")

    def _pictures(self, goal: bool) -> Camera:
        """The cell's own pictures: of the goal configuration, or of the cubes as they are."""
        cell, name = self.plugins.cell, self.options.cell

        def take(camera: str, link_pose: Pose | None) -> RgbdFrame:
            return guarded("sim", name, "picture", cell.picture, camera, goal=goal, link_pose=link_pose)

        return take

    # --- the goal configuration, once -------------------------------------------------------------

    def _show_goal(self) -> None:
        """The one-shot goal configuration as the client memorises it: the cell's, or with cameras as
        the service's perception plugin (or the fused wrist looks) read it."""
        cell = self.plugins.cell
        self.goal: SceneGraph = guarded(
            "sim", self.options.cell, "goal_configuration", cell.goal_configuration
        )
        self.shown = self.goal
        if self.cameras is not None:
            sight = self._see(self._pictures(goal=True) if self.options.render else self.goal)
            self.shown = sight.result.graph if sight.looked_again else self._perceive(sight.frame)
        self.expected = Counter(e.type for e in self.shown.entities)  # each goal needs one cube of its type
        assert self.task is not None
        types = len(set(self.task.types[: self.task.n_objects].tolist()))
        self.say(
            f"task: {self.task.n_objects} cubes of {types} types, {len(self.goal.entities)} goals shown once"
        )
        self.report.goals = len(self.goal.entities)

    def _perceive(self, frame: RgbdFrame) -> SceneGraph:
        from pickgraph.clients.client import PickgraphError

        try:
            return self.client.perceive(frame).scene
        except PickgraphError as error:
            raise self._service_stop(error) from None

    def _see(self, scene: SceneGraph | Camera, expected: dict[int, int] | None = None):  # type: ignore[no-untyped-def]
        """The cameras' sight of ``scene``, with what looking again did said."""
        from pickgraph.looking import PerceptionFailed

        assert self.cameras is not None
        try:
            sight = self.cameras.see(scene, expected)
        except PerceptionFailed as failed:
            raise PluginFailure("perception", self.options.perception, failed.call, failed.cause) from None
        for line in sight.result.looks:
            self.say(f"  looked again: {line}")
        for doubt in sight.result.doubts:
            self.say(f"  still in doubt: {doubt}")
        return sight

    # --- one step -------------------------------------------------------------------------------

    def _observe(self, step: int) -> Observation:
        """The fault of this step, if any; then the cubes as the client knows them."""
        from pickgraph.looking import infer_placed

        o, cell = self.options, self.plugins.cell
        if o.fault and step == o.fault_step:
            moved = guarded("sim", o.cell, o.fault, cell.knock if o.fault == "knock" else cell.drop_next)
            self.say(f"  fault: {o.fault}" + (f" ({', '.join(moved)} moved)" if moved else ""))
        current: SceneGraph | RgbdFrame = guarded("sim", o.cell, "observe", cell.observe)
        assert isinstance(current, SceneGraph)
        if self.judge:
            truth = without(current, self.pickable.left_out(current))
            if not short_types(truth, self.expected):  # else the episode ends needs_help below
                self._judge(truth)
        around = current  # the cubes the motion keeps clear of: as the cameras see them, with rgbd
        if self.cameras is not None:  # the client knows the cubes only from the pictures
            sight = self._see(self._pictures(goal=False) if o.render else current, self.expected)
            around = sight.result.graph
            implied = infer_placed(around, self.expected, self.placed, self.edge)
            for cube in implied:
                self.say(f"  inferred: a type-{cube.type} cube at {cube.position} (put there, unseen)")
            around = around.model_copy(update={"entities": [*around.entities, *implied]})
            current = around if sight.looked_again or implied else sight.frame
            if self.recorder is not None:
                self.recorder.frame(self._tick(), sight.frame, self._first_camera())
            if self.viewer is not None:
                self.viewer.frame(step, sight.frame, self._first_camera(), sight.result.graph)
        elif self.recorder is not None:  # a bag holds the camera's picture even without --rgbd
            self.recorder.frame(self._tick(), self._ray_cast(current), self._first_camera())
        out = self.pickable.left_out(around)
        kept = without(around, out)
        self._note_beside(kept)
        if out:
            current = kept  # the motion still keeps clear of them: they are there
            self._leave_out(out, short_types(kept, self.expected))
        return Observation(current, around, kept)

    def _ray_cast(self, cubes: SceneGraph) -> RgbdFrame:
        """The first camera's picture of ``cubes``, ray-cast (a fixed camera's; a wrist camera's
        from its survey pose)."""
        from pickgraph.looking import survey_pose
        from pickgraph.plugins.sim.camera import RayCastCamera

        name = self._first_camera()
        link = None if self.description.fixed_cameras() else survey_pose(self.description, name)
        return RayCastCamera.of(self.description, name, link).render(cubes)

    def _first_camera(self) -> str:
        cameras = self.description.fixed_cameras() or self.description.wrist_cameras()
        return cameras[0].name

    def _moves_to_avoid(self, seen: Observation) -> list[AvoidMove]:
        """What the holds and the standing refusals rule out; ends the loop when it goes round."""
        around = seen.around
        avoid = [*self.held_back.avoid(around, self.edge), *self.standing.moves(around, self.edge)]
        if _visits(self.visited, around, self.edge) >= MAX_VISITS:  # the guard goes round in circles
            if stuck := blocked(picks_refused(avoid, around), around):
                raise self._needs_help(stuck, "the moves left go round in circles without")
            raise _Stop("no_progress", f"the cubes are where they were {MAX_VISITS} times before")
        self.visited.append(around)
        return avoid

    def _ask(self, seen: Observation, avoid: list[AvoidMove]) -> DecideReply:
        from pickgraph.clients.client import PickgraphError

        current = seen.current
        if self.recorder is not None and not isinstance(current, SceneGraph):
            current = self._perceive(current)  # the service's reading: the recorded request asks again
        options = m.DecideOptions(
            guard=self.options.guard, avoid=avoid,
            scores=self.recorder is not None or self.viewer is not None,  # recorded and viewed with them
            build_order="low_first",  # the hand needs room
            clear_for=self.held_back.waiting(seen.around, self.edge),
        )  # fmt: skip
        t0 = time.perf_counter()
        try:
            reply = self.client.decide(
                goal=self.shown, current=current, guard=options.guard, scores=options.scores,
                avoid=options.avoid, build_order=options.build_order, clear_for=options.clear_for,
            )  # fmt: skip
        except PickgraphError as error:  # e.g. a camera that cannot see a cube behind a stack
            raise self._service_stop(error) from None
        if isinstance(current, SceneGraph):
            self._request = m.DecideRequest(goal=self.shown, current=current, options=options)
        self.report.decide_ms.append((time.perf_counter() - t0) * 1e3)
        if self.report.planned_set_asides is None and reply.outlook is not None:
            outlook = reply.outlook
            self.report.planned_set_asides = outlook.set_asides
            needed = "none" if outlook.direct else f"{outlook.set_asides}"
            exact = "" if outlook.exact else f" (bounded search: at least {outlook.lower_bound})"
            self.say(f"  outlook: completable {outlook.completable}, set-asides needed: {needed}{exact}")
        return reply

    def _plan(self, reply: DecideReply, around: SceneGraph) -> JointTrajectory:
        """The motion plugin's trajectory for ``reply``'s move; raises its refusal."""
        assert reply.object is not None and reply.target is not None
        if reply.goal is None:
            self._set_aside_reachable(reply.target.position)
        picked = Pose(position=reply.object.position, orientation=reply.object.orientation)
        put = Pose(position=reply.target.position, orientation=reply.target.orientation)
        request = MotionRequest.among(picked, put, self.plugins.cell.joint_positions, around)
        t0 = time.perf_counter()
        trajectory = guarded("motion", self.options.motion, "plan", self.plugins.motion.plan, request)
        self.report.plan_ms.append((time.perf_counter() - t0) * 1e3)
        return trajectory

    def _set_aside_reachable(self, spot: tuple[float, float, float]) -> None:
        """Refuse (``MotionRefusal``, at the place) a set-aside spot from which the arm (a
        ``ReachCheck``) could not pick the cube again from above the task's tallest stack, as
        ``draw_task`` asks of the task's own cubes: a cube set down out of that reach would be
        stranded once the stacks are tall."""
        reach = self.pickable.reach
        if reach is None:
            return
        answer = reach.can_reach((spot[0], spot[1], self.top_z))
        if not answer.ok:
            raise MotionRefusal(
                answer.code or "unreachable",
                f"the cube could not be picked there again over the task's tallest stack ({answer.reason})",
                stage="place",
            )

    def _refused(self, reply: DecideReply, exc: BaseException) -> AvoidMove:
        """Say what the motion plugin refused; the move to avoid from now on."""
        assert reply.object is not None and reply.target is not None
        code = getattr(exc, "code", type(exc).__name__)
        message = getattr(exc, "message", None) or str(exc)  # a refusal's str starts with its code
        goal_id = reply.goal.id if reply.goal is not None else None
        where = goal_id or "the table (set aside)"
        self.say(f"  motion refused {reply.object.id} -> {where}: {code}: {message}")
        # A refused set-aside rules out its spot; a refused placement, the move.
        return AvoidMove(
            object=reply.object.id, goal=goal_id, target=reply.target.position if goal_id is None else None,
            blocker=getattr(exc, "entity", None), reason=f"{code}: {message}"[:500],
            stage="pick" if getattr(exc, "stage", None) == "pick" else "place",
        )  # fmt: skip

    def _decide_and_plan(
        self, seen: Observation
    ) -> tuple[DecideReply, JointTrajectory | None, list[AvoidMove]]:
        """Ask and plan until a move is planned or the service has none: the reply, its trajectory
        (None when the reply is not ``ok``) and the moves avoided (the refused ones added)."""
        avoid = self._moves_to_avoid(seen)
        deferred = self.standing.deferred(seen.around, self.shown, self.edge)
        refusals = 0
        while True:
            reply = self._ask(seen, avoid + deferred)
            if reply.status == "deadlock" and (deferred or self.held_back.held):  # all that is left
                self.say("  deferred and held-back moves taken up again: nothing else is left")
                deferred, avoid = [], [m for m in avoid if not m.reason.startswith("held ")]
                self.held_back.release()
                continue
            if reply.status != "ok":
                return reply, None, avoid
            try:
                return reply, self._plan(reply, seen.around), avoid
            except PluginFailure:
                raise
            except Exception as exc:  # guarded: only refusals get here
                avoid.append(self._refused(reply, exc))
                refusals += 1
                if refusals > MAX_REFUSALS_PER_STEP:
                    raise _Stop("motion_refused", f"{refusals} motions refused in one step") from None

    def _execute(
        self,
        step: int,
        reply: DecideReply,
        trajectory: JointTrajectory,
        seen: Observation,
        avoid: list[AvoidMove],
    ) -> None:
        assert reply.object is not None and reply.target is not None
        self.standing.add(avoid, seen.around)  # before the move: where the cubes were when refused
        self._record_motion(trajectory)
        done = guarded("sim", self.options.cell, "execute", self.plugins.cell.execute, trajectory)
        if self.recorder is not None:  # where the cell says the arm ended
            names, joints = trajectory.joint_names, self.plugins.cell.joint_positions
            self.recorder.joint_state(self._tick(), names, joints)
        if reply.action == "place":
            self.placed.append((reply.object.type, reply.target.position))
        else:
            self.held_back.hold(reply, self.shown, avoid, seen.around, self.edge)
        report = self.report
        report.robot_s += done.duration_s
        report.set_asides += reply.action == "set_aside"
        report.knocked += done.knocked
        where = reply.goal.id if reply.goal is not None else "the table (set aside)"
        note = f"  [{'why' if reply.action == 'set_aside' else 'corrected'}: {reply.correction}]"
        self.say(
            f"  {step:2d}. {reply.object.id} (type {reply.object.type}) -> {where}: "
            f"decide {report.decide_ms[-1]:.1f} ms, plan {report.plan_ms[-1]:.0f} ms, "
            f"robot {done.duration_s:.1f} s"
            f"{'  ' + done.message if done.message else ''}{note if reply.corrected else ''}"
        )

    def _record_decision(self, seen: Observation, reply: DecideReply) -> None:
        """The step's scene (the cubes as the client knows them, and the goals) and its decision."""
        if self.recorder is None or self._request is None:
            return
        goals = [
            e.model_copy(update={"kind": "goal", "id": m.GOAL_ID_PREFIX + e.id}) for e in self.shown.entities
        ]
        self.recorder.scene(self._tick(), SceneGraph(entities=[*seen.around.entities, *goals]))
        self.recorder.decision(self._tick(), self._request, reply)

    def _record_motion(self, trajectory: JointTrajectory) -> None:
        """The trajectory, and its joint states as played, from now; the clock then at its end."""
        if self.recorder is None:
            return
        start = self._tick()
        self.recorder.trajectory(start, trajectory)
        self.recorder.joint_states(start, trajectory)
        self.clock = start + trajectory.duration

    def _step(self, step: int) -> bool:
        """One step; False when the service has no move left (done, deadlock, no goals)."""
        seen = self._observe(step)
        reply, trajectory, avoid = self._decide_and_plan(seen)
        self._record_decision(seen, reply)
        if self.viewer is not None:
            self.viewer.scene(step, seen.around, self.shown)
            self.viewer.decision(step, reply)
            if trajectory is not None:
                self.viewer.trajectory(step, trajectory)
        if trajectory is None:
            self.say(f"  service: {reply.status}{': ' + reply.correction if reply.correction else ''}")
            if reply.status == "deadlock" and (
                stuck := blocked(picks_refused(avoid, seen.around), seen.around)
            ):
                raise self._needs_help(stuck, "no move can finish the task without")
            self.report.ended = reply.status  # type: ignore[assignment]
            if reply.status != "done":
                self.report.stopped = f"service: {reply.status}: {reply.correction}"
            return False
        self._execute(step, reply, trajectory, seen, avoid)
        return True

    # --- the whole episode ----------------------------------------------------------------------

    def run(self) -> EpisodeReport:
        with ExitStack() as stack:
            self._set_up(stack)
            try:
                self._show_goal()
                assert self.task is not None
                # A plan sets each cube aside at most once; clearing the way for refused motions takes more.
                for step in range(1, 5 * self.task.n_objects + 2):
                    if not self._step(step):
                        break
                else:
                    self.report.ended, self.report.stopped = (
                        "out_of_steps",
                        f"no goal configuration after {step} steps",
                    )
            except _Stop as stop:
                self.report.ended, self.report.stopped = stop.code, str(stop)
                self.say(f"  {stop.code}: {stop}")
            except PluginFailure as failure:
                self.report.ended, self.report.stopped = "plugin_failed", str(failure)
                self.say(f"  plugin_failed: {failure}")
                return self.report  # the cell's state cannot be trusted: nothing to count
            self._count_filled()
        return self.report

    def _count_filled(self) -> None:
        final = guarded("sim", self.options.cell, "observe", self.plugins.cell.observe)
        cubes = [(np.array(e.position), e.type) for e in final.entities]
        self.report.filled = sum(
            any(t == g.type and np.linalg.norm(p - np.array(g.position)) < self.edge / 2 for p, t in cubes)
            for g in self.goal.entities
        )

    # --- bookkeeping ----------------------------------------------------------------------------

    def _service_stop(self, error: Any) -> Exception:
        """A service refusal as the loop's end: the perception plugin's failure as a plugin failure."""
        if error.code == "perception_failed":
            return PluginFailure(
                "perception", self.options.perception, "perceive", f"failed: {error.message}"
            )
        hint = " (after looking again: see the doubts above)" if self.cameras is not None else ""
        return _Stop("service_error", f"service refused the step: {error.code}: {error.message}{hint}")

    def _judge(self, truth: SceneGraph) -> None:
        """Score the network's own pair on the cell's true state, where placements alone can finish it."""
        from pickgraph.policy.rules import TaskState
        from pickgraph.policy.search import Feasibility
        from pickgraph.service.convert import scene_of_goal

        scene = scene_of_goal(self.goal, truth, self.edge)
        state = TaskState.of(scene)
        search = Feasibility(state.layout)
        if state.done or not search.completable(state):
            return
        raw = self.planner.decide(scene, guard=False)
        self.report.judged += 1
        if raw.object is not None and raw.goal is not None:
            obj, goal_index = scene.ids.index(raw.object.id), scene.ids.index(raw.goal.id) - scene.n_objects
            self.report.valid += state.is_valid(obj, goal_index)
            self.report.correct += (obj, goal_index) in search.good_moves(state)

    def _note_beside(self, cubes: SceneGraph) -> None:
        """Add the ``cubes`` outside the cell's workspace to ``report.beside_workspace``."""
        (x0, x1), (y0, y1) = self.description.workspace_x_m, self.description.workspace_y_m
        for e in cubes.entities:
            x, y, _ = e.position
            if not (x0 <= x <= x1 and y0 <= y <= y1) and e.id not in self.report.beside_workspace:
                self.report.beside_workspace.append(e.id)

    def _leave_out(self, out: list[Unpickable], short: dict[int, tuple[int, int]]) -> None:
        """Say which cubes are left out (each once); raise ``_Stop`` (``needs_help``) when the goals
        need one: its type has fewer cubes left than goals."""
        known = {(c.id, c.code) for c in self.report.left_out}
        for cube in out:
            if (cube.id, cube.code) not in known:
                self.report.left_out.append(cube)
                spare = "" if cube.type in short else "; a spare: the cubes left are enough for the goals"
                self.say(f"  left out: {cube}{spare}")
        if needed := [cube for cube in out if cube.type in short]:
            counts = ", ".join(
                f"{short[t][0]} type-{t} cubes left for {short[t][1]} goals" for t in sorted(short)
            )
            raise self._needs_help(needed, "the goals need", f" ({counts})")

    def _needs_help(self, cubes: list[Unpickable], clause: str, tail: str = "") -> _Stop:
        """The ``needs_help`` end naming ``cubes`` (kept in ``report.help``): '<cube>; <cube>; ``clause``
        it/them``tail``'."""
        self.report.help = cubes
        it = "it" if len(cubes) == 1 else "them"
        return _Stop("needs_help", f"{'; '.join(map(str, cubes))}; {clause} {it}{tail}")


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
