"""A physics robot cell in SAPIEN: entry point ``sapien`` of ``pickgraph.sim``.

Cubes are rigid boxes of the cell's cube edge on a table; the Franka Panda is built from
``pickgraph.plugins.motion.kinematics`` (Franka's modified DH table, the datasheet joint limits, and
Franka's published collision model: a capsule or two per link, one across the hand, four boxes
per finger), so the simulated arm and the planner's clearance check share one model. Every link,
the hand and the fingers collide with the cubes and the table (not with each other), so a motion
that touches a cube other than the one it picks moves it, as it would in the world; the report of
``execute`` names every such cube (``knocked``). Trajectories are tracked at 240 Hz by joint drives
with the planned velocities fed forward; the fingers are prismatic joints driven towards the
commanded width at the Franka Hand's speed (``gripper.FRANKA_HAND``), a grasp beyond it (they keep
squeezing), and a cube moves only by contact.

Pictures (``picture``): with ``render=True`` SAPIEN's renderer draws the fixed and wrist cameras of
the cell description (colour, and depth from the camera-frame position); the goal markers are
hidden from every picture of the current scene (a semi-transparent marker still writes depth). A
wrist camera's picture from another link pose (``link_pose``, looking again) is taken with the arm
put in that pose (inverse kinematics, no physics step, so no cube moves) and put back after: the
arm and the hand show in it as they would; a fixed camera's, with the arm parked out of its view
(``PARK_Q``). On
a machine without a Vulkan device (SAPIEN's software renderer needs Mesa >= 24.3) the cell falls
back to the ray caster of ``pickgraph.plugins.sim.camera``, logs it and says so in ``renderer``.
The first picture of a process costs 10-20 s (SAPIEN computes a lookup table once per process);
later ones ~0.1-0.2 s at 640x480.

Other robots (``robot``, a shipped ``plugins.motion.urdf`` description such as ``xarm6``): the
cell loads the description's URDF with SAPIEN's URDF loader (meshes as their convex hulls, mimic
joints as SAPIEN builds them), drives its arm joints as the Panda's and each gripper joint to the
angle of the commanded width (a grasp to the width less twice ``URDF_SQUEEZE_M``), and takes the TCP
from the description; the cell description's wrist camera on the hand (``HAND_LINK``) is mounted
on the link that holds the TCP, ``HAND_TCP_D`` up the TCP's axis as on the Panda, and the arm parks
in the description's ``park`` pose for fixed cameras' pictures.

Faults, seeded by ``fault_seed``: ``knock()`` pushes the top cube of a stack off it; ``drop_next()``
makes the next ``execute`` open the fingers halfway through the move between grasp and release.
Measured working values (friction, masses, drive gains) are those of ../shared/notes/sapien.md.
"""

from __future__ import annotations

import logging
import math
import re
import tempfile
import warnings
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
from pickgraph.plugins.sim.camera import RayCastCamera
from pickgraph.plugins.sim.kinematic import READY_Q
from pickgraph.proto.cell import HAND_LINK, CameraSpec, CellDescription, matrix_pose, pose_matrix
from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.messages import EntityMsg, Pose, SceneGraph
from pickgraph.proto.motion import ExecutionReport, JointTrajectory

log = logging.getLogger(__name__)

TIMESTEP_S = 1 / 240
CUBE_MASS_KG = 0.008
CUBE_FRICTION = 1.0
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
SETTLE_STEPS = 60
MOVED_M = 0.003
"""A cube that ends farther than this from where it started was moved."""
ROBOT_COLLISION_ID = 1
"""Robot shapes share this id and an ignore bit: the links do not collide with each other (Franka's
capsules of neighbouring links overlap), but they do with the cubes and the table."""
KNOCK_SPEED_M_S = 0.8
CV_TO_SAPIEN_CAMERA = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
"""Columns: SAPIEN's camera axes (x forward, y left, z up) in OpenCV's (x right, y down, z forward)."""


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


def _linear(rgb: tuple[int, int, int]) -> list[float]:
    """sRGB 0..255 to linear 0..1 (the renderer's materials are linear)."""
    encoded = np.asarray(rgb, dtype=float) / 255.0
    linear = np.where(encoded <= 0.04045, encoded / 12.92, ((encoded + 0.055) / 1.055) ** 2.4)
    return [*linear.tolist(), 1.0]


def _srgb(linear: np.ndarray) -> np.ndarray:
    linear = np.clip(linear, 0.0, 1.0)
    encoded = np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * linear ** (1 / 2.4) - 0.055)
    return np.round(encoded * 255.0).astype(np.uint8)


@dataclass
class _Rig:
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
class _FingerRamp:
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


@dataclass
class _Cube:
    id: str
    type: int
    actor: Any


@dataclass
class SapienCell:
    """Entry point ``sapien`` of ``pickgraph.sim``; options: ``cell`` (a ``CellDescription``: cube
    edge, table, palette, cameras), ``table_z`` (overrides the cell's), ``start_q``, ``render``
    (pictures through SAPIEN's renderer, else ray-cast), ``fault_seed``."""

    cell: CellDescription = field(default_factory=CellDescription.default)
    table_z: float | None = None
    start_q: tuple[float, ...] = READY_Q
    render: bool = False
    fault_seed: int = 0
    robot: str = "panda"
    """``panda`` (built from ``kinematics``), or a ``plugins.motion.urdf`` description's name."""
    renderer: str = field(default="none", init=False)
    """What draws the pictures: ``sapien``, or ``raycast`` (no renderer asked for, or no Vulkan device)."""
    _scene: Any = None
    _robot: Any = None
    _cubes: list[_Cube] = field(default_factory=list)
    _goals: list[EntityMsg] = field(default_factory=list)
    _markers: list[Any] = field(default_factory=list)
    _cameras: dict[str, Any] = field(default_factory=dict)
    _drop_next: bool = False
    _rig: Any = None
    _rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.fault_seed)
        if self.table_z is None:
            self.table_z = self.cell.table_z_m

    @property
    def edge(self) -> float:
        return self.cell.cube_edge_m

    def reset(self, task: SceneGraph) -> None:
        with warnings.catch_warnings():  # "no system libvulkan": physics needs none
            warnings.simplefilter("ignore")
            import sapien

        scene = self._new_scene(sapien)
        scene.set_timestep(TIMESTEP_S)
        assert self.table_z is not None
        table = scene.create_actor_builder()
        (x0, x1), (y0, y1) = self.cell.table_x_m, self.cell.table_y_m  # the robot's base stands below it
        half = [0.5 * (x1 - x0), 0.5 * (y1 - y0), 0.05]
        centre = [
            0.5 * (x0 + x1),
            0.5 * (y0 + y1),
            self.table_z - 0.05,
        ]
        table.add_box_collision(half_size=half)
        if self.renderer == "sapien":
            table.add_box_visual(
                half_size=half, material=sapien.render.RenderMaterial(base_color=_linear(self.cell.table_rgb))
            )
        table.build_static(name="table").set_pose(sapien.Pose(centre))
        material = scene.create_physical_material(CUBE_FRICTION, CUBE_FRICTION, 0.0)
        density = CUBE_MASS_KG / self.edge**3
        self._cubes = []
        for e in task.entities:
            if e.kind != "object":
                continue
            builder = scene.create_actor_builder()
            builder.add_box_collision(half_size=[self.edge / 2] * 3, material=material, density=density)
            if self.renderer == "sapien":
                builder.add_box_visual(
                    half_size=[self.edge / 2] * 3, material=self._cube_material(sapien, e.type)
                )
            actor = builder.build(name=e.id)
            actor.set_pose(sapien.Pose(list(e.position), list(e.orientation)))
            self._cubes.append(_Cube(e.id, e.type, actor))
        self._goals = [e for e in task.entities if e.kind == "goal"]
        self._markers = []
        if self.renderer == "sapien":
            for goal in self._goals:  # drawn only in pictures of the goal configuration
                builder = scene.create_actor_builder()
                builder.add_box_visual(
                    half_size=[self.edge / 2] * 3, material=self._cube_material(sapien, goal.type)
                )
                marker = builder.build_kinematic(name=f"goal {goal.id}")
                marker.set_pose(sapien.Pose(list(goal.position), list(goal.orientation)))
                self._markers.append(marker)
        self._robot = self._load_robot(scene)
        self._scene = scene
        self._cameras = self._add_cameras(sapien, scene) if self.renderer == "sapien" else {}
        for _ in range(SETTLE_STEPS):
            scene.step()

    def _new_scene(self, sapien: Any) -> Any:
        """A scene with physics, and with SAPIEN's renderer when pictures are asked for and a
        Vulkan device is there; otherwise pictures are ray-cast (and the log says why)."""
        physics = sapien.physx.PhysxCpuSystem()
        if not self.render:
            self.renderer = "raycast"
            return sapien.Scene([physics])
        try:
            scene = sapien.Scene([physics, sapien.render.RenderSystem()])
        except RuntimeError as error:  # "failed to find a rendering device"
            if self.renderer != "raycast":
                log.warning("sapien cell: no Vulkan rendering device (%s); pictures are ray-cast", error)
            self.renderer = "raycast"
            return sapien.Scene([physics])
        self.renderer = "sapien"
        scene.set_ambient_light([0.45, 0.45, 0.45])
        scene.add_directional_light([0.3, 0.2, -1.0], [0.6, 0.6, 0.6], shadow=True)
        return scene

    def _cube_material(self, sapien: Any, cube_type: int) -> Any:
        palette = self.cell.colours
        return sapien.render.RenderMaterial(
            base_color=_linear(palette[cube_type % len(palette)]), roughness=0.6, metallic=0.0
        )

    def _add_cameras(self, sapien: Any, scene: Any) -> dict[str, Any]:
        """SAPIEN cameras for the cell description's: pinhole intrinsics as given (SAPIEN counts
        pixel centres half a pixel off OpenCV, hence the +0.5), OpenCV axes turned into SAPIEN's; a
        wrist camera on the hand (``HAND_LINK``) is mounted on the link that holds the TCP."""
        cameras = {}
        for spec in self.cell.cameras:
            k = spec.intrinsics
            fovy = 2 * math.atan(spec.height / (2 * k.fy))
            rotation = _pose_matrix(spec.mount_pose if spec.is_wrist else spec.pose)
            rotation[:3, :3] = rotation[:3, :3] @ CV_TO_SAPIEN_CAMERA
            if spec.is_wrist:
                on_hand = spec.mount_link == HAND_LINK
                name = self._rig.tcp_link if on_hand else spec.mount_link
                link = next(link for link in self._robot.links if link.name == name)
                mount = (self._rig.hand_in_link if on_hand else np.eye(4)) @ rotation
                camera = scene.add_mounted_camera(
                    spec.name, link.entity, sapien.Pose(mount), spec.width, spec.height, fovy, 0.01, 10.0
                )
            else:
                camera = scene.add_camera(spec.name, spec.width, spec.height, fovy, 0.01, 10.0)
                camera.entity.set_pose(sapien.Pose(rotation))
            camera.set_focal_lengths(k.fx, k.fy)
            camera.set_principal_point(k.cx + 0.5, k.cy + 0.5)
            cameras[spec.name] = camera
        return cameras

    def _load_robot(self, scene: Any) -> Any:
        """The robot, its links without gravity (the drives hold it) and colliding with the cubes
        and the table but not with each other; ``self._rig`` says how to drive it."""
        loader = scene.create_urdf_loader()
        loader.fix_root_link = True
        loader.collision_is_visual = self.renderer == "sapien"
        if self.robot == "panda":
            for side in ("left", "right"):
                loader.set_link_material(f"panda_finger_{side}", FINGER_FRICTION, FINGER_FRICTION, 0.0)
            with tempfile.TemporaryDirectory() as scratch:
                path = Path(scratch) / "panda.urdf"
                path.write_text(panda_urdf())
                robot = loader.load(str(path))
            start_q: Sequence[float] = self.start_q
            joints = robot.active_joints
            self._rig = _Rig(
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
            robot, start_q = self._urdf_robot(loader)
            gripper_gains = URDF_GRIPPER_DRIVE
        for link in robot.links:
            link.disable_gravity = True  # the drives hold the arm; gravity would make it sag
            for shape in link.get_collision_shapes():
                groups = shape.get_collision_groups()
                shape.set_collision_groups([groups[0], groups[1], groups[2] | 1, ROBOT_COLLISION_ID])
        rig = self._rig
        qpos = np.zeros(robot.dof)
        index = {joint.name: k for k, joint in enumerate(robot.active_joints)}
        for joint, target in (
            *zip(rig.arm, start_q, strict=True),
            *zip(rig.gripper, rig.open_targets(), strict=True),
        ):
            qpos[index[joint.name]] = target
        robot.set_qpos(qpos)
        for joint, target in zip(robot.active_joints, qpos, strict=True):
            joint.set_drive_properties(*(gripper_gains if joint in rig.gripper else ARM_DRIVE))
            joint.set_drive_target(target)
        return robot

    def _urdf_robot(self, loader: Any) -> tuple[Any, Sequence[float]]:
        """A ``plugins.motion.urdf`` description's robot (``robot``) and its start pose; sets
        ``self._rig``."""
        from pickgraph.plugins.motion.arm import solve_ik as solve_arm_ik
        from pickgraph.plugins.motion.urdf import ROBOTS, load_arm

        if self.robot not in ROBOTS:
            raise ValueError(f"unknown robot {self.robot!r}; known: panda, {', '.join(sorted(ROBOTS))}")
        description, arm = ROBOTS[self.robot], load_arm(self.robot)
        for finger in description.gripper.fingers:
            loader.set_link_material(finger, FINGER_FRICTION, FINGER_FRICTION, 0.0)
        with tempfile.TemporaryDirectory() as scratch:
            path = Path(scratch) / f"{self.robot}.urdf"
            text = description.urdf_path().read_text()
            path.write_text(_simulated_urdf(text, description.package_dirs()[0], self.renderer == "sapien"))
            builders, _, _ = loader.parse(str(path))
            # Each gripper joint gets its own drive to its mimic's angle: SAPIEN's tendons for
            # mimic joints, stiff on the gripper's light links, shake the whole arm.
            robot = builders[0].build(build_mimic_joints=False)
        start_q = description.ready if tuple(self.start_q) == tuple(READY_Q) else self.start_q
        by_name = {joint.name: joint for joint in robot.active_joints}
        names = [name for name, _ in description.gripper.joints]

        def targets(width: float, squeeze: bool) -> list[float]:
            wanted = min(width, arm.gripper_max_width) - (2 * URDF_SQUEEZE_M if squeeze else 0.0)
            return [position for _, position in arm.gripper_positions(wanted)]

        self._rig = _Rig(
            [by_name[name] for name in description.arm_joints],
            [by_name[name] for name in names],
            targets,
            description.gripper.tcp_link,
            np.asarray(description.gripper.tcp_xyz, dtype=float),
            lambda tcp, seed: solve_arm_ik(arm, tcp, seed),
            description.park,
        )
        for joint in robot.active_joints:
            # The URDF's joint friction and damping are a real arm's, which its controller
            # overcomes; here they only make the drives lag (1-3 cm at the wrist).
            joint.set_friction(0.0)
        return robot, start_q

    def goal_configuration(self) -> SceneGraph:
        return SceneGraph(entities=self._goals)

    def observe(self) -> SceneGraph:
        entities = []
        for cube in self._cubes:
            pose = cube.actor.pose
            entities.append(
                EntityMsg(
                    id=cube.id,
                    kind="object",
                    type=cube.type,
                    position=tuple(float(v) for v in pose.p),  # type: ignore[arg-type]
                    orientation=tuple(float(v) for v in pose.q),  # type: ignore[arg-type]
                )
            )
        return SceneGraph(entities=entities)

    @property
    def joint_positions(self) -> list[float]:
        qpos = self._robot.get_qpos()
        index = {joint.name: k for k, joint in enumerate(self._robot.active_joints)}
        return [float(qpos[index[joint.name]]) for joint in self._rig.arm]

    def link_pose(self, name: str) -> Pose:
        """The world pose of one of the robot's links, or of its hand (``HAND_LINK``: a wrist
        camera's mount, see ``_Rig``)."""
        if name == HAND_LINK:
            return matrix_pose(self._link_matrix(self._rig.tcp_link) @ self._rig.hand_in_link)
        return matrix_pose(self._link_matrix(name))

    def _link_matrix(self, name: str) -> np.ndarray:
        link = next(link for link in self._robot.links if link.name == name)
        return np.asarray(link.entity_pose.to_transformation_matrix(), dtype=float)

    def _tcp(self) -> np.ndarray:
        return self._link_matrix(self._rig.tcp_link) @ np.append(self._rig.tcp_offset, 1.0)

    def _between_fingers(self) -> _Cube | None:
        """The cube whose centre is within half an edge of the tool centre point (sideways) and an
        edge along the fingers, if any: the one the fingers hold."""
        tcp = self._tcp()[:3]
        best, best_distance = None, math.inf
        for cube in self._cubes:
            offset = np.asarray(cube.actor.pose.p) - tcp
            if np.linalg.norm(offset[:2]) < 0.5 * self.edge and abs(offset[2]) < self.edge:
                distance = float(np.linalg.norm(offset))
                if distance < best_distance:
                    best, best_distance = cube, distance
        return best

    def execute(self, trajectory: JointTrajectory) -> ExecutionReport:
        arm, fingers = self._rig.arm, self._rig.gripper
        start = {cube.id: np.array(cube.actor.pose.p) for cube in self._cubes}
        steps = math.ceil(trajectory.duration / TIMESTEP_S) + SETTLE_STEPS
        # Every step's targets at once: the plan sampled at the physics rate, held at its end.
        t = np.minimum(np.arange(steps) * TIMESTEP_S, trajectory.duration)
        times = np.asarray(trajectory.times)
        positions, velocities = np.asarray(trajectory.positions), np.asarray(trajectory.velocities)
        q = np.stack([np.interp(t, times, positions[:, k]) for k in range(len(arm))], axis=1)
        qd = np.stack([np.interp(t, times, velocities[:, k]) for k in range(len(arm))], axis=1)
        commands = sorted(trajectory.gripper, key=lambda c: c.t)
        fingers_at = [self._rig.targets(command.width, command.force is not None) for command in commands]
        opened = self._rig.open_targets()
        command_times = [c.t for c in commands]
        due = np.searchsorted(command_times, t, side="right") - 1  # latest command, or -1
        closes = [c.t for c in commands if c.force is not None]
        opens_after = [c.t for c in commands if c.force is None and closes and c.t > closes[0]]
        # The grasped cube is the one between the fingers once they have closed; the carried one
        # is the one still between them when they open.
        grasp_step = math.ceil(closes[0] / TIMESTEP_S) + SETTLE_STEPS if closes else None
        release_step = math.floor(opens_after[0] / TIMESTEP_S) if opens_after else steps - 1
        drop_step = None
        if self._drop_next and grasp_step is not None:
            drop_step = (grasp_step + release_step) // 2
            self._drop_next = False
        grasped = carried = None
        ramp = _FingerRamp(fingers, self._rig.finger_speed)
        finger_index = [[j.name for j in self._robot.active_joints].index(j.name) for j in fingers]

        def where() -> np.ndarray:
            return np.asarray(self._robot.get_qpos(), dtype=float)[finger_index]

        for step in range(steps):
            for k, joint in enumerate(arm):
                joint.set_drive_target(float(q[step, k]))
                joint.set_drive_velocity_target(float(qd[step, k]))
            if drop_step is not None and step >= drop_step and step < release_step:
                ramp.step(opened, where)
            elif due[step] >= 0:
                ramp.step(fingers_at[due[step]], where)
            if step == grasp_step:
                grasped = self._between_fingers()
            if step == release_step and grasped is not None:
                carried = grasped if self._between_fingers() is grasped else None
            self._scene.step()
        moved = {
            cube.id: np.array(cube.actor.pose.p)
            for cube in self._cubes
            if np.linalg.norm(np.array(cube.actor.pose.p) - start[cube.id]) > MOVED_M
        }
        knocked = sorted(set(moved) - {grasped.id if grasped else ""})
        notes = []
        if grasped is None:
            notes.append("no cube was carried")
        elif carried is None:
            notes.append(f"cube {grasped.id} was dropped")
        if knocked:
            notes.append(f"knocked: {', '.join(knocked)}")
        released_at = None
        if carried is not None:
            released_at = tuple(float(v) for v in carried.actor.pose.p)
        return ExecutionReport(
            carried=carried.id if carried else None,
            knocked=knocked,
            released_at=released_at,  # type: ignore[arg-type]
            duration_s=trajectory.duration,
            message="; ".join(notes),
        )

    # --- faults ---------------------------------------------------------------------------------

    def knock(self) -> list[str]:
        """Push the top cube of a stack (chosen by the seeded generator) off it, sideways at
        ``KNOCK_SPEED_M_S``, and let everything settle; returns the cubes that moved."""
        import sapien

        tops = [cube for cube in self._cubes if self._on_a_cube(cube) and not self._covered(cube)]
        if not tops:
            return []
        start = {cube.id: np.array(cube.actor.pose.p) for cube in self._cubes}
        victim = tops[int(self._rng.integers(len(tops)))]
        angle = float(self._rng.uniform(0.0, 2 * math.pi))
        body = victim.actor.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
        body.set_linear_velocity([KNOCK_SPEED_M_S * math.cos(angle), KNOCK_SPEED_M_S * math.sin(angle), 0.0])
        for _ in range(4 * SETTLE_STEPS):
            self._scene.step()
        return [c.id for c in self._cubes if np.linalg.norm(np.array(c.actor.pose.p) - start[c.id]) > MOVED_M]

    def drop_next(self) -> None:
        """Make the next ``execute`` open the fingers halfway between grasp and release."""
        self._drop_next = True

    def _on_a_cube(self, cube: _Cube) -> bool:
        assert self.table_z is not None
        # On the table a centre is half an edge up, on a cube one and a half: split the difference.
        return float(cube.actor.pose.p[2]) > self.table_z + self.edge

    def _covered(self, cube: _Cube) -> bool:
        p = np.asarray(cube.actor.pose.p)
        return any(
            other is not cube
            and np.linalg.norm(np.asarray(other.actor.pose.p)[:2] - p[:2]) < self.edge
            and 0.0 < float(other.actor.pose.p[2]) - p[2] < 1.5 * self.edge
            for other in self._cubes
        )

    # --- pictures -------------------------------------------------------------------------------

    def picture(self, camera: str = "fixed", goal: bool = False, link_pose: Pose | None = None) -> RgbdFrame:
        """A colour and depth picture from the cell's camera ``camera``: of the cubes as they are,
        or (``goal``) of the goal configuration, the cubes hidden and the goals drawn as cubes. A
        wrist camera takes it where its link is, or from ``link_pose`` (see the module's docstring;
        ``MotionError`` where the arm cannot put it there)."""
        spec = self.cell.camera(camera)
        if link_pose is not None and not spec.is_wrist:
            raise ValueError(f"camera {camera!r} is fixed: it takes no link pose")
        if self.renderer != "sapien":
            if spec.mount_link and link_pose is None:
                link_pose = self.link_pose(spec.mount_link)
            graph = self.goal_configuration() if goal else self.observe()
            return RayCastCamera.of(self.cell, camera, link_pose).render(graph)
        if link_pose is None and not spec.is_wrist:
            return self._posed(self._rig.park, spec, goal)
        if link_pose is None:
            return self._rendered(spec, goal)
        assert spec.mount_link is not None
        return self._posed(self._arm_reaching(spec.mount_link, link_pose), spec, goal)

    def _posed(self, arm: Sequence[float] | np.ndarray, spec: CameraSpec, goal: bool) -> RgbdFrame:
        """The picture with the arm's joints at ``arm`` (no physics step: no cube moves), then back."""
        here = self._robot.get_qpos()
        posed = np.array(here, dtype=float)
        names = [joint.name for joint in self._robot.active_joints]
        posed[[names.index(joint.name) for joint in self._rig.arm]] = arm
        self._robot.set_qpos(posed)
        try:
            return self._rendered(spec, goal)
        finally:
            self._robot.set_qpos(here)

    def _arm_reaching(self, link: str, pose: Pose) -> np.ndarray:
        """Joint positions that put ``link`` (the hand) at ``pose``, from the arm's own."""
        if link != HAND_LINK:
            raise ValueError(f"a wrist camera on {link!r}: the cell moves cameras on {HAND_LINK} only")
        tcp = _pose_matrix(pose)
        tcp[:3, 3] += HAND_TCP_D * tcp[:3, 2]  # the tool centre point, down the hand's z axis
        return np.asarray(self._rig.reach(tcp, np.asarray(self.joint_positions, dtype=float)))

    def _rendered(self, spec: CameraSpec, goal: bool) -> RgbdFrame:
        import sapien

        for actors, shown in ((self._markers, goal), ([c.actor for c in self._cubes], not goal)):
            for actor in actors:
                actor.find_component_by_type(sapien.render.RenderBodyComponent).visibility = float(shown)
        link_pose = self.link_pose(spec.mount_link) if spec.mount_link else None
        self._scene.update_render()
        camera = self._cameras[spec.name]
        camera.take_picture()
        colour = _srgb(np.asarray(camera.get_picture("Color"))[..., :3])
        position = np.asarray(camera.get_picture("Position"))
        depth_m = np.maximum(-position[..., 2], 0.0)  # the background's position is 0: no depth
        depth = np.round(depth_m * 1000.0).clip(0, 65535).astype(np.uint16)
        return RgbdFrame(colour=colour, depth=depth, camera=spec.camera_info(link_pose), depth_unit_m=0.001)

    def close(self) -> None:
        self._scene = self._robot = None
        self._cubes = []
        self._markers = []
        self._cameras = {}


PARK_Q = (2.6, -0.5, 0.0, -2.5, 0.0, 1.571, 0.785)
"""The arm turned away behind its base, out of the fixed cameras' view: rendered pictures of a fixed
camera are taken with the arm there, as a cell moves it out of the way before a picture (the move
itself is not simulated), so that the arm hides no cube from them (docs/results.md, "#24
motion")."""


def _pose_matrix(pose: Pose | None) -> np.ndarray:
    return np.eye(4) if pose is None else pose_matrix(pose)
