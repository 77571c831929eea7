"""The joint paths of the primitive's straight lines: the descents onto the cube to pick (per IK
seed and wrist angle) and the transfers with the descents onto the goal (per release wrist angle).

A cube looks the same every 90° about z and the TCP sits on the last joint's axis (the Panda's
7th), so a quarter turn of it gives another exact IK solution of the same line.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from pickgraph.plugins.motion.arm import PANDA, Arm, solve_ik
from pickgraph.plugins.motion.kinematics import FloatArray, MotionError
from pickgraph.plugins.motion.primitive import line_waypoints, top_down_poses, track_line, yaw_of

QUARTER_TURN = math.pi / 2
DIP = 0.01  # m the joint-space approach may sink below the lower of its ends


def wrist_shifts(
    path: FloatArray, ramp: FloatArray, quarter_turns: range, arm: Arm = PANDA
) -> list[FloatArray]:
    """``path`` with the last joint (the Panda's 7) turned by ``k · ramp · pi/2``, for every ``k``
    that keeps it within its limits, the one farthest from them first (``ramp`` is 1 for a constant
    turn, 0 -> 1 to blend one in along a line).

    Only the last joint differs between the candidates, so its margin ranks them; the other joints
    must be within their limits already.
    """
    low, high = arm.q_min, arm.q_max
    arm_margin = np.minimum(path[:, :-1] - low[:-1], high[:-1] - path[:, :-1]).min(axis=0)
    if np.any(arm_margin < 0.0):
        joint = int(np.argmin(arm_margin)) + 1
        raise MotionError("joint_limits", f"the straight line needs joint {joint} beyond its limits")
    ranked = []
    for k in quarter_turns:
        wrist = path[:, -1] + k * QUARTER_TURN * ramp
        margin = float(np.minimum(wrist - low[-1], high[-1] - wrist).min())
        if margin >= 0.0:
            ranked.append((margin, np.column_stack([path[:, :-1], wrist])))
    if not ranked:
        raise MotionError("joint_limits", f"no wrist angle keeps joint {len(low)} within its limits")
    return [candidate for _, candidate in sorted(ranked, key=lambda pair: -pair[0])]


def nearest_symmetric_yaw(cube: float, reference: float) -> float:
    """The yaw ``cube + k·pi/2`` closest to ``reference``."""
    return cube + round((reference - cube) / QUARTER_TURN) * QUARTER_TURN


def descent_paths(
    arm: Arm,
    q_start: FloatArray,
    above_pick: FloatArray,
    grasp: FloatArray,
    pick_yaw: float,
    safe_z: float,
    base: FloatArray,
    to_base: FloatArray,
) -> list[FloatArray]:
    """Joint paths of the descent onto the cube, best first; the first row is where ``pre_grasp`` goes.

    The candidates are ``descent_options``'; the joint-space move to each must not dip: it
    stays above the lower of its two ends, less ``DIP``.
    """
    start_tcp = base @ arm.forward_kinematics(q_start)
    lowest_allowed = min(start_tcp[2, 3], safe_z) - DIP
    fractions = np.linspace(0.0, 1.0, 50)[:, None]
    kept = []
    for shifts in descent_options(arm, q_start, above_pick, grasp, pick_yaw, base, to_base):
        for descend in shifts:
            approach = base @ arm.forward_kinematics(q_start + fractions * (descend[0] - q_start))
            if approach[:, 2, 3].min() >= lowest_allowed:
                kept.append(descend)
    if kept:
        return kept
    raise MotionError("collision", "every joint-space approach to the cube dips towards the scene")


def descent_options(
    arm: Arm,
    q_start: FloatArray,
    above_pick: FloatArray,
    grasp: FloatArray,
    pick_yaw: float,
    base: FloatArray,
    to_base: FloatArray,
) -> list[list[FloatArray]]:
    """The straight descents from ``above_pick`` onto the cube, per IK seed (the one with more
    joint margin, wrist excluded, first), each as its wrist angles within the limits (the
    farthest from them first). Raises the first seed's ``MotionError`` when no seed gives one.

    IK above the cube runs from the current configuration and from the ready pose turned towards
    the cube (damped least squares never pulls the redundant elbow back, so over many picks
    seeding only from the current configuration drifts towards the limits).
    """
    target_in_base = to_base @ np.append(above_pick, 1.0)
    ready = arm.ready.copy()
    ready[0] = math.atan2(target_in_base[1], target_in_base[0])
    candidates: list[tuple[float, list[FloatArray]]] = []
    first_error: MotionError | None = None
    for seed in (q_start, ready):
        yaw = nearest_symmetric_yaw(pick_yaw, yaw_of((base @ arm.forward_kinematics(seed))[:3, :3]))
        try:
            q_above = solve_ik(arm, to_base @ top_down_poses(above_pick[None], np.array([yaw]))[0], seed)
            descend = track_line(q_above, to_base @ line_waypoints(above_pick, grasp, yaw, yaw), arm)
            shifts = wrist_shifts(descend, np.ones(len(descend)), range(-3, 4), arm)
        except MotionError as error:
            first_error = first_error or error
            continue
        margins = np.minimum(descend - arm.q_min, arm.q_max - descend)[:, :-1]
        candidates.append((float(margins.min()), shifts))
    if not candidates:
        assert first_error is not None
        raise first_error
    return [shifts for _, shifts in sorted(candidates, key=lambda candidate: -candidate[0])]


def placing_paths(
    arm: Arm,
    descend: FloatArray,
    above_pick: FloatArray,
    above_place: FloatArray,
    release: FloatArray,
    place_yaw: float,
    base: FloatArray,
    to_base: FloatArray,
) -> Iterator[tuple[FloatArray, FloatArray]]:
    """Joint paths of the transfer and the descent onto the goal, from the top of ``descend``,
    one per release wrist angle within the limits, the one with most wrist margin first.

    Tracked for the goal yaw nearest the grasp's; the other quarter-turns are blended into the
    wrist along the transfer.
    """
    grasp_yaw = yaw_of((base @ arm.forward_kinematics(descend[0]))[:3, :3])
    release_yaw = nearest_symmetric_yaw(place_yaw, grasp_yaw)
    transfer = track_line(
        descend[0], to_base @ line_waypoints(above_pick, above_place, grasp_yaw, release_yaw), arm
    )
    descend_place = track_line(
        transfer[-1], to_base @ line_waypoints(above_place, release, release_yaw, release_yaw), arm
    )
    ramp = np.concatenate([np.linspace(0.0, 1.0, len(transfer)), np.ones(len(descend_place))])
    for placing in wrist_shifts(np.concatenate([transfer, descend_place]), ramp, range(-2, 3), arm):
        yield placing[: len(transfer)], placing[len(transfer) :]
