"""The ROS 2 face of a pickgraph service: camera topics in, decisions out, ``decide`` as a service.

A ``Bridge`` lives on a ``RosNode`` (rmw_zenoh conventions, no ROS installation) and asks a
pickgraph service through a ``PickgraphClient``. Under the node's name (``~`` below):

- it subscribes to a camera's colour image (rgb8/bgr8), its registered depth image (16UC1 in
  millimetres or 32FC1 in metres) and the colour camera's info, and pairs colour and depth by
  stamp (within ``max_skew_s``) into RGB-D frames;
- ``~/memorise_goal`` (std_srvs/srv/Trigger) perceives the latest frame as the goal configuration;
- with ``decide_on="frame"`` every new frame after that is perceived and decided on (the newest
  one when the service is slower than the camera); ``~/decide_now`` (Trigger) decides on the
  latest frame at any time;
- ``~/decide`` (pickgraph_msgs/srv/Decide) decides on scene graphs given in the request;
- every decision is published as ``~/decision`` (pickgraph_msgs/msg/Decision) and
  ``~/decision_json`` (std_msgs/msg/String, the DecideReply's JSON), its scene as ``~/scene``
  (pickgraph_msgs/msg/SceneGraph) and ``~/scene_markers`` (visualization_msgs/msg/MarkerArray);
- ``publish_trajectory`` publishes a planned motion on ``~/trajectory``
  (trajectory_msgs/msg/JointTrajectory).

The camera's world pose is ``camera_pose`` (camera-to-world, optical axes) when given, else the
service's cell camera ``camera_name`` gives intrinsics and pose. Frames keep the distortion they
were published with: use rectified images when the camera's D is not zero.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Literal, Protocol

from pickgraph.clients.ros2 import convert, images, rmw
from pickgraph.clients.ros2.node import MessageInfo, RosNode
from pickgraph.proto import messages as m
from pickgraph.proto.cell import CellDescription
from pickgraph.proto.errors import ProtocolError
from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.motion import JointTrajectory

COLOUR_TOPIC = "/camera/camera/color/image_raw"
DEPTH_TOPIC = "/camera/camera/aligned_depth_to_color/image_raw"
INFO_TOPIC = "/camera/camera/color/camera_info"
"""A RealSense driver's topics (realsense2_camera's defaults, camera ``camera`` in namespace ``camera``)."""
TRIGGER = "std_srvs/srv/Trigger"
DECIDE = "pickgraph_msgs/srv/Decide"
_KEEP = 8
"""Colour and depth messages kept while waiting for their counterpart."""


class Planner(Protocol):
    """What the bridge needs of a pickgraph client (``PickgraphClient`` is one)."""

    def perceive(self, frame: RgbdFrame, request_id: str | None = None) -> m.PerceiveReply: ...

    def perceive_views(self, views: list[Any], request_id: str | None = None) -> m.PerceiveReply: ...

    def decide(self, scene: m.SceneGraph | None = None, **kwargs: Any) -> m.DecideReply: ...


@dataclass(frozen=True)
class BridgeSettings:
    colour_topic: str = COLOUR_TOPIC
    depth_topic: str = DEPTH_TOPIC
    info_topic: str = INFO_TOPIC
    camera_pose: m.Pose | None = None
    """The camera's world pose (camera-to-world, optical axes); None: ``camera_name``'s."""
    camera_name: str = "fixed"
    """The service's cell camera whose intrinsics and pose the frames take (without camera_pose)."""
    max_skew_s: float = 0.005
    """Colour and depth stamps this close are one instant."""
    decide_on: Literal["frame", "request"] = "frame"
    min_period_s: float = 0.0
    """Decide on frames at most this often (0: on every new frame the service keeps up with)."""
    guard: bool | None = None
    set_aside: bool = True
    world_frame: str = convert.WORLD_FRAME


@dataclass(frozen=True)
class FramePair:
    """A colour image and the depth image of the same instant, with the camera info of the time."""

    colour: Any
    depth: Any
    info: Any

    @property
    def seconds(self) -> float:
        return convert.seconds_of(self.colour.header.stamp)


def _complain(message: str) -> None:
    print(f"pickgraph ros2: {message}", file=sys.stderr)


class Bridge:
    """Camera topics in, decisions out (module docstring); ``start()`` it, ``close()`` it."""

    def __init__(
        self,
        node: RosNode,
        planner: Planner,
        settings: BridgeSettings | None = None,
        cell: CellDescription | None = None,
        recorder: Any | None = None,
    ):
        self.node = node
        self.recorder = recorder
        """An open ``EpisodeRecorder``: every frame pair decided on, its scene and its decision."""
        self.planner = planner
        self.settings = settings or BridgeSettings()
        self.cell = cell or CellDescription.default()
        self.types = node.types
        self.goal: m.SceneGraph | None = None
        self.decisions = 0
        self._colours: deque[Any] = deque(maxlen=_KEEP)
        self._depths: deque[Any] = deque(maxlen=_KEEP)
        self._info: Any = None
        self._latest: FramePair | None = None
        self._fresh = False  # a pair not yet decided on
        self._changed = threading.Condition()
        self._stop = False
        self._planner_lock = threading.Lock()  # one request in flight: the service keeps order
        self._warned: set[str] = set()
        self._worker: threading.Thread | None = None

    # Lifecycle -----------------------------------------------------------------------------------

    def start(self) -> Bridge:
        node, s = self.node, self.settings
        self.decision_pub = node.publisher("~/decision", "pickgraph_msgs/msg/Decision")
        self.json_pub = node.publisher("~/decision_json", "std_msgs/msg/String")
        self.scene_pub = node.publisher("~/scene", "pickgraph_msgs/msg/SceneGraph")
        self.markers_pub = node.publisher("~/scene_markers", "visualization_msgs/msg/MarkerArray")
        self.trajectory_pub = node.publisher("~/trajectory", "trajectory_msgs/msg/JointTrajectory")
        node.subscribe(s.colour_topic, "sensor_msgs/msg/Image", self._on_colour, rmw.SENSOR_QOS)
        node.subscribe(s.depth_topic, "sensor_msgs/msg/Image", self._on_depth, rmw.SENSOR_QOS)
        node.subscribe(s.info_topic, "sensor_msgs/msg/CameraInfo", self._on_info, rmw.SENSOR_QOS)
        node.serve("~/memorise_goal", TRIGGER, self._memorise_goal)
        node.serve("~/decide_now", TRIGGER, self._decide_now)
        node.serve("~/decide", DECIDE, self._decide_service)
        if s.decide_on == "frame":
            self._worker = threading.Thread(target=self._decide_frames, name="ros2-bridge", daemon=True)
            self._worker.start()
        return self

    def close(self) -> None:
        with self._changed:
            self._stop = True
            self._changed.notify_all()
        if self._worker is not None:
            self._worker.join(timeout=10.0)

    def __enter__(self) -> Bridge:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # Camera topics -------------------------------------------------------------------------------

    def _on_colour(self, message: Any, info: MessageInfo) -> None:
        self._arrived(message, self._colours, self._depths, colour_first=True)

    def _on_depth(self, message: Any, info: MessageInfo) -> None:
        self._arrived(message, self._depths, self._colours, colour_first=False)

    def _on_info(self, message: Any, info: MessageInfo) -> None:
        with self._changed:
            self._info = message

    def _arrived(self, message: Any, mine: deque[Any], theirs: deque[Any], colour_first: bool) -> None:
        stamp = convert.seconds_of(message.header.stamp)
        with self._changed:
            match = min(
                (
                    other
                    for other in theirs
                    if abs(convert.seconds_of(other.header.stamp) - stamp) <= self.settings.max_skew_s
                ),
                key=lambda other: abs(convert.seconds_of(other.header.stamp) - stamp),
                default=None,
            )
            if match is None or self._info is None:
                mine.append(message)
                return
            # By identity: messages compare by value, numpy arrays included.
            del theirs[next(i for i, other in enumerate(theirs) if other is match)]
            colour, depth = (message, match) if colour_first else (match, message)
            pair = FramePair(colour, depth, self._info)
            if self._latest is not None and pair.seconds <= self._latest.seconds:
                return  # a late straggler: the newest pair stays the newest
            self._latest = pair
            self._fresh = True
            self._changed.notify_all()

    def latest(self, timeout: float = 0.0) -> FramePair | None:
        """The newest frame pair, waiting up to ``timeout`` seconds for a first one."""
        give_up = time.monotonic() + timeout
        with self._changed:
            while self._latest is None and not self._stop and time.monotonic() < give_up:
                self._changed.wait(give_up - time.monotonic())
            return self._latest

    def frame(self, pair: FramePair) -> RgbdFrame:
        """The RGB-D frame of a pair; its camera pose is ``camera_pose`` (or a stand-in the service
        replaces by its ``camera_name``)."""
        if images.is_distorted(pair.info) and "distortion" not in self._warned:
            self._warned.add("distortion")
            _complain(
                "the camera info has distortion coefficients: frames are used as they are (rectify first)"
            )
        pose = self.settings.camera_pose or m.Pose(position=(0.0, 0.0, 0.0))
        return images.frame_of(pair.colour, pair.depth, pair.info, pose)

    def perceive(self, pair: FramePair) -> m.SceneGraph:
        """The scene the service perceives in ``pair``: the frame with ``camera_pose``, or as a
        one-view frame set naming ``camera_name`` (a perception plugin that fuses views, as
        ``hsv`` does, takes it)."""
        frame = self.frame(pair)
        with self._planner_lock:
            if self.settings.camera_pose is not None:
                return self.planner.perceive(frame).scene
            return self.planner.perceive_views([(frame, self.settings.camera_name, None)]).scene

    def memorise(self, pair: FramePair) -> m.SceneGraph:
        """Perceive ``pair`` as the goal configuration and keep it."""
        self.goal = self.perceive(pair)
        return self.goal

    def decide_pair(self, pair: FramePair) -> tuple[m.DecideReply, m.SceneGraph]:
        """Perceive ``pair``, decide on it against the memorised goal and publish the decision."""
        if self.goal is None:
            raise ProtocolError(
                "invalid_request", "no goal configuration memorised: call ~/memorise_goal first"
            )
        current = self.perceive(pair)
        goal = self.goal
        options = m.DecideOptions(guard=self.settings.guard, set_aside=self.settings.set_aside)
        with self._planner_lock:
            reply = self.planner.decide(
                goal=goal, current=current, guard=options.guard, set_aside=options.set_aside
            )
            scene = convert.combined(goal, current)
            if self.recorder is not None:
                self.recorder.frame(pair.seconds, self.frame(pair), self.settings.camera_name or "camera")
                self._record(
                    pair.seconds, scene, m.DecideRequest(goal=goal, current=current, options=options), reply
                )
        self.publish_decision(reply, scene, pair.seconds)
        return reply, scene

    def _record(
        self, seconds: float, scene: m.SceneGraph, request: m.DecideRequest, reply: m.DecideReply
    ) -> None:
        """The scene and the decision, a microsecond apart (a topic's stamps may not go back)."""
        assert self.recorder is not None
        self.recorder.scene(seconds, scene)
        self.recorder.decision(seconds + 1e-6, request, reply)

    def decide_request(self, request: m.DecideRequest, seconds: float) -> m.DecideReply:
        """Decide on a request of scene graphs and publish the decision."""
        goal, current = request.goal, request.current
        scene = request.scene if request.scene is not None else convert.combined(goal, current)  # type: ignore[arg-type]
        with self._planner_lock:
            reply = self.planner.decide(**convert.decide_kwargs(request))
            if self.recorder is not None:
                self._record(seconds, scene, request, reply)
        self.publish_decision(reply, scene, seconds)
        return reply

    def _decide_frames(self) -> None:
        """The worker of ``decide_on="frame"``: the newest pair, once a goal is memorised."""
        last = 0.0
        while True:
            with self._changed:
                while not self._stop and not (self._fresh and self.goal is not None):
                    self._changed.wait(0.5)
                if self._stop:
                    return
                pair, self._fresh = self._latest, False
            assert pair is not None  # a fresh pair is the latest one
            wait = self.settings.min_period_s - (time.monotonic() - last)
            if wait > 0:
                time.sleep(wait)
            last = time.monotonic()
            try:
                self.decide_pair(pair)
            except Exception as exc:  # the service refused or vanished: report, keep going
                _complain(f"deciding on the frame of {pair.seconds:.3f} s: {_reason(exc)}")

    # Publishing ------------------------------------------------------------------------------------

    def publish_decision(self, reply: m.DecideReply, scene: m.SceneGraph, seconds: float) -> None:
        """Publish a decision, its JSON, its scene and the scene's markers, stamped ``seconds``."""
        t, frame_id = self.types, self.settings.world_frame
        self.decision_pub.publish(convert.ros_decision(t, reply, seconds, frame_id))
        self.json_pub.publish(t.new("std_msgs/msg/String", data=reply.model_dump_json()))
        self.scene_pub.publish(convert.ros_scene(t, scene, seconds, frame_id))
        self.markers_pub.publish(convert.ros_markers(t, scene, seconds, self.cell, frame_id))
        self.decisions += 1

    def publish_trajectory(self, trajectory: JointTrajectory, seconds: float | None = None) -> None:
        """Publish a planned motion on ``~/trajectory``, stamped ``seconds`` (now when None)."""
        stamp = time.time() if seconds is None else seconds
        self.trajectory_pub.publish(convert.ros_trajectory(self.types, trajectory, stamp))

    # Services --------------------------------------------------------------------------------------

    def _trigger(self, success: bool, message: str) -> Any:
        return self.types.new("std_srvs/srv/Trigger_Response", success=success, message=message)

    def _memorise_goal(self, request: Any, info: MessageInfo) -> Any:
        pair = self.latest(timeout=1.0)
        if pair is None:
            return self._trigger(False, f"no frame yet: nothing paired on {self.settings.colour_topic}")
        try:
            goal = self.memorise(pair)
        except Exception as exc:
            return self._trigger(False, _reason(exc))
        with self._changed:
            self._changed.notify_all()  # the frame worker may start
        types = sorted({e.type for e in goal.entities})
        return self._trigger(
            True, f"memorised {len(goal.entities)} cubes (types {types}) at {pair.seconds:.3f} s"
        )

    def _decide_now(self, request: Any, info: MessageInfo) -> Any:
        pair = self.latest(timeout=1.0)
        if pair is None:
            return self._trigger(False, f"no frame yet: nothing paired on {self.settings.colour_topic}")
        try:
            reply, _ = self.decide_pair(pair)
        except Exception as exc:
            return self._trigger(False, _reason(exc))
        return self._trigger(True, describe(reply))

    def _decide_service(self, request: Any, info: MessageInfo) -> Any:
        t = self.types
        stamp = request.current.header.stamp if request.current.entities else request.scene.header.stamp
        seconds = convert.seconds_of(stamp) or time.time()
        try:
            reply = self.decide_request(convert.decide_request_of(request), seconds)
        except Exception as exc:
            code, message, field, entity = _error_parts(exc)
            return t.new(
                "pickgraph_msgs/srv/Decide_Response",
                success=False,
                error_code=code,
                error_message=message,
                error_field=field or "",
                error_entity=entity or "",
            )
        return t.new(
            "pickgraph_msgs/srv/Decide_Response",
            success=True,
            decision=convert.ros_decision(t, reply, seconds, self.settings.world_frame),
        )


def describe(reply: m.DecideReply) -> str:
    """One line for people: what to do."""
    if reply.status != "ok" or reply.object is None:
        return reply.status
    where = f"into {reply.goal.id}" if reply.goal is not None else "aside"
    fix = f" (corrected: {reply.correction})" if reply.corrected else ""
    return f"ok: put {reply.object.id} {where}{fix}"


def _error_parts(exc: BaseException) -> tuple[str, str, str | None, str | None]:
    if isinstance(exc, ProtocolError):
        return exc.code, exc.message, exc.field, exc.entity
    errors = getattr(exc, "errors", None)
    if callable(errors):  # pydantic's ValidationError: a field of the request that does not fit
        first = errors()[0]
        field = ".".join(str(p) for p in first.get("loc", ()))
        return "invalid_request", str(first.get("msg", exc)), field or None, None
    return "invalid_request", str(exc), None, None


def _reason(exc: BaseException) -> str:
    code, message, field, entity = _error_parts(exc)
    where = "".join(f" [{k} {v}]" for k, v in (("field", field), ("entity", entity)) if v)
    return f"{code}: {message}{where}"
