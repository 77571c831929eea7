"""A physics robot cell in SAPIEN: entry point ``sapien`` of ``pickgraph.sim``.

Cubes are rigid boxes of ``CUBE_EDGE_M`` on a table; the Franka Panda is built from the geometry of
``pickgraph.plugins.motion.kinematics`` (Franka's modified DH table, the datasheet joint limits), so
the simulated arm and the planner agree to rounding. Trajectories are tracked at 240 Hz by joint
drives with the planned velocities fed forward; the gripper's fingers are prismatic joints driven
towards the commanded width, a grasp beyond it (they keep squeezing). Cubes move only by contact:
a cube is carried when the fingers close on it and friction holds it.

Physics only, no renderer (SAPIEN needs a Vulkan device to draw): pictures of this cell come from
``pickgraph.plugins.sim.camera``. Only the finger pads have collision shapes: the motion plugin plans
the fingertips' path and nothing else (no arm or palm clearance), and a Franka hand, 20 cm across,
would sweep neighbouring stacks of the generated tasks, 5 cm apart. Measured working values
(friction, masses, drive gains) are those of ../shared/notes/sapien.md.
"""

from __future__ import annotations

import math
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pickgraph.plugins.motion.kinematics import (
    DH_A,
    DH_ALPHA,
    DH_D,
    FLANGE_D,
    HAND_TCP_D,
    HAND_YAW,
    Q_MAX,
    Q_MIN,
)
from pickgraph.plugins.sim.kinematic import READY_Q
from pickgraph.proto.messages import EntityMsg, SceneGraph
from pickgraph.proto.motion import ExecutionReport, JointTrajectory
from pickgraph.proto.world import CUBE_EDGE_M, TABLE_Z_M

TIMESTEP_S = 1 / 240
FINGER_JOINT_Z = 0.0584
"""Where the finger joints sit along the hand's z axis (Franka's hand)."""
FINGER_TRAVEL = 0.04
CUBE_MASS_KG = 0.008
CUBE_DENSITY = CUBE_MASS_KG / CUBE_EDGE_M**3
CUBE_FRICTION = 1.0
FINGER_FRICTION = 2.0
ARM_DRIVE = (1e4, 1e3, 1e3)  # stiffness, damping, force limit
FINGER_DRIVE = (1e3, 1e2, 100.0)
SQUEEZE_M = 0.01
"""A grasp drives each finger this far past the cube's faces, so that it keeps pressing."""
SETTLE_STEPS = 60
CARRIED_M = 0.5 * CUBE_EDGE_M
"""A cube that ends this far from where it started was carried."""


def _inertial(mass: float = 1.0) -> str:
    return (
        f'<inertial><mass value="{mass}"/>'
        '<inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>'
    )


def panda_urdf() -> str:
    """The Panda as URDF: joint i's origin is RotX(alpha) TransX(a) TransZ(d) of the modified DH row."""
    links = [f'<link name="panda_link{i}">{_inertial()}</link>' for i in range(8)]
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
    links.append(f'<link name="panda_hand">{_inertial(0.7)}</link>')
    joints.append(
        '<joint name="panda_hand_joint" type="fixed"><parent link="panda_link7"/><child link="panda_hand"/>'
        f'<origin xyz="0 0 {FLANGE_D}" rpy="0 0 {HAND_YAW}"/></joint>'
    )
    pad_z = HAND_TCP_D - FINGER_JOINT_Z  # pads centred on the tool centre point
    for k, side in (("left", 1.0), ("right", -1.0)):
        pad = (
            f'<collision><origin xyz="0 {side * 0.004} {pad_z}"/>'
            '<geometry><box size="0.02 0.008 0.02"/></geometry></collision>'
        )
        links.append(f'<link name="panda_finger_{k}">{_inertial(0.05)}{pad}</link>')
        joints.append(
            f'<joint name="panda_finger_joint_{k}" type="prismatic"><parent link="panda_hand"/>'
            f'<child link="panda_finger_{k}"/><origin xyz="0 0 {FINGER_JOINT_Z}"/>'
            f'<axis xyz="0 {side} 0"/><limit lower="0" upper="{FINGER_TRAVEL}" effort="100" velocity="0.2"/>'
            "</joint>"
        )
    return f'<robot name="panda">{"".join(links)}{"".join(joints)}</robot>'


@dataclass
class SapienCell:
    """Entry point ``sapien`` of ``pickgraph.sim``; options: ``table_z``, ``start_q``."""

    table_z: float = TABLE_Z_M
    start_q: tuple[float, ...] = READY_Q
    _scene: Any = None
    _robot: Any = None
    _cubes: dict[str, tuple[int, Any]] = field(default_factory=dict)
    _goals: list[EntityMsg] = field(default_factory=list)

    def reset(self, task: SceneGraph) -> None:
        with warnings.catch_warnings():  # "no system libvulkan": physics needs none
            warnings.simplefilter("ignore")
            import sapien

        scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
        scene.set_timestep(TIMESTEP_S)
        table = scene.create_actor_builder()
        table.add_box_collision(half_size=[1.0, 1.0, 0.05])
        table.build_static(name="table").set_pose(sapien.Pose([0.5, 0.0, self.table_z - 0.05]))
        material = scene.create_physical_material(CUBE_FRICTION, CUBE_FRICTION, 0.0)
        self._cubes = {}
        for e in task.entities:
            if e.kind != "object":
                continue
            builder = scene.create_actor_builder()
            builder.add_box_collision(
                half_size=[CUBE_EDGE_M / 2] * 3, material=material, density=CUBE_DENSITY
            )
            actor = builder.build(name=e.id)
            actor.set_pose(sapien.Pose(list(e.position), list(e.orientation)))
            self._cubes[e.id] = (e.type, actor)
        self._goals = [e for e in task.entities if e.kind == "goal"]
        self._robot = self._load_robot(scene)
        self._scene = scene
        for _ in range(SETTLE_STEPS):
            scene.step()

    def _load_robot(self, scene: Any) -> Any:
        loader = scene.create_urdf_loader()
        loader.fix_root_link = True
        for side in ("left", "right"):
            loader.set_link_material(f"panda_finger_{side}", FINGER_FRICTION, FINGER_FRICTION, 0.0)
        with tempfile.TemporaryDirectory() as scratch:
            path = Path(scratch) / "panda.urdf"
            path.write_text(panda_urdf())
            robot = loader.load(str(path))
        for link in robot.links:
            link.disable_gravity = True  # the drives hold the arm; gravity would make it sag
        start = [*self.start_q, FINGER_TRAVEL, FINGER_TRAVEL]
        robot.set_qpos(np.array(start))
        for joint, target in zip(robot.active_joints, start, strict=True):
            gains = FINGER_DRIVE if "finger" in joint.name else ARM_DRIVE
            joint.set_drive_properties(*gains)
            joint.set_drive_target(target)
        return robot

    def goal_configuration(self) -> SceneGraph:
        return SceneGraph(entities=self._goals)

    def observe(self) -> SceneGraph:
        entities = []
        for cube_id, (cube_type, actor) in self._cubes.items():
            pose = actor.pose
            entities.append(
                EntityMsg(
                    id=cube_id,
                    kind="object",
                    type=cube_type,
                    position=tuple(float(v) for v in pose.p),  # type: ignore[arg-type]
                    orientation=tuple(float(v) for v in pose.q),  # type: ignore[arg-type]
                )
            )
        return SceneGraph(entities=entities)

    @property
    def joint_positions(self) -> list[float]:
        return [float(q) for q in self._robot.get_qpos()[:7]]

    def execute(self, trajectory: JointTrajectory) -> ExecutionReport:
        arm, fingers = self._robot.active_joints[:7], self._robot.active_joints[7:]
        start = {cube_id: np.array(actor.pose.p) for cube_id, (_, actor) in self._cubes.items()}
        steps = math.ceil(trajectory.duration / TIMESTEP_S) + SETTLE_STEPS
        # Every step's targets at once: the plan sampled at the physics rate, held at its end.
        t = np.minimum(np.arange(steps) * TIMESTEP_S, trajectory.duration)
        times = np.asarray(trajectory.times)
        positions, velocities = np.asarray(trajectory.positions), np.asarray(trajectory.velocities)
        q = np.stack([np.interp(t, times, positions[:, k]) for k in range(len(arm))], axis=1)
        qd = np.stack([np.interp(t, times, velocities[:, k]) for k in range(len(arm))], axis=1)
        commands = sorted(trajectory.gripper, key=lambda c: c.t)
        fingers_at = [command.width / 2 - (SQUEEZE_M if command.force else 0.0) for command in commands]
        due = np.searchsorted([c.t for c in commands], t, side="right") - 1  # latest command, or -1
        for step in range(steps):
            for k, joint in enumerate(arm):
                joint.set_drive_target(float(q[step, k]))
                joint.set_drive_velocity_target(float(qd[step, k]))
            if due[step] >= 0:
                for joint in fingers:
                    joint.set_drive_target(fingers_at[due[step]])
            self._scene.step()
        moved = {
            cube_id: np.array(actor.pose.p)
            for cube_id, (_, actor) in self._cubes.items()
            if np.linalg.norm(np.array(actor.pose.p) - start[cube_id]) > CARRIED_M
        }
        if not moved:
            return ExecutionReport(duration_s=trajectory.duration, message="no cube was carried")
        carried = max(moved, key=lambda c: float(np.linalg.norm(moved[c] - start[c])))
        message = (
            "" if len(moved) == 1 else f"other cubes moved too: {', '.join(sorted(set(moved) - {carried}))}"
        )
        return ExecutionReport(
            carried=carried,
            released_at=tuple(float(v) for v in moved[carried]),  # type: ignore[arg-type]
            duration_s=trajectory.duration,
            message=message,
        )

    def close(self) -> None:
        self._scene = self._robot = None
        self._cubes = {}
