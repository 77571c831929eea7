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
