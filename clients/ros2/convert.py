"""pickgraph's objects to ROS 2 messages and back (rosbags dataclasses of ``Interfaces``).

Conventions: ROS quaternions are (x, y, z, w) fields, pickgraph's tuples (w, x, y, z); poses are in
the world frame (``WORLD_FRAME``); stamps are seconds of the cell's (or the camera's) clock. A
camera's optical frame in ROS has OpenCV's axes (x right, y down, z forward), as pickgraph's
cameras do, so a camera pose passes as it is. Zenoh-free.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from pickgraph.clients.ros2.interfaces import Interfaces
from pickgraph.proto import messages as m
from pickgraph.proto.cell import CellDescription
from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.motion import JointTrajectory

WORLD_FRAME = "world"
GOAL_ALPHA = 0.35
"""Goals are drawn as ghosts of the cubes that fill them."""
FALLBACK_RGB = (200, 200, 200)


class ConversionError(ValueError):
    """A ROS message pickgraph cannot use (an image encoding it does not read, sizes that disagree)."""


# Time --------------------------------------------------------------------------------------------


def ros_time(types: Interfaces, seconds: float) -> Any:
    """``builtin_interfaces/msg/Time`` of ``seconds`` (rounded to the nanosecond)."""
    if not math.isfinite(seconds) or seconds < 0:
        raise ConversionError(f"a ROS time is a non-negative number of seconds, not {seconds!r}")
    nanoseconds = round(seconds * 1e9)
    return types.new("builtin_interfaces/msg/Time", sec=nanoseconds // 10**9, nanosec=nanoseconds % 10**9)


def seconds_of(stamp: Any) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def nanoseconds_of(stamp: Any) -> int:
    return int(stamp.sec) * 10**9 + int(stamp.nanosec)


def header(types: Interfaces, seconds: float, frame_id: str = WORLD_FRAME) -> Any:
    return types.new("std_msgs/msg/Header", stamp=ros_time(types, seconds), frame_id=frame_id)


def duration(types: Interfaces, seconds: float) -> Any:
    nanoseconds = round(seconds * 1e9)
    return types.new("builtin_interfaces/msg/Duration", sec=nanoseconds // 10**9, nanosec=nanoseconds % 10**9)


# Poses -------------------------------------------------------------------------------------------


def ros_pose(types: Interfaces, position: Sequence[float], orientation: Sequence[float]) -> Any:
    """``geometry_msgs/msg/Pose`` of a position and a (w, x, y, z) quaternion."""
    w, x, y, z = (float(c) for c in orientation)
    return types.new(
        "geometry_msgs/msg/Pose",
        position=types.new(
            "geometry_msgs/msg/Point", x=float(position[0]), y=float(position[1]), z=float(position[2])
        ),
        orientation=types.new("geometry_msgs/msg/Quaternion", x=x, y=y, z=z, w=w),
    )


def pose_of(pose: Any) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """Position and (w, x, y, z) quaternion of a ``geometry_msgs/msg/Pose``."""
    p, q = pose.position, pose.orientation
    return (float(p.x), float(p.y), float(p.z)), (float(q.w), float(q.x), float(q.y), float(q.z))


# Scene graphs ------------------------------------------------------------------------------------


def ros_entity(types: Interfaces, entity: m.EntityMsg | m.ChosenEntity | None, kind: str = "") -> Any:
    """``pickgraph_msgs/msg/Entity``; None is the empty entity (empty id)."""
    if entity is None:
        return types.new("pickgraph_msgs/msg/Entity")
    kind = getattr(entity, "kind", kind)
    return types.new(
        "pickgraph_msgs/msg/Entity",
        id=entity.id,
        kind=kind,
        type=int(entity.type),
        pose=ros_pose(types, entity.position, entity.orientation),
        inferred=bool(entity.inferred),
    )


def ros_scene(
    types: Interfaces, scene: m.SceneGraph, seconds: float = 0.0, frame_id: str = WORLD_FRAME
) -> Any:
    """``pickgraph_msgs/msg/SceneGraph`` of a scene graph."""
    return types.new(
        "pickgraph_msgs/msg/SceneGraph",
        header=header(types, seconds, frame_id),
        entities=[ros_entity(types, e) for e in scene.entities],
        cube_edge_m=float(scene.cube_edge_m or 0.0),
    )


def scene_of(message: Any) -> m.SceneGraph:
    """The scene graph of a ``pickgraph_msgs/msg/SceneGraph``; a pydantic ``ValidationError`` for
    one that is not a valid pickgraph scene (the service checks the rest)."""
    entities = []
    for e in message.entities:
        position, orientation = pose_of(e.pose)
        entities.append(
            m.EntityMsg(
                id=e.id,
                kind=e.kind or "object",
                type=int(e.type),
                position=position,
                orientation=orientation,
                inferred=bool(e.inferred),
            )
        )
    edge = float(message.cube_edge_m)
    return m.SceneGraph(entities=entities, cube_edge_m=edge if edge > 0 else None)


def combined(goal: m.SceneGraph, current: m.SceneGraph) -> m.SceneGraph:
    """The scene the one-shot decide decides on: the goal configuration's cubes as goals (ids
    prefixed ``GOAL_ID_PREFIX``) and the current cubes as objects."""
    goals = [e.model_copy(update={"id": m.GOAL_ID_PREFIX + e.id, "kind": "goal"}) for e in goal.entities]
    objects = [e.model_copy(update={"kind": "object"}) for e in current.entities]
    return m.SceneGraph(entities=[*goals, *objects], cube_edge_m=current.cube_edge_m or goal.cube_edge_m)


def decide_request_of(message: Any) -> m.DecideRequest:
    """The ``DecideRequest`` of a ``pickgraph_msgs/srv/Decide_Request``: the scene form when goal
    and current are both empty, else the one-shot form."""
    one_shot = bool(message.goal.entities or message.current.entities)
    if one_shot and message.scene.entities:
        raise ConversionError("give either scene, or goal and current: not all three")
    guard = {0: None, 1: True, 2: False}.get(int(message.guard))
    if int(message.guard) not in (0, 1, 2):
        raise ConversionError(f"guard {message.guard} is none of GUARD_DEFAULT, GUARD_ON, GUARD_OFF")
    avoid = [
        m.AvoidMove(
            object=a.object,
            goal=a.goal or None,
            target=(float(a.target.x), float(a.target.y), float(a.target.z)) if a.has_target else None,
            blocker=a.blocker or None,
            stage=a.stage or "place",
            reason=a.reason,
        )
        for a in message.avoid
    ]
    options = m.DecideOptions(
        guard=guard,
        set_aside=not message.place_only,
        avoid=avoid,
        clear_for=list(message.clear_for),
        build_order=message.build_order or "policy",
    )
    request_id = message.request_id or None
    if one_shot:
        return m.DecideRequest(
            goal=scene_of(message.goal),
            current=scene_of(message.current),
            options=options,
            request_id=request_id,
        )
    return m.DecideRequest(scene=scene_of(message.scene), options=options, request_id=request_id)


def decide_kwargs(request: m.DecideRequest) -> dict[str, Any]:
    """``PickgraphClient.decide``'s arguments that ask ``request`` again."""
    o = request.options
    return {
        "scene": request.scene,
        "goal": request.goal,
        "current": request.current,
        "guard": o.guard,
        "scores": o.scores,
        "set_aside": o.set_aside,
        "avoid": o.avoid,
        "build_order": o.build_order,
        "clear_for": o.clear_for,
        "request_id": request.request_id,
    }


def ros_decide_request(types: Interfaces, request: m.DecideRequest) -> Any:
    """``pickgraph_msgs/srv/Decide_Request`` of a ``DecideRequest`` whose scenes are graphs."""
    for source in (request.scene, request.goal, request.current):
        if source is not None and not isinstance(source, m.SceneGraph):
            raise ConversionError("the ROS 2 decide service takes scene graphs, not frames: perceive first")
    o = request.options
    empty = m.SceneGraph(entities=[])
    return types.new(
        "pickgraph_msgs/srv/Decide_Request",
        scene=ros_scene(types, request.scene or empty),
        goal=ros_scene(types, request.goal or empty),  # type: ignore[arg-type]
        current=ros_scene(types, request.current or empty),  # type: ignore[arg-type]
        guard={None: 0, True: 1, False: 2}[o.guard],
        place_only=not o.set_aside,
        build_order=o.build_order,
        avoid=[
            types.new(
                "pickgraph_msgs/msg/AvoidMove",
                object=a.object,
                goal=a.goal or "",
                has_target=a.target is not None,
                target=types.new(
                    "geometry_msgs/msg/Point", **dict(zip("xyz", a.target or (0.0, 0.0, 0.0), strict=True))
                ),
                blocker=a.blocker or "",
                stage=a.stage,
                reason=a.reason,
            )
            for a in o.avoid
        ],
        clear_for=list(o.clear_for),
        request_id=request.request_id or "",
    )


# Decisions ---------------------------------------------------------------------------------------


def ros_decision(
    types: Interfaces, reply: m.DecideReply, seconds: float = 0.0, frame_id: str = WORLD_FRAME
) -> Any:
    """``pickgraph_msgs/msg/Decision`` of a ``DecideReply``."""
    outlook = reply.outlook
    target = reply.target
    return types.new(
        "pickgraph_msgs/msg/Decision",
        header=header(types, seconds, frame_id),
        status=reply.status,
        action=reply.action or "",
        object=ros_entity(types, reply.object, "object"),
        goal=ros_entity(types, reply.goal, "goal"),
        target=ros_pose(types, target.position, target.orientation)
        if target is not None
        else ros_pose(types, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),
        outlook=types.new(
            "pickgraph_msgs/msg/Outlook",
            known=outlook is not None,
            completable=bool(outlook and outlook.completable),
            direct=bool(outlook and outlook.direct),
            set_asides=outlook.set_asides if outlook else 0,
            lower_bound=outlook.lower_bound if outlook else 0,
            exact=bool(outlook and outlook.exact),
        ),
        object_scores=[
            types.new("pickgraph_msgs/msg/Score", id=k, score=float(v))
            for k, v in reply.object_scores.items()
        ],
        goal_scores=[
            types.new("pickgraph_msgs/msg/Score", id=k, score=float(v)) for k, v in reply.goal_scores.items()
        ],
        corrected=reply.corrected,
        correction=reply.correction or "",
        model_id=reply.model_id,
        instance=reply.instance,
        request_id=reply.request_id or "",
    )


def decision_key(reply: m.DecideReply) -> tuple[Any, ...]:
    """What makes two decisions the same move: status, action, the object and goal picked, and the
    target (to a tenth of a millimetre and a 1e-4 quaternion)."""
    target = None
    if reply.target is not None:
        target = tuple(round(c, 4) for c in (*reply.target.position, *reply.target.orientation))
    return (
        reply.status,
        reply.action,
        reply.object.id if reply.object else None,
        reply.goal.id if reply.goal else None,
        target,
        reply.corrected,
    )


def ros_decision_key(decision: Any) -> tuple[Any, ...]:
    """``decision_key`` of a ``pickgraph_msgs/msg/Decision``."""
    target = None
    if decision.status == "ok":
        position, orientation = pose_of(decision.target)
        target = tuple(round(c, 4) for c in (*position, *orientation))
    return (
        decision.status,
        decision.action or None,
        decision.object.id or None,
        decision.goal.id or None,
        target,
        bool(decision.corrected),
    )


# Markers and transforms --------------------------------------------------------------------------


def ros_markers(
    types: Interfaces,
    scene: m.SceneGraph,
    seconds: float = 0.0,
    cell: CellDescription | None = None,
    frame_id: str = WORLD_FRAME,
) -> Any:
    """``visualization_msgs/msg/MarkerArray`` of a scene: a DELETEALL marker (so that cubes gone
    since the last array vanish), then one CUBE per entity coloured by its type (the cell's
    palette), objects opaque in namespace ``objects``, goals translucent in ``goals``."""
    cell = cell or CellDescription.default()
    edge = float(scene.cube_edge_m or cell.cube_edge_m)
    colours = cell.colours
    stamp = header(types, seconds, frame_id)
    marker_type = types.message_class("visualization_msgs/msg/Marker")
    markers = [types.new("visualization_msgs/msg/Marker", header=stamp, action=marker_type.DELETEALL)]
    for index, entity in enumerate(scene.entities):
        r, g, b = colours[entity.type] if entity.type < len(colours) else FALLBACK_RGB
        goal = entity.kind == "goal"
        markers.append(
            types.new(
                "visualization_msgs/msg/Marker",
                header=stamp,
                ns="goals" if goal else "objects",
                id=index,
                type=marker_type.CUBE,
                action=marker_type.ADD,
                pose=ros_pose(types, entity.position, entity.orientation),
                scale=types.new("geometry_msgs/msg/Vector3", x=edge, y=edge, z=edge),
                color=types.new(
                    "std_msgs/msg/ColorRGBA",
                    r=r / 255.0,
                    g=g / 255.0,
                    b=b / 255.0,
                    a=GOAL_ALPHA if goal else 1.0,
                ),
                frame_locked=False,
                text=entity.id,
            )
        )
    return types.new("visualization_msgs/msg/MarkerArray", markers=markers)


def child_frame(entity: m.EntityMsg) -> str:
    """The tf frame of a cube: ``pickgraph/<kind>/<id>``."""
    return f"pickgraph/{entity.kind}/{entity.id}"


def ros_transforms(
    types: Interfaces, scene: m.SceneGraph, seconds: float = 0.0, frame_id: str = WORLD_FRAME
) -> Any:
    """``tf2_msgs/msg/TFMessage``: each cube's pose as the transform world -> ``child_frame``."""
    transforms = []
    for entity in scene.entities:
        w, x, y, z = entity.orientation
        transforms.append(
            types.new(
                "geometry_msgs/msg/TransformStamped",
                header=header(types, seconds, frame_id),
                child_frame_id=child_frame(entity),
                transform=types.new(
                    "geometry_msgs/msg/Transform",
                    translation=types.new(
                        "geometry_msgs/msg/Vector3",
                        x=entity.position[0],
                        y=entity.position[1],
                        z=entity.position[2],
                    ),
                    rotation=types.new("geometry_msgs/msg/Quaternion", x=x, y=y, z=z, w=w),
                ),
            )
        )
    return types.new("tf2_msgs/msg/TFMessage", transforms=transforms)


# Motion ------------------------------------------------------------------------------------------


def ros_trajectory(types: Interfaces, trajectory: JointTrajectory, seconds: float = 0.0) -> Any:
    """``trajectory_msgs/msg/JointTrajectory`` of a planned motion (positions, velocities,
    accelerations per sample; the header stamp is when it starts). The gripper commands and the
    fingertip poses have no place in it."""
    points = []
    for i, t in enumerate(trajectory.times):
        points.append(
            types.new(
                "trajectory_msgs/msg/JointTrajectoryPoint",
                positions=np.asarray(trajectory.positions[i], np.float64),
                velocities=np.asarray(trajectory.velocities[i] if trajectory.velocities else [], np.float64),
                accelerations=np.asarray(
                    trajectory.accelerations[i] if trajectory.accelerations else [], np.float64
                ),
                time_from_start=duration(types, t),
            )
        )
    return types.new(
        "trajectory_msgs/msg/JointTrajectory",
        header=header(types, seconds, ""),
        joint_names=list(trajectory.joint_names),
        points=points,
    )


def ros_joint_state(
    types: Interfaces,
    names: Sequence[str],
    positions: Sequence[float],
    velocities: Sequence[float] = (),
    seconds: float = 0.0,
) -> Any:
    """``sensor_msgs/msg/JointState`` of one instant."""
    if len(names) != len(positions) or (velocities and len(velocities) != len(names)):
        raise ConversionError(
            f"{len(names)} joint names for {len(positions)} positions, {len(velocities)} velocities"
        )
    return types.new(
        "sensor_msgs/msg/JointState",
        header=header(types, seconds, ""),
        name=list(names),
        position=np.asarray(positions, np.float64),
        velocity=np.asarray(velocities, np.float64),
        effort=np.zeros(0, np.float64),
    )


# Camera frames -----------------------------------------------------------------------------------

_COLOUR_ENCODINGS = {"rgb8": False, "bgr8": True}  # -> whether to swap to RGB
_DEPTH_ENCODINGS = {"16UC1": ("u2", 0.001), "mono16": ("u2", 0.001), "32FC1": ("f4", 1.0)}


def _pixels(image: Any, dtype: str, channels: int) -> np.ndarray:
    """The rows of ``image.data`` as [height, width(, channels)] of ``dtype`` (row padding, the
    ``step`` past width x pixel size, dropped; big-endian data swapped)."""
    item = np.dtype(dtype).itemsize * channels
    height, width, step = int(image.height), int(image.width), int(image.step)
    data = np.asarray(image.data, np.uint8)
    if step < width * item or data.size < step * height:
        raise ConversionError(
            f"an image of {width}x{height} {image.encoding} needs step >= {width * item} and "
            f"{step * height} bytes; it has step {step} and {data.size} bytes"
        )
    rows = data[: step * height].reshape(height, step)[:, : width * item]
    stored = np.dtype(dtype).newbyteorder(">" if image.is_bigendian else "<")
    array = np.ascontiguousarray(rows).view(stored)
    shape = (height, width, channels) if channels > 1 else (height, width)
    return array.reshape(shape).astype(np.dtype(dtype).newbyteorder("<"), copy=False)


def colour_of(image: Any) -> np.ndarray:
    """uint8 [H, W, 3] RGB of a ``sensor_msgs/msg/Image`` in rgb8 or bgr8."""
    if image.encoding not in _COLOUR_ENCODINGS:
        raise ConversionError(f"colour encoding {image.encoding!r}: rgb8 or bgr8 is read")
    pixels = _pixels(image, "u1", 3)
    return np.ascontiguousarray(pixels[:, :, ::-1]) if _COLOUR_ENCODINGS[image.encoding] else pixels


def depth_of(image: Any) -> tuple[np.ndarray, float]:
    """Depth of a ``sensor_msgs/msg/Image`` in 16UC1 (millimetres, REP 118) or 32FC1 (metres),
    and its unit in metres."""
    if image.encoding not in _DEPTH_ENCODINGS:
        raise ConversionError(f"depth encoding {image.encoding!r}: 16UC1 or 32FC1 is read")
    dtype, unit = _DEPTH_ENCODINGS[image.encoding]
    depth = _pixels(image, dtype, 1)
    if dtype == "f4":
        depth = np.where(np.isfinite(depth), depth, np.float32(0.0)).astype(
            "<f4"
        )  # REP 118: NaN/inf, no reading
    return depth, unit


def intrinsics_of(info: Any) -> m.Intrinsics:
    """Pinhole intrinsics of a ``sensor_msgs/msg/CameraInfo`` (its K matrix)."""
    k = np.asarray(info.k, np.float64)
    if not k[0] > 0 or not k[4] > 0:
        raise ConversionError("the camera info has no calibration (K[0] or K[4] is 0)")
    return m.Intrinsics(fx=float(k[0]), fy=float(k[4]), cx=float(k[2]), cy=float(k[5]))


def is_distorted(info: Any) -> bool:
    return bool(np.any(np.abs(np.asarray(info.d, np.float64)) > 1e-9))


def frame_of(colour: Any, depth: Any, info: Any, pose: m.Pose) -> RgbdFrame:
    """The RGB-D frame of a colour image, a depth image registered to it (``aligned_depth_to_color``)
    and the colour camera's info; ``pose`` is the camera's world pose (camera-to-world)."""
    rgb = colour_of(colour)
    depth_array, unit = depth_of(depth)
    if depth_array.shape != rgb.shape[:2]:
        raise ConversionError(
            f"the depth image is {depth_array.shape[1]}x{depth_array.shape[0]} and the colour image "
            f"{rgb.shape[1]}x{rgb.shape[0]}: give depth registered to colour (aligned_depth_to_color)"
        )
    if (int(info.width), int(info.height)) != (rgb.shape[1], rgb.shape[0]) and info.width:
        raise ConversionError(
            f"the camera info is for {info.width}x{info.height}, "
            f"the colour image is {rgb.shape[1]}x{rgb.shape[0]}"
        )
    camera = m.CameraInfo(intrinsics=intrinsics_of(info), pose=pose)
    return RgbdFrame(rgb, depth_array, camera, depth_unit_m=unit)


def ros_image(types: Interfaces, array: np.ndarray, encoding: str, seconds: float, frame_id: str) -> Any:
    """``sensor_msgs/msg/Image`` of an array (uint8 [H, W, 3] for rgb8/bgr8, uint16 [H, W] for
    16UC1, float32 [H, W] for 32FC1), little-endian, unpadded rows."""
    array = np.ascontiguousarray(array)
    height, width = array.shape[:2]
    return types.new(
        "sensor_msgs/msg/Image",
        header=header(types, seconds, frame_id),
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=0,
        step=array.nbytes // height,
        data=array.reshape(-1).view(np.uint8).copy(),
    )


def ros_camera_info(
    types: Interfaces, camera: m.CameraInfo, width: int, height: int, seconds: float, frame_id: str
) -> Any:
    """``sensor_msgs/msg/CameraInfo`` of pinhole intrinsics (no distortion)."""
    k = camera.intrinsics
    return types.new(
        "sensor_msgs/msg/CameraInfo",
        header=header(types, seconds, frame_id),
        height=height,
        width=width,
        distortion_model="plumb_bob",
        d=np.zeros(5, np.float64),
        k=np.array([k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1], np.float64),
        r=np.eye(3).reshape(-1),
        p=np.array([k.fx, 0, k.cx, 0, 0, k.fy, k.cy, 0, 0, 0, 1, 0], np.float64),
    )


def ros_frame(types: Interfaces, frame: RgbdFrame, seconds: float, frame_id: str) -> tuple[Any, Any, Any]:
    """Colour image (rgb8), depth image (16UC1 in millimetres or 32FC1 in metres) and camera info
    of an RGB-D frame, as a RealSense driver publishes them."""
    if frame.depth.dtype == np.uint16:
        depth_mm = frame.depth.astype(np.float64) * (frame.depth_unit_m / 0.001)
        depth = ros_image(
            types, np.clip(np.round(depth_mm), 0, 65535).astype(np.uint16), "16UC1", seconds, frame_id
        )
    else:
        depth = ros_image(types, frame.depth_m().astype(np.float32), "32FC1", seconds, frame_id)
    colour = ros_image(types, frame.colour, "rgb8", seconds, frame_id)
    return colour, depth, ros_camera_info(types, frame.camera, frame.width, frame.height, seconds, frame_id)
