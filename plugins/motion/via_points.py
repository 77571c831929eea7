"""The primitive's joint paths through its via points, ready for TOPP-RA timing: the rounded
motions (the TCP leaves the straight lines ``blend`` before each corner, ``primitive.round_corner``)
or a path per segment (the arm stops at every via point)."""

from __future__ import annotations

import numpy as np

from pickgraph.plugins.motion.arm import Arm
from pickgraph.plugins.motion.kinematics import FloatArray
from pickgraph.plugins.motion.primitive import joint_line, round_corner
from pickgraph.plugins.motion.timing import JointPath
from pickgraph.proto.motion import SpeedScales

APPROACH_STEP = 0.05  # rad between waypoints of the joint-space approach


def joint_paths(
    arm: Arm,
    blend: float,
    q_start: FloatArray,
    descend: FloatArray,
    transfer: FloatArray,
    descend_place: FloatArray,
    speed: SpeedScales,
    base: FloatArray,
    rounded: bool,
) -> list[list[JointPath | None]]:
    """The joint paths of the motions to the grasp, to the release and away (three lists, each
    of the paths played one after another, each from rest to rest; None: no motion), with their
    segments marked. ``rounded``: one path to the grasp and one to the release, through the
    via points with the corners rounded; else a path per segment. Unused with ``double_s``."""

    def tcp_of(q: FloatArray) -> FloatArray:
        return (base @ arm.forward_kinematics(q))[:, :3, 3]

    def single(name: str, waypoints: FloatArray, scale: float) -> JointPath | None:
        return JointPath.through(waypoints, [(name, len(waypoints) - 1, scale)])

    approach = joint_line(q_start, descend[0], APPROACH_STEP)
    if not rounded:
        return [
            [single("pre_grasp", approach, speed.pre_grasp), single("descend", descend, speed.descend)],
            [
                single("lift", descend[::-1], speed.lift),
                single("transfer", transfer, speed.transfer),
                single("descend_place", descend_place, speed.descend_place),
            ],
            [single("retreat", descend_place[::-1], speed.retreat)],
        ]
    path, _, joined = round_corner(approach, descend, blend, tcp_of)
    to_grasp = JointPath.through(
        path, [("pre_grasp", joined, speed.pre_grasp), ("descend", len(path) - 1, speed.descend)]
    )
    # The rounded corners are the lift's and the descent's: the transfer stays at its height,
    # and keeps a fifth of its length straight between them.
    level_line = tcp_of(transfer)
    reach = min(blend, 0.4 * float(np.linalg.norm(np.diff(level_line, axis=0), axis=1).sum()))
    up, _, level = round_corner(descend[::-1], transfer, reach, tcp_of)
    path, down, _ = round_corner(up, descend_place, reach, tcp_of)
    carry = JointPath.through(
        path,
        [
            ("lift", level, speed.lift),
            ("transfer", down, speed.transfer),
            ("descend_place", len(path) - 1, speed.descend_place),
        ],
    )
    return [[to_grasp], [carry], [single("retreat", descend_place[::-1], speed.retreat)]]
