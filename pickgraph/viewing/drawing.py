"""What both viewers draw: palette colours, filled goals, cube outlines in a camera, a move's label."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from pickgraph.proto.cell import CellDescription, pose_matrix
from pickgraph.proto.geometry import quaternion_to_matrix
from pickgraph.proto.messages import GOAL_ID_PREFIX, CameraInfo, DecideReply, EntityMsg, SceneGraph

if TYPE_CHECKING:
    pass

CUT_OFF_M = 1e-3
"""Points nearer the camera plane than this are not projected (behind the camera)."""


def rgb_of(cell: CellDescription, cube_type: int) -> tuple[int, int, int]:
    """The palette colour of a type (types past the palette wrap round)."""
    return cell.palette[cube_type % len(cell.palette)].rgb


def goal_id(goal: EntityMsg) -> str:
    """A goal's id as the service names it in replies and ``goal_scores``."""
    return goal.id if goal.id.startswith(GOAL_ID_PREFIX) else GOAL_ID_PREFIX + goal.id


def filled_goals(cubes: SceneGraph, goals: SceneGraph, edge: float) -> list[bool]:
    """For each goal, whether a cube of its type lies within half an edge of it (how the episode's
    end counts a goal filled)."""
    at = [(np.asarray(c.position), c.type) for c in cubes.entities]
    return [
        any(t == g.type and np.linalg.norm(p - np.asarray(g.position)) < edge / 2 for p, t in at)
        for g in goals.entities
    ]


def cube_corners(cube: EntityMsg, edge: float) -> np.ndarray:
    """The 8 corners of a cube in the world, [8, 3]."""
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    rotation = quaternion_to_matrix(cube.orientation)
    return np.asarray(cube.position) + (signs * edge / 2) @ rotation.T


def project(camera: CameraInfo, points: np.ndarray) -> np.ndarray:
    """Pixel coordinates (u, v) of world ``points`` [N, 3]; NaN for points behind the camera."""
    world_to_camera = np.linalg.inv(pose_matrix(camera.pose))
    local = np.asarray(points, dtype=float) @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
    k = camera.intrinsics
    z = np.where(local[:, 2] > CUT_OFF_M, local[:, 2], np.nan)
    return np.stack([k.fx * local[:, 0] / z + k.cx, k.fy * local[:, 1] / z + k.cy], axis=1)


def outline(camera: CameraInfo, cube: EntityMsg, edge: float) -> tuple[float, float, float, float] | None:
    """The box (u0, v0, u1, v1) round a cube's projected corners; None when it is behind the camera."""
    uv = project(camera, cube_corners(cube, edge))
    if np.isnan(uv).any():
        return None
    (u0, v0), (u1, v1) = uv.min(axis=0), uv.max(axis=0)
    return float(u0), float(v0), float(u1), float(v1)


def move_label(reply: DecideReply) -> str:
    """One line for a reply: the move, with the network's scores of the pair (a placement) or
    whose move it was (the guard's), or the status."""
    if reply.status != "ok" or reply.object is None:
        return {"done": "done: every goal filled"}.get(reply.status, reply.status)
    cube = f"{reply.object.id} (type {reply.object.type})"
    if reply.goal is None:
        return f"{cube} -> set aside (the guard's move)"
    scores = (reply.object_scores.get(reply.object.id), reply.goal_scores.get(reply.goal.id))
    scored = f", scores {scores[0]:.2f} / {scores[1]:.2f}" if None not in scores else ""
    guard = ", corrected by the guard" if reply.corrected else ""
    return f"{cube} -> {reply.goal.id}{scored}{guard}"


# --- rerun ----------------------------------------------------------------------------------------
