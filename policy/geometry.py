"""The physical model of cubes: the tolerances of contact, and the checks a scene must pass.

Tolerances are in cube edges, so that one rule holds for any cube size (the scene carries its
edge). ``validate`` refuses (``SceneError``) a scene no policy can plan on or that cannot be
physically so.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pickgraph.proto.errors import CodedError
from pickgraph.proto.messages import QUATERNION_NORM_TOL, TILT_TOL_DEG
from pickgraph.proto.world import TABLE_X_M, TABLE_Y_M, WORKSPACE_X_M, WORKSPACE_Y_M

if TYPE_CHECKING:
    from pickgraph.policy.scene import Scene

REST_Z_TOL = 0.25
"""How far from exactly one edge the vertical gap of two resting cubes may be."""
REST_XY_TOL = 0.75
"""Largest horizontal centre distance at which one cube still rests on another (a pyramid's
half-edge offset is inside it; two cubes side by side, one edge apart, are outside)."""
INSIDE_TOL = 0.5
"""Largest centre distance at which an object sits in a goal."""
COINCIDE_TOL = 0.5
"""Two objects (or two goals) closer than this would occupy one place: the scene is refused."""
PENETRATION_TOL = 0.15
"""Two cubes of one kind whose volumes overlap deeper than this are refused (perception noise of a
millimetre or two on 2 cm cubes stays below it)."""
WORKSPACE_MARGIN = 1.0
"""How far outside the workspace rectangle a goal's centre may lie, in edges."""
_MIN_UPRIGHT = math.cos(math.radians(TILT_TOL_DEG))
"""The vertical component of the most vertical face axis of a cube resting on a face."""


@dataclass(frozen=True)
class Workspace:
    """Where a cell builds stacks (``x``, ``y``: goals and set-aside spots lie in it) and the table
    top around it (``table_x``, ``table_y``: objects may lie anywhere on it, the arm reaching them
    or not). Metres, world frame."""

    x: tuple[float, float] = WORKSPACE_X_M
    y: tuple[float, float] = WORKSPACE_Y_M
    table_x: tuple[float, float] = TABLE_X_M
    table_y: tuple[float, float] = TABLE_Y_M


class SceneError(CodedError, ValueError):
    """A scene that cannot be planned on; ``entity`` names the offending object or goal."""

    def __init__(self, code: str, message: str, entity: str | None = None):
        super().__init__(code, message, None, entity)  # no field


def pairwise(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre distance, horizontal distance and height difference (row minus column) of every pair
    of ``positions`` ([n, 3]); each an [n, n] array."""
    # The coordinates first, so that each difference is a contiguous [n, n] block of one [3, n, n]
    # array (measurements: docs/results.md, "Policy notes moved from docstrings (issue 23)").
    coordinates = np.ascontiguousarray(positions.T)
    d = coordinates[:, :, None] - coordinates[:, None, :]
    squares = d * d
    dxy = np.sqrt(squares[0] + squares[1])
    dist = dxy * dxy
    dist += squares[2]
    return np.sqrt(dist, out=dist), dxy, d[2]


def validate(
    scene: Scene, n_types: int | None = None, workspace: Workspace | None = None, table_z: float | None = None
) -> None:
    """Raise ``SceneError`` for a scene no policy can plan on, or that cannot be physically so.

    Physically impossible: a cube outside the ``workspace`` (when given), two cubes of one kind
    interpenetrating, a cube neither on the table (the plane under the lowest cube) nor resting
    on cubes of its kind; with ``table_z`` (the height of a known table top), also a cube sunk
    into it. A goal configuration may use fewer cubes of a type than there are (the spare cubes
    stay, or are set aside when in the way), never more.
    """
    _check_entries(scene, n_types, workspace)
    dist = scene.pairwise[0]
    near = dist < COINCIDE_TOL * scene.edge
    n_o = scene.n_objects
    if np.count_nonzero(near[:n_o, :n_o]) + np.count_nonzero(near[n_o:, n_o:]) > len(scene.ids):
        _check_overlap(scene)  # more than the diagonal: say which two
    _check_interpenetration(scene)
    _check_support(scene, table_z)


def _check_entries(scene: Scene, n_types: int | None, workspace: Workspace | None) -> None:
    """Ids, poses, types and counts; each refusal names the first entity at fault."""
    ids, types, n_o = scene.ids, scene.types, scene.n_objects
    if len(set(ids)) != len(ids):
        dup = next(i for i, count in Counter(ids).items() if count > 1)
        raise SceneError("duplicate_id", f"two entities have the id {dup!r}", dup)
    bad = ~(np.isfinite(scene.positions).all(axis=1) & np.isfinite(scene.orientations).all(axis=1))
    if bad.any():
        e = scene.entity(int(np.argmax(bad)))
        raise SceneError("non_finite", f"{e.kind} {e.id!r} has a non-finite pose", e.id)
    off_unit = np.abs(scene.orientation_norms - 1.0) > QUATERNION_NORM_TOL
    if off_unit.any():
        node = int(np.argmax(off_unit))
        e = scene.entity(node)
        raise SceneError(
            "bad_orientation",
            f"{e.kind} {e.id!r} has a quaternion of length {scene.orientation_norms[node]:.4g}: a "
            f"rotation's is 1 (within {QUATERNION_NORM_TOL} it is normalised)",
            e.id,
        )
    _check_tilt(scene)
    if workspace is not None:  # before any distance: a cube at 1e38 m would overflow them
        _check_workspace(scene, workspace)
    out_of_range = (types < 0) | (types >= n_types if n_types is not None else False)
    if out_of_range.any():
        e = scene.entity(int(np.argmax(out_of_range)))
        limit = f"0..{n_types - 1}" if n_types is not None else "0 or more"
        raise SceneError(
            "type_out_of_range", f"{e.kind} {e.id!r} has type {e.type}; the model knows {limit}", e.id
        )
    size = int(types.max()) + 1 if len(types) else 0
    objects, goals = np.bincount(types[:n_o], minlength=size), np.bincount(types[n_o:], minlength=size)
    if (goals > objects).any():
        t = int(np.argmax(goals > objects))
        example = scene.entity(n_o + int(np.argmax(types[n_o:] == t)))
        raise SceneError(
            "goals_exceed_objects",
            f"type {t} has {goals[t]} goals but only {objects[t]} objects to fill them",
            example.id,
        )


def _check_overlap(scene: Scene) -> None:
    """Two objects (or two goals) closer than ``COINCIDE_TOL``: the first such pair, refused."""
    ids, n_o = scene.ids, scene.n_objects
    dist = scene.pairwise[0]
    for block in (slice(0, n_o), slice(n_o, len(ids))):
        within = dist[block, block]
        if np.count_nonzero(within < COINCIDE_TOL * scene.edge) > len(within):  # more than the diagonal
            within = within + np.eye(len(within)) * 1e9
            i, j = (int(k) + block.start for k in np.unravel_index(np.argmin(within), within.shape))
            first, second = scene.entity(i), scene.entity(j)
            raise SceneError(
                "overlap", f"{first.kind}s {first.id!r} and {second.id!r} occupy one place", second.id
            )


def upright(orientations: np.ndarray) -> np.ndarray:
    """Per quaternion ``(w, x, y, z)`` row: the vertical component of the cube's most vertical face
    axis (1: resting on a face)."""
    w, x, y, z = orientations.T
    # The world's z axis in the cube's frame: the third row of the rotation matrix.
    up = np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1)
    return np.abs(up).max(axis=1)


def _check_tilt(scene: Scene) -> None:
    """Every cube rests on a face: its most vertical face axis within ``TILT_TOL_DEG``."""
    tilted = upright(scene.orientations) < _MIN_UPRIGHT
    if tilted.any():
        node = int(np.argmax(tilted))
        e = scene.entity(node)
        raise SceneError(
            "tilted",
            f"{e.kind} {e.id!r} is tilted {scene.tilt_deg()[node]:.0f}° from resting on a face "
            f"(at most {TILT_TOL_DEG:.0f}°): on an edge it is neither stacked on nor gripped",
            e.id,
        )


def _check_workspace(scene: Scene, workspace: Workspace) -> None:
    """Goals lie in the workspace (by a margin of ``WORKSPACE_MARGIN`` edges); objects on the table."""
    margin = WORKSPACE_MARGIN * scene.edge
    x, y = scene.positions[:, 0], scene.positions[:, 1]
    goal = np.arange(len(scene.ids)) >= scene.n_objects
    x_range = (
        np.where(goal, workspace.x[0] - margin, workspace.table_x[0]),
        np.where(goal, workspace.x[1] + margin, workspace.table_x[1]),
    )
    y_range = (
        np.where(goal, workspace.y[0] - margin, workspace.table_y[0]),
        np.where(goal, workspace.y[1] + margin, workspace.table_y[1]),
    )
    outside = (x < x_range[0]) | (x > x_range[1]) | (y < y_range[0]) | (y > y_range[1])
    if outside.any():
        e = scene.entity(int(np.argmax(outside)))
        if e.kind == "goal":
            (x0, x1), (y0, y1) = workspace.x, workspace.y
            where = f"the workspace x {x0}..{x1}, y {y0}..{y1} m"
        else:
            where = (
                f"the table x {workspace.table_x[0]}..{workspace.table_x[1]}, "
                f"y {workspace.table_y[0]}..{workspace.table_y[1]} m"
            )
        raise SceneError(
            "outside_workspace",
            f"{e.kind} {e.id!r} at x={e.position[0]:.3g}, y={e.position[1]:.3g} m is outside {where}",
            e.id,
        )


def _check_interpenetration(scene: Scene) -> None:
    """Two upright cubes of one kind overlap when their heights overlap and their yawed squares
    do (separating axes: the four edge normals of the two squares)."""
    _, dxy, dz = scene.pairwise
    edge, n_o = scene.edge, scene.n_objects
    depth_z = edge - np.abs(dz)
    close = (depth_z > PENETRATION_TOL * edge) & (dxy < math.sqrt(2) * edge)
    # Every cube is close to itself; only a pair of one kind beyond that needs the square test.
    # Checked first, since almost no scene has one.
    if np.count_nonzero(close[:n_o, :n_o]) + np.count_nonzero(close[n_o:, n_o:]) == len(scene.ids):
        return
    same_kind = np.zeros_like(dxy, dtype=bool)
    same_kind[:n_o, :n_o] = same_kind[n_o:, n_o:] = True
    close = np.triu(same_kind & close, 1)
    if not close.any():
        return
    w, qx, qy, qz = scene.orientations.T
    yaw = np.arctan2(2 * (w * qz + qx * qy), 1 - 2 * (qy**2 + qz**2))
    for i, j in zip(*np.nonzero(close), strict=True):
        axes = np.array([yaw[i], yaw[i] + math.pi / 2, yaw[j], yaw[j] + math.pi / 2])
        normals = np.stack([np.cos(axes), np.sin(axes)], axis=1)
        centre_gap = np.abs(normals @ (scene.positions[i, :2] - scene.positions[j, :2]))
        radius_i = 0.5 * edge * (np.abs(np.cos(axes - yaw[i])) + np.abs(np.sin(axes - yaw[i])))
        radius_j = 0.5 * edge * (np.abs(np.cos(axes - yaw[j])) + np.abs(np.sin(axes - yaw[j])))
        depth_xy = float((radius_i + radius_j - centre_gap).min())
        if min(depth_xy, float(depth_z[i, j])) > PENETRATION_TOL * edge:
            first, second = scene.entity(int(i)), scene.entity(int(j))
            raise SceneError(
                "interpenetrating",
                f"{first.kind}s {first.id!r} and {second.id!r} overlap by {depth_xy * 1e3:.1f} mm: "
                "two solid cubes cannot",
                second.id,
            )


def _check_support(scene: Scene, table_z: float | None) -> None:
    """Every cube lies on the table (at ``table_z``; None: the plane under the lowest cube) or
    rests on cubes of its kind."""
    if not len(scene):
        return
    bottoms = scene.positions[:, 2] - scene.edge / 2
    table = bottoms.min() if table_z is None else table_z
    sunk = bottoms < table - REST_Z_TOL * scene.edge
    if sunk.any():
        e = scene.entity(int(np.argmax(sunk)))
        depth = table - bottoms[int(np.argmax(sunk))]
        raise SceneError(
            "interpenetrating", f"{e.kind} {e.id!r} is {depth * 1e3:.0f} mm into the table top", e.id
        )
    floating = scene.floating(table)
    if floating.any():
        e = scene.entity(int(np.argmax(floating)))
        gap = bottoms[int(np.argmax(floating))] - table
        raise SceneError(
            "floating",
            f"{e.kind} {e.id!r} is {gap * 1e3:.0f} mm above the table with no {e.kind} under it",
            e.id,
        )
