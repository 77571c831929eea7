"""An episode's set-up (the plugins, the task, the cell reset with it, a service and its client)
and what its steps share: the cell's pictures, its clock, and the goal configuration shown once."""

from __future__ import annotations

import dataclasses
import socket
from collections import Counter
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pickgraph.episode.ends import EpisodeReport, SetUpError, Stop
from pickgraph.episode.plugin_calls import PluginFailure, guarded
from pickgraph.episode.settings import DemoSettings
from pickgraph.episode.task import draw_task
from pickgraph.pickable import Pickable
from pickgraph.proto import messages as m
from pickgraph.proto.errors import CodedError
from pickgraph.proto.messages import Pose, SceneGraph
from pickgraph.proto.plugins import InjectsFaults, ReachCheck, RendersPictures, StatesHandRoom
from pickgraph.refusals import HeldBack, StandingRefusals

if TYPE_CHECKING:
    from pickgraph.clients.client import PickgraphClient
    from pickgraph.looking import Camera, CellCameras
    from pickgraph.policy.planner import Planner
    from pickgraph.policy.scene import Scene
    from pickgraph.proto.cell import CellDescription
    from pickgraph.proto.frames import RgbdFrame

DEFAULT_FOOTPRINT_M = 0.12
"""How near a taller stack may wall a site in, for a motion plugin that does not say
(``StatesHandRoom.footprint_radius_m``)."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclasses.dataclass
class Plugins:
    """The plugins an episode drives, by kind; ``perception`` reads pictures on the client's side
    (to look again with the wrist camera) and is loaded only with ``rgbd``."""

    motion: Any
    cell: Any
    perception: Any | None


class EpisodeSetUp:
    """What an ``Episode`` is made with (see there), its set-up and the calls its steps share."""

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
        """The centre height of the task's highest cube or goal (where ``draw_task`` checks the reach)."""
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
        self.standing_refusals = StandingRefusals(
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
        self.known_goal = self.goal
        """The goal configuration as the client knows it: the cell's, or as the cameras saw it."""
        if self.cameras is not None:
            sight = self._see(self._pictures(goal=True) if self.options.render else self.goal)
            self.known_goal = sight.result.graph if sight.looked_again else self._perceive(sight.frame)
        # Each goal needs one cube of its type.
        self.expected = Counter(e.type for e in self.known_goal.entities)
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

    def _service_stop(self, error: CodedError) -> Exception:
        """A service refusal as the loop's end: the perception plugin's failure as a plugin failure."""
        if error.code == "perception_failed":
            return PluginFailure(
                "perception", self.options.perception, "perceive", f"failed: {error.message}"
            )
        hint = " (after looking again: see the doubts above)" if self.cameras is not None else ""
        return Stop("service_error", f"service refused the step: {error.code}: {error.message}{hint}")
