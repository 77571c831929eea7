"""The checks of a motion plugin: pick-and-places in the workspace, their samples, gripper and fingertip."""

from __future__ import annotations

import functools
import math
import time
import typing
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from pickgraph.plugin_check.report import Failed, Rows
from pickgraph.plugin_check.scenes import Layout
from pickgraph.plugins import registry
from pickgraph.proto.cell import CellDescription
from pickgraph.proto.messages import EntityMsg, Pose, SceneGraph
from pickgraph.proto.motion import (
    FailureCode,
    GripperCommand,
    JointTrajectory,
    MotionRefusal,
    MotionRequest,
)
from pickgraph.proto.plugins import Reach, ReachCheck, StatesHandRoom, StatesReadyJoints

FAILURE_CODES = frozenset(typing.get_args(FailureCode))
GRASP_TOL_EDGES = 0.4
"""The fingertip closes within 0.4 edge of the cube's centre (the kinematic cell takes it there)."""
BESIDE_TOL_M = 0.003
"""The fingertip over the pick and the place: within 3 mm in the table's plane."""
RELEASE_TOL_M = 0.005
"""The fingertip lets go at the height it grasped at over the place, within 5 mm (a drop)."""
FAR_M = 3.0
"""A cube this far beyond the workspace is out of any table-top robot's reach."""
PLAN_LIMIT_S = 10.0
"""The contract asks ``plan`` for an answer within a few seconds."""


def _motion_scene(layout: Layout) -> list[EntityMsg]:
    """A cube alone, a stack of two and another cube alone, 10 cm and more apart (default cell)."""
    cube = layout.cube
    return [
        cube("a", "object", 0, -1.0, -1.0),
        cube("b0", "object", 1, -0.5, 1.0),
        cube("b1", "object", 2, -0.5, 1.0, 1),
        cube("d", "object", 3, 1.0, 1.0),
    ]


def _motion_requests(layout: Layout, start: list[float]) -> list[tuple[str, MotionRequest]]:
    """Three pick-and-places in the workspace, each among all the scene's cubes."""
    cubes = SceneGraph(entities=_motion_scene(layout))
    where = {e.id: Pose(position=e.position, orientation=e.orientation) for e in cubes.entities}
    moves = [
        ("a cube to a table spot", "a", Pose(position=layout.at(1.0, -1.0))),
        ("a stack's top onto a cube", "b1", Pose(position=layout.at(1.0, 1.0, 1))),
        ("a cube onto a stack", "a", Pose(position=layout.at(-0.5, 1.0, 2))),
    ]
    return [(label, MotionRequest.among(where[cube], place, start, cubes)) for label, cube, place in moves]


def _far_request(layout: Layout, start: list[float]) -> MotionRequest:
    cubes = SceneGraph(entities=_motion_scene(layout)[1:])
    far = Pose(position=layout.at(FAR_M / layout.step, 0.0))
    return MotionRequest.among(far, Pose(position=layout.at(1.0, -1.0)), start, cubes)


def _cells_first(name: str) -> list[str]:
    """Installed cells, the one named like the plugin first (a ``gantry`` cell for a ``gantry`` arm)."""
    cells = registry.available("sim")
    return sorted(cells, key=lambda cell: (cell != name, cell))


def _start_joints(
    plugin: Any, name: str, layout: Layout, context: Mapping[str, Any], joints: Sequence[float] | None
) -> tuple[list[float], str]:
    """The joints the motions start from: ``--joints``, the plugin's own (``StatesReadyJoints``),
    or the joints of the first installed cell (after reset) that the plugin plans from. A cell
    whose joints made ``plan`` fail with anything but a refusal is used too: the plan rows then
    show the failure."""
    if joints is not None:
        return list(joints), f"--joints ({len(joints)} values)"
    if isinstance(plugin, StatesReadyJoints):
        return list(plugin.ready_joints), f"the plugin's ready joints ({len(plugin.ready_joints)} values)"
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
    raise Failed(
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
            raise Failed(f"refused with code {refusal.code!r}, not a FailureCode") from None
        return None, f"refused ({refusal.code}, stage {refusal.stage}): {refusal.message}"
    timings.append(time.perf_counter() - start)
    if not isinstance(trajectory, JointTrajectory):
        raise Failed(f"plan() returned {type(trajectory).__name__}, not JointTrajectory")
    return trajectory, f"{trajectory.duration:.2f} s of motion, planned in {1e3 * timings[-1]:.0f} ms"


def samples_well_formed(trajectory: JointTrajectory, request: MotionRequest) -> tuple[None, str]:
    """One row per time for every array, finite; times from 0, increasing; starts at the request's joints."""
    n, joints = len(trajectory.times), len(trajectory.joint_names)
    if n < 2:
        raise Failed(f"{n} samples: a motion has at least two")
    if joints != len(request.joint_positions):
        raise Failed(f"{joints} joint names for a start of {len(request.joint_positions)} joints")
    arrays = {
        "positions": trajectory.positions,
        "velocities": trajectory.velocities,
        "accelerations": trajectory.accelerations,
    }
    if trajectory.jerks:
        arrays["jerks"] = trajectory.jerks
    for name, rows in arrays.items():
        if len(rows) != n or any(len(row) != joints for row in rows):
            raise Failed(f"{name} is not {n} rows (the times) of {joints} values (the joints)")
    for name, rows in (
        ("tcp_positions", trajectory.tcp_positions),
        ("tcp_quaternions", trajectory.tcp_quaternions),
    ):
        if len(rows) != n:
            raise Failed(f"{name} has {len(rows)} rows for {n} times")
    for name, rows in [
        *arrays.items(),
        ("times", trajectory.times),
        ("tcp_quaternions", trajectory.tcp_quaternions),
    ]:
        if not np.all(np.isfinite(np.asarray(rows, dtype=float))):
            raise Failed(f"{name} holds a value that is not finite")
    times = np.asarray(trajectory.times)
    if abs(times[0]) > 1e-9:
        raise Failed(f"times start at {times[0]:.6g} s, not 0")
    steps = np.diff(times)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0))
        raise Failed(f"times do not increase: sample {k + 1} at {times[k + 1]:.6g} s after {times[k]:.6g} s")
    first = np.asarray(trajectory.positions[0]) - np.asarray(request.joint_positions)
    if np.max(np.abs(first)) > 1e-6:
        k = int(np.argmax(np.abs(first)))
        raise Failed(
            f"the first sample is not the request's joints: {trajectory.joint_names[k]} is "
            f"{trajectory.positions[0][k]:.6g}, the request's {request.joint_positions[k]:.6g}"
        )
    norms = np.linalg.norm(np.asarray(trajectory.tcp_quaternions), axis=1)
    if np.max(np.abs(norms - 1.0)) > 1e-3:
        raise Failed(f"a tcp quaternion has length {norms[np.argmax(np.abs(norms - 1.0))]:.4f}, not 1")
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
        raise Failed(
            f"the velocities of {names[j]} are not those of its positions at {t[k]:.4f} s: it moves "
            f"{dq[k, j]:.4g} in {1e3 * dt[k, 0]:.2f} ms, its velocities say "
            f"{0.5 * (v[k, j] + v[k + 1, j]) * dt[k, 0]:.4g}"
        )
    allowed = (np.maximum(abs_v[:-1], abs_v[1:]) + 0.5 * np.maximum(abs_a[:-1], abs_a[1:]) * dt) * dt
    if (at := worst(np.abs(dq) - (1.1 * allowed + 1e-6))) is not None:
        k, j = at
        raise Failed(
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
        raise Failed(
            f"the accelerations of {names[j]} are not those of its velocities at {t[k]:.4f} s: its velocity "
            f"changes {dv[k, j]:.4g} in {1e3 * dt[k, 0]:.2f} ms, its accelerations say "
            f"{0.5 * (a[k, j] + a[k + 1, j]) * dt[k, 0]:.4g}"
        )
    return None, f"steepest step {np.max(np.abs(dq)):.4g} per sample, fastest joint {np.max(abs_v):.3g}/s"


def grasp_and_release(trajectory: JointTrajectory) -> tuple[tuple[GripperCommand, GripperCommand], str]:
    duration = trajectory.duration
    outside = [c.t for c in trajectory.gripper if not -1e-9 <= c.t <= duration + 1e-9]
    if outside:
        raise Failed(f"gripper commands at {outside} s lie outside the trajectory (0..{duration:.3f} s)")
    ordered = sorted(trajectory.gripper, key=lambda c: c.t)
    grasp = next((c for c in ordered if c.force is not None), None)
    if grasp is None:
        raise Failed("no grasp: a command with force closes the fingers on the cube")
    release = next((c for c in ordered if c.force is None and c.t > grasp.t), None)
    if release is None:
        raise Failed("no command opens the fingers after the grasp")
    return (grasp, release), f"grasp at {grasp.t:.2f} s ({grasp.force:g} N), release at {release.t:.2f} s"


def fingertip_at_pick_and_place(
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
        raise Failed(
            f"at the grasp ({grasp.t:.2f} s) the fingertip is {1e3 * beside:.1f} mm beside and "
            f"{1e3 * held[2]:+.1f} mm above the cube's centre (at most {1e3 * BESIDE_TOL_M:.0f} mm beside, "
            f"{1e3 * GRASP_TOL_EDGES * edge:.0f} mm away)"
        )
    let_go = at(release.t) - np.asarray(request.place.position)
    beside_place, higher = float(np.linalg.norm(let_go[:2])), float(let_go[2] - held[2])
    if beside_place > BESIDE_TOL_M or abs(higher) > RELEASE_TOL_M:
        raise Failed(
            f"at the release ({release.t:.2f} s) the fingertip is {1e3 * beside_place:.1f} mm beside the "
            f"place and {1e3 * higher:+.1f} mm off the height it held the cube at (at most "
            f"{1e3 * BESIDE_TOL_M:.0f} and {1e3 * RELEASE_TOL_M:.0f} mm)"
        )
    lowest = float(tcp[:, 2].min())
    if lowest < cell.table_z_m - 1e-3:
        raise Failed(f"the fingertip goes {1e3 * (cell.table_z_m - lowest):.1f} mm into the table top")
    leaps = np.linalg.norm(np.diff(tcp, axis=0), axis=1)
    if np.max(leaps) > edge:
        k = int(np.argmax(leaps))
        raise Failed(
            f"the fingertip leaps {1e3 * leaps[k]:.1f} mm between {times[k]:.3f} and {times[k + 1]:.3f} s"
        )
    if tcp[-1, 2] < tcp[np.searchsorted(times, release.t).clip(0, len(times) - 1), 2] - 1e-3:
        raise Failed("the fingertip ends lower than where it let the cube go")
    return None, (
        f"grasp {1e3 * beside:.1f} mm beside, {1e3 * held[2]:+.1f} mm above the cube's centre; "
        f"release {1e3 * beside_place:.1f} mm beside the place, {1e3 * higher:+.1f} mm higher"
    )


def _far_refused(plugin: Any, request: MotionRequest) -> tuple[None, str]:
    try:
        plugin.plan(request)
    except MotionRefusal as refusal:
        if refusal.code not in FAILURE_CODES:
            raise Failed(f"refused with code {refusal.code!r}, not a FailureCode") from None
        return None, f"refused ({refusal.code}): {refusal.message}"
    raise Failed(f"planned a motion to a cube {FAR_M:.0f} m beyond the workspace")


def _hand_room(plugin: Any) -> tuple[None, str]:
    values = {name: getattr(plugin, name) for name in ("stack_room_m", "footprint_radius_m")}
    for name, value in values.items():
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise Failed(f"{name} is {value!r}: a positive number of metres")
    return None, ", ".join(f"{k} {1e3 * v:.1f} mm" for k, v in values.items())


def _reach(plugin: Any, layout: Layout) -> tuple[None, str]:
    near = plugin.can_reach(layout.at(0.0, 0.0))
    far = plugin.can_reach(layout.at(FAR_M / layout.step, 0.0))
    for answer in (near, far):
        if not isinstance(answer, Reach):
            raise Failed(f"can_reach() returned {type(answer).__name__}, not Reach")
    if not near.ok:
        raise Failed(f"a cube at the workspace's centre is out of reach: {near.code}: {near.reason}")
    if far.ok:
        raise Failed(f"a cube {FAR_M:.0f} m beyond the workspace is within reach")
    if far.code not in FAILURE_CODES:
        raise Failed(f"the far cube's code {far.code!r} is not a FailureCode")
    return None, f"the workspace's centre: reachable; {FAR_M:.0f} m away: {far.code}"


def check_motion(
    rows: Rows,
    plugin: Any,
    name: str,
    cell: CellDescription,
    context: Mapping[str, Any],
    joints: Sequence[float] | None,
) -> None:
    layout = Layout(cell, int(context["n_types"]))
    start = rows.need("start joints", functools.partial(_start_joints, plugin, name, layout, context, joints))
    timings: list[float] = []
    planned = 0
    for label, request in _motion_requests(layout, start):
        trajectory = rows.check(f"plan ({label})", functools.partial(_plan, plugin, request, timings))
        if trajectory is None:  # refused (a pass) or failed
            continue
        planned += 1
        well_formed, _ = rows.attempt(
            "  samples", functools.partial(samples_well_formed, trajectory, request)
        )
        if not well_formed:
            rows.add("  (the rest of this motion)", "SKIP", "needs well-formed samples")
            continue
        rows.check(
            "  continuous; velocities, accelerations match", functools.partial(_derivatives, trajectory)
        )
        commands = rows.check("  gripper commands", functools.partial(grasp_and_release, trajectory))
        if commands is not None:
            rows.check(
                "  fingertip at the pick and the place",
                functools.partial(fingertip_at_pick_and_place, trajectory, request, *commands, cell),
            )

    def some_planned() -> tuple[None, str]:
        if planned == 0:
            raise Failed("every pick-and-place in the workspace was refused or failed")
        return None, f"{planned} of 3 planned"

    rows.check("plans pick-and-places in the workspace", some_planned)
    rows.check(
        f"refuses a cube {FAR_M:.0f} m away",
        functools.partial(_far_refused, plugin, _far_request(layout, start)),
    )

    def timely() -> tuple[None, str]:
        slowest = max(timings, default=0.0)
        if slowest > PLAN_LIMIT_S:
            raise Failed(f"the slowest plan took {slowest:.1f} s (the contract: a few seconds)")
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
