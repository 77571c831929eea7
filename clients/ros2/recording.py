"""Episodes as rosbag2 bags (MCAP storage), in standard ROS 2 types, and the decisions read back.

    with EpisodeRecorder("episode") as bag:            # a new folder: metadata.yaml + episode_0.mcap
        bag.frame(t, frame, camera="fixed")            # RgbdFrame -> Image x 2 + CameraInfo (+ /tf)
        bag.scene(t, scene)                            # SceneGraph -> /tf + MarkerArray + SceneGraph
        bag.decision(t, request, reply)                # -> Decision + its JSON + the request's JSON
        bag.trajectory(t, trajectory)                  # proto JointTrajectory -> trajectory_msgs
        bag.joint_states(t, trajectory)                # its samples as sensor_msgs/JointState

    for recorded in recorded_decisions("episode"):     # what `pickgraph replay` asks again
        recorded.request, recorded.reply

Stamps are seconds of the cell's clock; they are each message's header stamp and its bag time, and
must not go back on any one topic. ``ros2 bag play`` and Foxglove read the bag as it is; the
pickgraph_msgs types are stored with their definitions, so readers need not have them installed.

Topics (``CAMERA`` is the camera's name, a cube's tf frame is ``pickgraph/<kind>/<id>``):

    /pickgraph/cameras/CAMERA/color/image_raw       sensor_msgs/msg/Image (rgb8)
    /pickgraph/cameras/CAMERA/depth/image_raw       sensor_msgs/msg/Image (16UC1 mm, or 32FC1 m)
    /pickgraph/cameras/CAMERA/color/camera_info     sensor_msgs/msg/CameraInfo
    /tf                                             tf2_msgs/msg/TFMessage (cubes, goals, cameras)
    /pickgraph/scene                                pickgraph_msgs/msg/SceneGraph
    /pickgraph/scene_markers                        visualization_msgs/msg/MarkerArray
    /pickgraph/decision                             pickgraph_msgs/msg/Decision
    /pickgraph/decision_json                        std_msgs/msg/String (DecideReply JSON)
    /pickgraph/decide_request                       std_msgs/msg/String (DecideRequest JSON)
    /pickgraph/trajectory                           trajectory_msgs/msg/JointTrajectory
    /joint_states                                   sensor_msgs/msg/JointState

Zenoh-free.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from pickgraph.clients.ros2 import convert, images
from pickgraph.clients.ros2.interfaces import DEFAULT_DISTRO, Interfaces, interfaces
from pickgraph.proto import messages as m
from pickgraph.proto.cell import CellDescription
from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.motion import JointTrajectory

DECISION = "/pickgraph/decision"
DECISION_JSON = "/pickgraph/decision_json"
REQUEST_JSON = "/pickgraph/decide_request"
SCENE = "/pickgraph/scene"
MARKERS = "/pickgraph/scene_markers"
TRAJECTORY = "/pickgraph/trajectory"
TF = "/tf"
JOINT_STATES = "/joint_states"


def camera_topics(camera: str) -> tuple[str, str, str]:
    """Colour image, depth image and camera info topics of a camera."""
    base = f"/pickgraph/cameras/{camera}"
    return f"{base}/color/image_raw", f"{base}/depth/image_raw", f"{base}/color/camera_info"


def optical_frame(camera: str) -> str:
    return f"{camera}_optical_frame"


class RecordingError(ValueError):
    """A stamp that goes back on a topic, a request that cannot be replayed, or a bag that is not
    an episode."""


class EpisodeRecorder:
    """Writes one episode to a new rosbag2 bag (a folder) with MCAP storage; a context manager.

    Every method takes ``seconds``, the cell's time of what it records."""

    def __init__(
        self, path: str | Path, *, distro: str = DEFAULT_DISTRO, cell: CellDescription | None = None
    ):
        self.path = Path(path)
        self.types: Interfaces = interfaces(distro)
        self.cell = cell or CellDescription.default()
        if self.path.exists():
            raise RecordingError(f"{self.path} exists: an episode bag is a new folder")
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._connections: dict[str, Any] = {}
        self._last: dict[str, int] = {}
        self.steps = 0
        self._open = False

    def open(self) -> EpisodeRecorder:
        if not self._open:
            self._writer.open()
            self._open = True
        return self

    def close(self) -> None:
        if self._open:
            self._writer.close()
            self._open = False

    def __enter__(self) -> EpisodeRecorder:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _write(self, topic: str, typename: str, seconds: float, message: Any) -> None:
        if not self._open:
            raise RecordingError("the recorder is not open: use `with EpisodeRecorder(path) as bag:`")
        stamp = convert.nanoseconds_of(convert.ros_time(self.types, seconds))
        if stamp < self._last.get(topic, 0):
            raise RecordingError(f"{topic}: stamp {seconds:.9f} s is before the last one on the topic")
        connection = self._connections.get(topic)
        if connection is None:
            # The hash is the interfaces' own: rosbags' would be wrong for types with char fields.
            connection = self._writer.add_connection(
                topic,
                typename,
                msgdef=self.types.message_definition(typename),
                rihs01=self.types.type_hash(typename),
            )
            self._connections[topic] = connection
        self._writer.write(connection, stamp, self.types.serialize(message, typename))
        self._last[topic] = stamp

    # What an episode holds -------------------------------------------------------------------------

    def frame(self, seconds: float, frame: RgbdFrame, camera: str = "fixed") -> None:
        """A camera's RGB-D frame: colour, depth and camera info, and the camera's pose on /tf."""
        colour_topic, depth_topic, info_topic = camera_topics(camera)
        colour, depth, info = images.ros_frame(self.types, frame, seconds, optical_frame(camera))
        self._write(colour_topic, "sensor_msgs/msg/Image", seconds, colour)
        self._write(depth_topic, "sensor_msgs/msg/Image", seconds, depth)
        self._write(info_topic, "sensor_msgs/msg/CameraInfo", seconds, info)
        pose = frame.camera.pose
        w, x, y, z = pose.orientation
        t = self.types
        transform = t.new(
            "geometry_msgs/msg/TransformStamped",
            header=convert.header(t, seconds),
            child_frame_id=optical_frame(camera),
            transform=t.new(
                "geometry_msgs/msg/Transform",
                translation=t.new(
                    "geometry_msgs/msg/Vector3", x=pose.position[0], y=pose.position[1], z=pose.position[2]
                ),
                rotation=t.new("geometry_msgs/msg/Quaternion", x=x, y=y, z=z, w=w),
            ),
        )
        self._write(
            TF, "tf2_msgs/msg/TFMessage", seconds, t.new("tf2_msgs/msg/TFMessage", transforms=[transform])
        )

    def scene(self, seconds: float, scene: m.SceneGraph) -> None:
        """The cubes and goals of an instant: their poses on /tf, as markers, and as a scene graph."""
        self._write(TF, "tf2_msgs/msg/TFMessage", seconds, convert.ros_transforms(self.types, scene, seconds))
        markers = convert.ros_markers(self.types, scene, seconds, self.cell)
        self._write(MARKERS, "visualization_msgs/msg/MarkerArray", seconds, markers)
        self._write(
            SCENE, "pickgraph_msgs/msg/SceneGraph", seconds, convert.ros_scene(self.types, scene, seconds)
        )

    def decision(self, seconds: float, request: m.DecideRequest, reply: m.DecideReply) -> None:
        """One decision with the request it answers (scene graphs only: a request with frames is
        perceived first, so that the recorded request can be asked again)."""
        for source in (request.scene, request.goal, request.current):
            if source is not None and not isinstance(source, m.SceneGraph):
                raise RecordingError(
                    "record the scene graphs a decision was made on, not frames: perceive first"
                )
        t = self.types
        self._write(
            REQUEST_JSON,
            "std_msgs/msg/String",
            seconds,
            t.new("std_msgs/msg/String", data=request.model_dump_json()),
        )
        self._write(DECISION, "pickgraph_msgs/msg/Decision", seconds, convert.ros_decision(t, reply, seconds))
        self._write(
            DECISION_JSON,
            "std_msgs/msg/String",
            seconds,
            t.new("std_msgs/msg/String", data=reply.model_dump_json()),
        )
        self.steps += 1

    def trajectory(self, seconds: float, trajectory: JointTrajectory) -> None:
        """A planned motion that starts at ``seconds``."""
        message = convert.ros_trajectory(self.types, trajectory, seconds)
        self._write(TRAJECTORY, "trajectory_msgs/msg/JointTrajectory", seconds, message)

    def joint_state(
        self,
        seconds: float,
        names: Sequence[str],
        positions: Sequence[float],
        velocities: Sequence[float] = (),
    ) -> None:
        message = convert.ros_joint_state(self.types, names, positions, velocities, seconds)
        self._write(JOINT_STATES, "sensor_msgs/msg/JointState", seconds, message)

    def joint_states(self, seconds: float, trajectory: JointTrajectory, rate_hz: float = 50.0) -> int:
        """The joint states of ``trajectory`` played from ``seconds`` (its samples at most
        ``rate_hz`` apart, and its last one); how many were written."""
        if not rate_hz > 0:
            raise RecordingError(f"rate_hz must be positive, not {rate_hz}")
        written, next_t = 0, -math.inf
        last = len(trajectory.times) - 1
        for i, t in enumerate(trajectory.times):
            if t + 1e-9 < next_t and i != last:
                continue
            velocities = trajectory.velocities[i] if trajectory.velocities else []
            self.joint_state(seconds + t, trajectory.joint_names, trajectory.positions[i], velocities)
            written += 1
            next_t = t + 1.0 / rate_hz
        return written


# Reading back ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RecordedDecision:
    """One recorded decision: its step (0, 1, ...), its stamp, the request and the reply."""

    step: int
    seconds: float
    request: m.DecideRequest
    reply: m.DecideReply

    @property
    def scene(self) -> m.SceneGraph:
        """The scene decided on: the request's scene, or its goal and current cubes combined as
        the one-shot decide combines them."""
        if self.request.scene is not None:
            return self.request.scene
        return convert.combined(self.request.goal, self.request.current)  # type: ignore[arg-type]


def recorded_decisions(path: str | Path, *, distro: str = DEFAULT_DISTRO) -> Iterator[RecordedDecision]:
    """Every decision of an episode bag, in order, with the request it answered."""
    types = interfaces(distro)
    path = Path(path)
    if not (path / "metadata.yaml").is_file():
        raise RecordingError(f"{path} is not a rosbag2 bag (no metadata.yaml)")
    with Reader(path) as reader:
        wanted = [c for c in reader.connections if c.topic in (REQUEST_JSON, DECISION_JSON)]
        if {c.topic for c in wanted} != {REQUEST_JSON, DECISION_JSON}:
            raise RecordingError(f"{path} holds no pickgraph decisions ({REQUEST_JSON}, {DECISION_JSON})")
        requests: list[tuple[int, str]] = []
        replies: list[tuple[int, str]] = []
        for connection, stamp, data in reader.messages(connections=wanted):
            text = types.deserialize(data, "std_msgs/msg/String").data
            (requests if connection.topic == REQUEST_JSON else replies).append((stamp, text))
    if len(requests) != len(replies):
        raise RecordingError(f"{path}: {len(requests)} requests for {len(replies)} decisions")
    for step, ((stamp, request), (_, reply)) in enumerate(zip(requests, replies, strict=True)):
        yield RecordedDecision(
            step=step,
            seconds=stamp * 1e-9,
            request=m.DecideRequest.model_validate_json(request),
            reply=m.DecideReply.model_validate_json(reply),
        )
