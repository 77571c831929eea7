"""An independent check that a planned Panda motion keeps clear of the cubes around it.

Independent of the planner's sphere cover (``plugins.motion.clearance``): the capsules and finger
boxes of ``kinematics`` (Franka's published collision model) are sampled directly — capsule axes
every 1 mm, box and held-cube surfaces on a 2 mm grid — and their exact distances to each cube's
box are taken at every sample of the trajectory. The sampling can overstate a distance by at most
half the spacing along an axis (0.5 mm) or half a grid diagonal on a surface (1.5 mm), so that much
is taken off, and at each sample half of how far the shape's link moves to the next: the check
can only understate a clearance. ``settled_clearance`` repeats a check that failed on the same
request sampled at 1 kHz with a 1 mm surface grid, where the slack is a third as large. Used by
tests/plugins/test_motion.py and benchmarks/bench_motion.py.
"""

from __future__ import annotations

import math

import numpy as np

from pickgraph.plugins.motion import PandaPickAndPlace, SampledTrajectory
from pickgraph.plugins.motion.kinematics import (
    CAPSULES,
    FINGER_BOXES,
    HAND,
    HAND_TCP_D,
    LINK_NAMES,
    READY,
    link_frames,
)
from pickgraph.proto.geometry import quaternion_to_matrix, yaw_quaternion
from pickgraph.proto.motion import MotionRequest

TABLE_Z = 0.2
CUBE = 0.02
AXIS_STEP = 0.001
SURFACE_STEP = 0.002
SUPPORT_REQUIRED = 0.001
"""What the check asks of the cubes under the pick and the goal: not touched."""
CHECK_STRIDE = 1
CAPPED = 0.005
"""Margins above this are not computed exactly: the check answers "at least 5 mm to spare"."""


def _box_surface(centre: np.ndarray, half: np.ndarray, roll: float, step: float) -> np.ndarray:
    points = []
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        u = np.linspace(-half[others[0]], half[others[0]], max(2, math.ceil(2 * half[others[0]] / step) + 1))
        v = np.linspace(-half[others[1]], half[others[1]], max(2, math.ceil(2 * half[others[1]] / step) + 1))
        grid_u, grid_v = np.meshgrid(u, v, indexing="ij")
        for sign in (-1.0, 1.0):
            face = np.zeros((grid_u.size, 3))
            face[:, axis] = sign * half[axis]
            face[:, others[0]] = grid_u.ravel()
            face[:, others[1]] = grid_v.ravel()
            points.append(face)
    surface = np.vstack(points)
    c, s = math.cos(roll), math.sin(roll)
    return surface @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]]).T + centre


def _shapes(grasp_lift: float, step: float) -> list[tuple[int, np.ndarray, float, float, bool]]:
    """(link index, points in the link frame, radius, sampling slack, is the held cube)."""
    shapes = []
    for capsule in CAPSULES:
        start, end = capsule.ends()
        count = max(2, math.ceil(capsule.length / AXIS_STEP) + 1)
        points = start + np.linspace(0.0, 1.0, count)[:, None] * (end - start)
        shapes.append((LINK_NAMES.index(capsule.link), points, capsule.radius, 0.5 * AXIS_STEP, False))
    for box in FINGER_BOXES:
        points = _box_surface(np.asarray(box.centre), np.asarray(box.half_size), box.roll, step)
        shapes.append((LINK_NAMES.index(box.link), points, 0.0, step * math.sqrt(2) / 2, False))
    held = _box_surface(np.array([0.0, 0.0, HAND_TCP_D + grasp_lift]), np.full(3, CUBE / 2), 0.0, step)
    shapes.append((HAND, held, 0.0, step * math.sqrt(2) / 2, True))
    return shapes


def _box_distance(points: np.ndarray, centre: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    local = (points - centre) @ rotation  # into the cube's frame
    excess = np.abs(local) - CUBE / 2
    return np.linalg.norm(np.maximum(excess, 0.0), axis=-1) + np.minimum(excess.max(axis=-1), 0.0)


def independent_clearance(
    samples: SampledTrajectory,
    request: MotionRequest,
    planner: PandaPickAndPlace,
    surface_step: float = SURFACE_STEP,
) -> float:
    """The smallest margin (m) of distance over requirement: 1 cm from every cube but the picked one
    (``planner.keep_clear``), ``SUPPORT_REQUIRED`` from the cubes under the pick and the goal; the
    held cube (lift to release) only from the others, and on the lift not from the cubes wholly
    below the picked one's bottom; at most ``CAPPED``. Negative: a collision."""
    pick = np.asarray(request.pick.position)
    place = np.asarray(request.place.position)
    centres = np.asarray(request.obstacles, dtype=float)
    orientations = request.obstacle_orientations or [(1.0, 0.0, 0.0, 0.0)] * len(centres)
    rotations = [quaternion_to_matrix(np.asarray(q)) for q in orientations]
    keep = np.linalg.norm(centres - pick, axis=1) >= CUBE / 2
    under = np.zeros(len(centres), dtype=bool)
    for spot in (pick, place):
        under |= (np.linalg.norm(centres[:, :2] - spot[:2], axis=1) < CUBE / 2) & (centres[:, 2] < spot[2])
    span = samples.segment("lift").t_start, samples.segment("open").t_start
    loaded = (samples.times >= span[0]) & (samples.times <= span[1])
    lifting = samples.times <= samples.segment("lift").t_end
    after = samples.times > samples.segment("open").t_end
    # Every CHECK_STRIDE-th sample, each shape's slack grown by half of how far its link moves to
    # the next checked sample (|Δorigin| + lever·‖ΔR‖): the samples between are covered.
    rows_checked = np.arange(0, len(samples.times), CHECK_STRIDE)
    frames = link_frames(samples.positions[rows_checked], planner.open_width)
    loaded, lifting, after = loaded[rows_checked], lifting[rows_checked], after[rows_checked]
    shifts = np.linalg.norm(np.diff(frames[:, :, :3, 3], axis=0), axis=-1)
    turns = np.linalg.norm(np.diff(frames[:, :, :3, :3], axis=0), axis=(-2, -1))
    worst = CAPPED
    cubes = [(centres[k], rotations[k], bool(under[k])) for k in range(len(centres)) if keep[k]]
    cubes.append((place, quaternion_to_matrix(np.asarray(request.place.orientation)), True))  # after release
    for index, (centre, rotation, support) in enumerate(cubes):
        placed = index == len(cubes) - 1
        below = centre[2] + CUBE / 2 <= pick[2] - CUBE / 2 + 1e-3  # lifted straight up, it moves away
        required = SUPPORT_REQUIRED if support else planner.keep_clear
        for link, points, radius, slack, held in _shapes(planner.grasp_lift, surface_step):
            if held and support:
                continue
            lever = float(np.linalg.norm(points, axis=1).max())
            motion = np.zeros(len(rows_checked))
            motion[:-1] = 0.5 * (shifts[:, link] + lever * turns[:, link])
            motion[1:] = np.maximum(motion[1:], motion[:-1])
            if held:
                rows = loaded & ~(lifting & below)
            else:
                rows = after if placed else np.ones(len(rows_checked), dtype=bool)
            origin = frames[:, link, :3, 3]
            lower = np.linalg.norm(origin - centre, axis=1) - lever - radius - CUBE * math.sqrt(3) / 2
            rows = rows & (lower - required - slack - motion < CAPPED)
            if not rows.any():
                continue
            frame = frames[rows, link]
            world = np.swapaxes(frame[:, :3, :3] @ points.T, 1, 2) + frame[:, None, :3, 3]
            distance = (
                _box_distance(world.reshape(-1, 3), centre, rotation).reshape(len(frame), -1).min(axis=1)
            )
            margins = distance - radius - slack - motion[rows] - required
            worst = min(worst, float(margins.min()))
    return worst


def settled_clearance(request: MotionRequest, planner: PandaPickAndPlace) -> float:
    """The independent margin of ``planner``'s plan for ``request`` (which it must plan), at the
    planner's sample rate first and, if that understates it below zero, at 1 kHz on a 1 mm grid."""
    margin = independent_clearance(planner.plan_samples(request), request, planner)
    if margin >= 0.0:
        return margin
    fine = PandaPickAndPlace(
        table_z=planner.table_z,
        cube_size=planner.cube_size,
        clearance=planner.clearance,
        keep_clear=planner.keep_clear,
        support_clearance=planner.support_clearance,
        sample_rate_hz=1000.0,
        open_width=planner.open_width,
    )
    return independent_clearance(fine.plan_samples(request), request, fine, surface_step=0.001)


def crowded_request(rng: np.random.Generator, start: np.ndarray = READY) -> MotionRequest:
    """A pick from the top of a 1-4 cube stack to the top of a 0-3 cube stack (or the table), each
    with 1-3 neighbouring stacks (1-4 cubes) 5-8 cm away, every cube at its own yaw."""

    def stack(height: int, xy: np.ndarray) -> list[tuple[np.ndarray, float]]:
        return [
            (np.array([*xy, TABLE_Z + CUBE * (level + 0.5)]), rng.uniform(-math.pi, math.pi))
            for level in range(height)
        ]

    while True:
        pick_xy = np.array([rng.uniform(0.35, 0.65), rng.uniform(-0.15, 0.15)])
        place_xy = np.array([rng.uniform(0.35, 0.65), rng.uniform(-0.15, 0.15)])
        if np.linalg.norm(pick_xy - place_xy) > 0.16:
            break
    cubes = stack(int(rng.integers(1, 5)), pick_xy)
    picked = cubes[-1]
    below_place = stack(int(rng.integers(0, 4)), place_xy)
    cubes += below_place
    sites = [pick_xy, place_xy]
    placed_at = [pick_xy, place_xy]
    for site in sites:
        for _ in range(int(rng.integers(1, 4))):
            for _attempt in range(20):
                angle, distance = rng.uniform(0, 2 * math.pi), rng.uniform(0.05, 0.08)
                xy = site + distance * np.array([math.cos(angle), math.sin(angle)])
                if all(np.linalg.norm(xy - other) >= 0.05 for other in placed_at):
                    placed_at.append(xy)
                    cubes += stack(int(rng.integers(1, 5)), xy)
                    break
    place_z = TABLE_Z + CUBE * (len(below_place) + 0.5)
    return MotionRequest(
        pick={"position": tuple(picked[0]), "orientation": yaw_quaternion(picked[1])},
        place={
            "position": (*place_xy, place_z),
            "orientation": yaw_quaternion(rng.uniform(-math.pi, math.pi)),
        },
        joint_positions=start.tolist(),
        gripper_width=0.08,
        obstacles=[tuple(c) for c, _ in cubes],
        obstacle_orientations=[yaw_quaternion(yaw) for _, yaw in cubes],
        obstacle_ids=[f"c{k}" for k in range(len(cubes))],
    )
