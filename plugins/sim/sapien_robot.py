"""The robot of the SAPIEN cell: loaded (``load_robot``) and driven (``Rig``, ``FingerRamp``).

The Franka Panda is built from ``pickgraph.plugins.motion.kinematics`` (Franka's modified DH table,
the datasheet joint limits, and Franka's published collision model: a capsule or two per link, one
across the hand, four boxes per finger: ``panda_urdf``), so the simulated arm and the planner's
clearance check share one model. Every link, the hand and the fingers collide with the cubes and
the table (not with each other). The fingers are prismatic joints driven towards the commanded
width at the Franka Hand's speed (``gripper.FRANKA_HAND``), a grasp beyond it (they keep
squeezing).

Other robots (a shipped ``plugins.motion.urdf`` description such as ``xarm6``): the description's
URDF is loaded with SAPIEN's URDF loader (meshes as their convex hulls, mimic joints as SAPIEN
builds them), its arm joints driven as the Panda's and each gripper joint to the angle of the
commanded width (a grasp to the width less twice ``URDF_SQUEEZE_M``), the TCP taken from the
description; the arm parks in the description's ``park`` pose for fixed cameras' pictures.
"""

from __future__ import annotations

import math
import re
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pickgraph.plugins.motion.gripper import FRANKA_HAND
from pickgraph.plugins.motion.kinematics import (
    CAPSULES,
    DH_A,
    DH_ALPHA,
    DH_D,
    FINGER_BOXES,
    FINGER_JOINT_Z,
    FINGER_TRAVEL,
    FLANGE_D,
    HAND_TCP_D,
    HAND_YAW,
    Q_MAX,
    Q_MIN,
    solve_ik,
)
from pickgraph.plugins.sim.kinematic import READY_Q
from pickgraph.proto.cell import HAND_LINK

TIMESTEP_S = 1 / 240
FINGER_FRICTION = 2.0
ARM_DRIVE = (1e4, 1e3, 1e3)  # stiffness, damping, force limit
FINGER_DRIVE = (1e3, 1e2, 100.0)
SQUEEZE_M = 0.01
"""A grasp drives each finger this far past the cube's faces, so that it keeps pressing."""
URDF_GRIPPER_DRIVE = (200.0, 10.0, 2.0)
"""Stiffness (N·m/rad), damping and torque limit (N·m) of a URDF gripper's revolute joints."""
URDF_SQUEEZE_M = 0.002
"""A URDF gripper's grasp drives each finger this far past the cube's faces: its linkage swings the
pads down as it closes, so driven as far as the Panda's (``SQUEEZE_M``) they push the cube out."""
ROBOT_COLLISION_ID = 1
"""Robot shapes share this id and an ignore bit: the links do not collide with each other (Franka's
capsules of neighbouring links overlap), but they do with the cubes and the table."""

PARK_Q = (2.6, -0.5, 0.0, -2.5, 0.0, 1.571, 0.785)
"""The arm turned away behind its base, out of the fixed cameras' view: rendered pictures of a fixed
camera are taken with the arm there, as a cell moves it out of the way before a picture (the move
itself is not simulated), so that the arm hides no cube from them (docs/results.md, "#24
motion")."""


def _inertial(mass: float = 1.0) -> str:
    return (
        f'<inertial><mass value="{mass}"/>'
        '<inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>'
    )


_CAPSULE_RPY = {"x": f"0 {math.pi / 2} 0", "y": f"{-math.pi / 2} 0 0", "z": "0 0 0"}
"""URDF capsules lie along z: these turn z onto the link axis a capsule lies along."""


def _collisions(link: str) -> str:
    shapes = []
    for capsule in CAPSULES:
        if capsule.link == link:
            shapes.append(
                f'<collision><origin xyz="{" ".join(map(str, capsule.centre))}" '
                f'rpy="{_CAPSULE_RPY[capsule.axis]}"/><geometry><capsule radius="{capsule.radius}" '
                f'length="{capsule.length}"/></geometry></collision>'
            )
    for box in FINGER_BOXES:
        if box.link == link:
            size = " ".join(str(2 * h) for h in box.half_size)
            shapes.append(
                f'<collision><origin xyz="{" ".join(map(str, box.centre))}" rpy="{box.roll} 0 0"/>'
                f'<geometry><box size="{size}"/></geometry></collision>'
            )
    return "".join(shapes)


def panda_urdf() -> str:
    """The Panda as URDF: joint i's origin is RotX(alpha) TransX(a) TransZ(d) of the modified DH row,
    and every link carries its shapes of ``kinematics``' collision model."""
    links = [
        f'<link name="panda_link{i}">{_inertial()}{_collisions(f"panda_link{i}")}</link>' for i in range(8)
    ]
    joints = []
    for i in range(7):
        a, d, alpha = DH_A[i], DH_D[i], DH_ALPHA[i]
        xyz = f"{a} {-math.sin(alpha) * d} {math.cos(alpha) * d}"
        joints.append(
            f'<joint name="panda_joint{i + 1}" type="revolute">'
            f'<parent link="panda_link{i}"/><child link="panda_link{i + 1}"/>'
            f'<origin xyz="{xyz}" rpy="{alpha} 0 0"/><axis xyz="0 0 1"/>'
            f'<limit lower="{Q_MIN[i]}" upper="{Q_MAX[i]}" effort="87" velocity="2.6"/></joint>'
        )
    links.append(f'<link name="panda_hand">{_inertial(0.7)}{_collisions("panda_hand")}</link>')
    joints.append(
        '<joint name="panda_hand_joint" type="fixed"><parent link="panda_link7"/><child link="panda_hand"/>'
        f'<origin xyz="0 0 {FLANGE_D}" rpy="0 0 {HAND_YAW}"/></joint>'
    )
    for side, sign in (("left", 1.0), ("right", -1.0)):
        name = f"panda_finger_{side}"
        links.append(f'<link name="{name}">{_inertial(0.05)}{_collisions(name)}</link>')
        joints.append(
            f'<joint name="panda_finger_joint_{side}" type="prismatic"><parent link="panda_hand"/>'
            f'<child link="{name}"/><origin xyz="0 0 {FINGER_JOINT_Z}"/>'
            f'<axis xyz="0 {sign} 0"/><limit lower="0" upper="{FINGER_TRAVEL}" effort="100" velocity="0.2"/>'
            "</joint>"
        )
    return f'<robot name="panda">{"".join(links)}{"".join(joints)}</robot>'


def _simulated_urdf(text: str, package_dir: str, visuals: bool) -> str:
    """A URDF as SAPIEN's loader takes it: ``package://`` paths made absolute (under
    ``package_dir``), without ``transmission`` elements (controller data, which it parses and can
    choke on: xArm's gripper gives a mechanical reduction of "reduction"), and without ``visual``
    elements unless ``visuals`` (a scene without a renderer cannot hold them)."""
    text = re.sub(r"<transmission\b.*?</transmission>", "", text, flags=re.DOTALL)
    if not visuals:
        text = re.sub(r"<visual\b.*?</visual>", "", text, flags=re.DOTALL)
    return text.replace("package://", str(Path(package_dir)) + "/")


@dataclass
class Rig:
    """The loaded robot as ``execute`` drives it: its arm joints in the planner's order, and for a
    width the target of each gripper joint; ``tcp_link`` and ``tcp_offset`` place the TCP;
    ``finger_speed`` how fast the gripper joints' targets move (their units a second; None: at
    once); ``reach`` the arm's joint positions for a TCP pose (from a seed; ``MotionError`` where
    there are none); ``park`` the arm's pose out of the fixed cameras' view. The cell description's
    hand (``HAND_LINK``, where wrist cameras are mounted) is the frame ``HAND_TCP_D`` up the TCP's z
    axis, as on the Panda, whatever the robot."""

    arm: list[Any]
    gripper: list[Any]
    targets: Any  # (width m, squeeze: bool) -> one target per gripper joint
    tcp_link: str
    tcp_offset: np.ndarray
    reach: Any  # (tcp 4x4, seed) -> joint positions
    park: Sequence[float]
    finger_speed: float | None = None

    @property
    def hand_in_link(self) -> np.ndarray:
        """The hand's frame in ``tcp_link``'s."""
        hand = np.eye(4)
        hand[:3, 3] = self.tcp_offset - np.array([0.0, 0.0, HAND_TCP_D])
        return hand

    def open_targets(self) -> list[float]:
        return list(self.targets(1.0, False))


@dataclass
class FingerRamp:
    """The gripper joints' drive targets moving towards the commanded ones at ``speed`` (None: set
    at once), each command's ramp starting from where the joints are (a real gripper moves its
    fingers from where they stand, at its speed), the ramp's rate fed forward as their velocity."""

    joints: list[Any]
    speed: float | None
    wanted: list[float] | None = None
    target: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def step(self, wanted: list[float], where: Any) -> None:
        """Drive towards ``wanted`` for one physics step; ``where()`` reads the joints' positions."""
        if self.speed is None:
            for joint, target in zip(self.joints, wanted, strict=True):
                joint.set_drive_target(target)
            return
        if wanted != self.wanted:
            self.wanted, self.target = wanted, where()
        reach = self.speed * TIMESTEP_S
        change = np.clip(np.asarray(wanted) - self.target, -reach, reach)
        self.target = self.target + change
        for joint, target, rate in zip(self.joints, self.target, change / TIMESTEP_S, strict=True):
            joint.set_drive_target(float(target))
            joint.set_drive_velocity_target(float(rate))


def load_robot(scene: Any, robot: str, start_q: Sequence[float], visuals: bool) -> tuple[Any, Rig]:
    """The robot ``robot`` (``panda``, or a ``plugins.motion.urdf`` description's name) at
    ``start_q`` (a URDF robot at its description's ready pose where ``start_q`` is the Panda's),
    with visuals if ``visuals``, its links without gravity (the drives hold it) and colliding with
    the cubes and the table but not with each other; and the ``Rig`` that drives it."""
    loader = scene.create_urdf_loader()
    loader.fix_root_link = True
    loader.collision_is_visual = visuals
    if robot == "panda":
        for side in ("left", "right"):
            loader.set_link_material(f"panda_finger_{side}", FINGER_FRICTION, FINGER_FRICTION, 0.0)
        with tempfile.TemporaryDirectory() as scratch:
            path = Path(scratch) / "panda.urdf"
            path.write_text(panda_urdf())
            articulation = loader.load(str(path))
        joints = articulation.active_joints
        rig = Rig(
            joints[:7],
            joints[7:],
            lambda width, squeeze: [min(FINGER_TRAVEL, width / 2) - (SQUEEZE_M if squeeze else 0.0)] * 2,
            HAND_LINK,
            np.array([0.0, 0.0, HAND_TCP_D]),
            solve_ik,
            PARK_Q,
            FRANKA_HAND.width_speed / 2,  # each finger moves half the gap's change
        )
        gripper_gains = FINGER_DRIVE
    else:
        articulation, rig, start_q = _urdf_robot(loader, robot, start_q, visuals)
        gripper_gains = URDF_GRIPPER_DRIVE
    for link in articulation.links:
        link.disable_gravity = True  # the drives hold the arm; gravity would make it sag
        for shape in link.get_collision_shapes():
            groups = shape.get_collision_groups()
            shape.set_collision_groups([groups[0], groups[1], groups[2] | 1, ROBOT_COLLISION_ID])
    qpos = np.zeros(articulation.dof)
    index = {joint.name: k for k, joint in enumerate(articulation.active_joints)}
    for joint, target in (
        *zip(rig.arm, start_q, strict=True),
        *zip(rig.gripper, rig.open_targets(), strict=True),
    ):
        qpos[index[joint.name]] = target
    articulation.set_qpos(qpos)
    for joint, target in zip(articulation.active_joints, qpos, strict=True):
        joint.set_drive_properties(*(gripper_gains if joint in rig.gripper else ARM_DRIVE))
        joint.set_drive_target(target)
    return articulation, rig


def _urdf_robot(
    loader: Any, robot: str, start_q: Sequence[float], visuals: bool
) -> tuple[Any, Rig, Sequence[float]]:
    """A ``plugins.motion.urdf`` description's robot (``robot``), its ``Rig`` and its start pose."""
    from pickgraph.plugins.motion.arm import solve_ik as solve_arm_ik
    from pickgraph.plugins.motion.urdf import ROBOTS, load_arm

    if robot not in ROBOTS:
        raise ValueError(f"unknown robot {robot!r}; known: panda, {', '.join(sorted(ROBOTS))}")
    description, arm = ROBOTS[robot], load_arm(robot)
    for finger in description.gripper.fingers:
        loader.set_link_material(finger, FINGER_FRICTION, FINGER_FRICTION, 0.0)
    with tempfile.TemporaryDirectory() as scratch:
        path = Path(scratch) / f"{robot}.urdf"
        text = description.urdf_path().read_text()
        path.write_text(_simulated_urdf(text, description.package_dirs()[0], visuals))
        builders, _, _ = loader.parse(str(path))
        # Each gripper joint gets its own drive to its mimic's angle: SAPIEN's tendons for
        # mimic joints, stiff on the gripper's light links, shake the whole arm.
        articulation = builders[0].build(build_mimic_joints=False)
    start_q = description.ready if tuple(start_q) == tuple(READY_Q) else start_q
    by_name = {joint.name: joint for joint in articulation.active_joints}
    names = [name for name, _ in description.gripper.joints]

    def targets(width: float, squeeze: bool) -> list[float]:
        wanted = min(width, arm.gripper_max_width) - (2 * URDF_SQUEEZE_M if squeeze else 0.0)
        return [position for _, position in arm.gripper_positions(wanted)]

    rig = Rig(
        [by_name[name] for name in description.arm_joints],
        [by_name[name] for name in names],
        targets,
        description.gripper.tcp_link,
        np.asarray(description.gripper.tcp_xyz, dtype=float),
        lambda tcp, seed: solve_arm_ik(arm, tcp, seed),
        description.park,
    )
    for joint in articulation.active_joints:
        # The URDF's joint friction and damping are a real arm's, which its controller
        # overcomes; here they only make the drives lag (1-3 cm at the wrist).
        joint.set_friction(0.0)
    return articulation, rig, start_q
