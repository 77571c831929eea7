"""Any serial arm from its URDF: the motion plugin ``urdf`` (``pickgraph.motion``, option ``robot``).

A robot is a URDF plus a ``RobotDescription``: which joints are the arm's, where the tool centre
point (TCP) is, which joints drive the gripper (and how a width maps onto them, measured on the
fingers' own collision meshes), the acceleration and jerk limits the URDF cannot carry, and a
ready pose. Everything else comes from the URDF through pinocchio (``pin``): joint position and
velocity limits, forward kinematics, the geometric Jacobian, and the collision meshes, which
``mesh_cover`` covers with spheres for ``clearance``. Planning is ``panda``'s primitive (top-down
grasps, straight lines, the same clearance checks and refusals) with ``arm.ik_batch``, and timing
is ``timing``'s TOPP-RA with its jerk bound; the SAPIEN cell loads the same URDF
(``SapienCell(robot=...)``).

Shipped descriptions (``ROBOTS``): ``xarm6``, UFactory's xArm 6 with its gripper, from
``pybullet_data/xarm/xarm6_with_gripper.urdf`` (the ``pybullet`` package, extra ``urdf``).
"""

from __future__ import annotations

import functools
import inspect
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from pickgraph.plugins.motion.clearance import SphereCover
from pickgraph.plugins.motion.gripper import GripperMotion
from pickgraph.plugins.motion.kinematics import FloatArray
from pickgraph.plugins.motion.limits import Limits
from pickgraph.plugins.motion.pick_and_place import PickAndPlace
from pickgraph.proto.cell import CellDescription
from pickgraph.proto.world import CUBE_EDGE_M

COVER_CELL_M = 0.03
"""Side of the grid cells whose surface samples one sphere covers (the links up the arm)."""
HAND_CELL_M = 0.015
"""The same for the body that holds the gripper, which comes near the stacks."""
FINGER_CELL_M = 0.006
"""The same for the gripper's moving parts, which reach down beside the cubes."""
SURFACE_STEP_M = 0.002
OPEN_SPARE_M = 0.02
"""The fingers open this much wider than a cube (the Panda's: 12 mm, its boxes covered finer)."""
"""Mesh surfaces are sampled this finely; each sphere's radius is grown by half of it."""


@dataclass(frozen=True)
class GripperDescription:
    """A parallel gripper driven by joints of the URDF.

    ``joints``: each gripper joint with its multiplier of the drive angle (a URDF ``mimic``);
    ``closed``: the drive angle at which the fingers close; ``tcp_link`` and ``tcp_xyz``: where the
    TCP sits (in that link's frame, same axes: z along the fingers, y the closing direction);
    ``fingers``: the two links whose facing surfaces grasp (their collision meshes measure the
    width for an angle); ``pad_height``: how far up from the fingertips the pads reach.
    """

    joints: tuple[tuple[str, float], ...]
    closed: float
    tcp_link: str
    tcp_xyz: tuple[float, float, float]
    fingers: tuple[str, str]
    pad_height: float = 0.02


@dataclass(frozen=True)
class RobotDescription:
    """A URDF (``package``'s file ``path``, meshes under ``mesh_root`` of the same package) and
    what it cannot say: the arm's joints in order, their acceleration and jerk limits, a ready
    pose (the fingers pointing down), a pose out of the way of a camera in front of the workspace
    (``park``: turned away behind the base), and the gripper."""

    name: str
    package: str
    path: str
    mesh_root: str
    arm_joints: tuple[str, ...]
    acceleration: tuple[float, ...]
    jerk: tuple[float, ...]
    ready: tuple[float, ...]
    park: tuple[float, ...]
    gripper: GripperDescription

    def urdf_path(self) -> Path:
        return Path(str(resources.files(self.package))) / self.path

    def package_dirs(self) -> list[str]:
        return [str(Path(str(resources.files(self.package))) / self.mesh_root)]


ROBOTS: dict[str, RobotDescription] = {
    "xarm6": RobotDescription(
        name="xarm6",
        package="pybullet_data",
        path="xarm/xarm6_with_gripper.urdf",
        mesh_root="xarm",
        arm_joints=tuple(f"joint{i}" for i in range(1, 7)),
        # ASSUMED, not UFactory's figures (none found): the URDF gives the velocity limits
        # (3.14 rad/s) only; 10 rad/s² for every joint, and a jerk of 500 times it, the ratio of
        # Franka's published limits. A real xArm's controller limits must replace them.
        acceleration=(10.0,) * 6,
        jerk=(5000.0,) * 6,
        ready=(0.0, -0.3, -1.3, 0.0, 1.6, 0.0),
        park=(2.6, -0.3, -1.3, 0.0, 1.6, 0.0),
        gripper=GripperDescription(
            joints=(
                ("drive_joint", 1.0),
                ("left_finger_joint", 1.0),
                ("left_inner_knuckle_joint", 1.0),
                ("right_inner_knuckle_joint", 1.0),
                ("right_outer_knuckle_joint", 1.0),
                ("right_finger_joint", 1.0),
            ),
            closed=0.85,
            tcp_link="xarm_gripper_base_link",
            tcp_xyz=(0.0, 0.0, 0.172),
            fingers=("left_finger", "right_finger"),
        ),
    ),
}


def _surface_samples(vertices: FloatArray, triangles: np.ndarray, step: float) -> FloatArray:
    """Points on every triangle at most ``step`` apart (barycentric grid), the vertices included."""
    points = [vertices]
    a, b, c = vertices[triangles[:, 0]], vertices[triangles[:, 1]], vertices[triangles[:, 2]]
    longest = np.maximum.reduce(
        [np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1), np.linalg.norm(a - c, axis=1)]
    )
    for n in np.unique(np.ceil(longest / step).astype(int)):
        if n < 2:
            continue
        mine = np.ceil(longest / step).astype(int) == n
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        u, v = i[keep] / n, j[keep] / n
        points.append(
            (
                a[mine, None]
                + u[None, :, None] * (b - a)[mine, None]
                + v[None, :, None] * (c - a)[mine, None]
            ).reshape(-1, 3)
        )
    return np.concatenate(points)


def mesh_cover(points: FloatArray, cell: float, slack: float) -> tuple[FloatArray, FloatArray]:
    """Spheres covering ``points`` (samples of a surface): one per occupied grid cell of side
    ``cell``, centred on its points' mean, its radius their farthest distance plus ``slack`` (the
    most the surface between samples can stray from them)."""
    keys = np.floor(points / cell).astype(np.int64)
    _, cell_of = np.unique(keys, axis=0, return_inverse=True)
    cell_of = cell_of.ravel()
    count = cell_of.max() + 1
    sums = np.zeros((count, 3))
    np.add.at(sums, cell_of, points)
    centres = sums / np.bincount(cell_of, minlength=count)[:, None]
    radii = np.zeros(count)
    np.maximum.at(radii, cell_of, np.linalg.norm(points - centres[cell_of], axis=1))
    return centres, radii + slack


@dataclass
class UrdfArm:
    """An ``arm.Arm`` built from a ``RobotDescription``: kinematics and collision meshes by
    pinocchio, the bodies being the joints that carry collision geometry (their frames)."""

    description: RobotDescription
    name: str = ""
    joint_names: tuple[str, ...] = ()
    q_min: FloatArray = field(default_factory=lambda: np.zeros(0))
    q_max: FloatArray = field(default_factory=lambda: np.zeros(0))
    limits: Limits = field(default_factory=lambda: Limits(np.zeros(0), np.zeros(0), np.zeros(0)))
    ready: FloatArray = field(default_factory=lambda: np.zeros(0))
    gripper_max_width: float = 0.0
    gripper_motion: GripperMotion | None = None  # no description states its fingers' speed
    link_names: tuple[str, ...] = ()
    hand: int = 0
    tcp_in_hand: FloatArray = field(default_factory=lambda: np.eye(4))
    finger_links: frozenset[int] = frozenset()
    cover: SphereCover = field(
        default_factory=lambda: SphereCover(np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros(0))
    )
    _model: Any = None
    _data: Any = None
    _arm_index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    _gripper_index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    _gripper_gain: np.ndarray = field(default_factory=lambda: np.zeros(0))
    _body_joints: tuple[int, ...] = ()
    _tcp_frame: int = 0
    _widths: tuple[FloatArray, FloatArray] = field(default_factory=lambda: (np.zeros(0), np.zeros(0)))

    def __post_init__(self) -> None:
        import pinocchio as pin

        d = self.description
        model, collision, _ = pin.buildModelsFromUrdf(str(d.urdf_path()), package_dirs=d.package_dirs())
        self._model, self._data = model, model.createData()
        index = {model.names[j]: model.idx_qs[j] for j in range(1, model.njoints)}
        self._arm_index = np.array([index[name] for name in d.arm_joints])
        self._gripper_index = np.array([index[name] for name, _ in d.gripper.joints])
        self._gripper_gain = np.array([gain for _, gain in d.gripper.joints])
        self.name = d.name
        self.joint_names = d.arm_joints
        self.q_min = np.asarray(model.lowerPositionLimit)[self._arm_index].copy()
        self.q_max = np.asarray(model.upperPositionLimit)[self._arm_index].copy()
        velocity = np.asarray(model.velocityLimit)[self._arm_index].copy()
        self.limits = Limits(
            velocity, np.asarray(d.acceleration, dtype=float), np.asarray(d.jerk, dtype=float)
        )
        self.ready = np.asarray(d.ready, dtype=float)
        tcp_parent = model.getFrameId(d.gripper.tcp_link)
        parent = model.frames[tcp_parent]
        placement = parent.placement * pin.SE3(np.eye(3), np.asarray(d.gripper.tcp_xyz))
        self._tcp_frame = model.addFrame(
            pin.Frame("pickgraph_tcp", parent.parentJoint, tcp_parent, placement, pin.FrameType.OP_FRAME)
        )
        self._data = model.createData()
        # The bodies: every joint (the universe included) that carries collision geometry.
        joints = sorted({g.parentJoint for g in collision.geometryObjects} | {parent.parentJoint})
        self._body_joints = tuple(joints)
        self.link_names = tuple(model.names[j] for j in joints)
        self.hand = joints.index(parent.parentJoint)
        self.tcp_in_hand = np.asarray(placement.homogeneous)
        gripper_joints = {model.getJointId(name) for name, _ in d.gripper.joints}
        self.finger_links = frozenset(k for k, j in enumerate(joints) if j in gripper_joints)
        links, centres, radii = [], [], []
        samples: dict[str, FloatArray] = {}
        for geometry in collision.geometryObjects:
            mesh = geometry.geometry
            vertices = np.array(mesh.vertices(), dtype=float).reshape(-1, 3)
            triangles = np.array(
                [[t[0], t[1], t[2]] for t in (mesh.tri_indices(i) for i in range(mesh.num_tris))],
                dtype=np.int64,
            ).reshape(-1, 3)
            m = geometry.placement
            points = _surface_samples(vertices, triangles, SURFACE_STEP_M) @ np.asarray(
                m.rotation
            ).T + np.asarray(m.translation)
            samples[model.names[geometry.parentJoint]] = points
            body = joints.index(geometry.parentJoint)
            cell = (
                FINGER_CELL_M
                if body in self.finger_links
                else HAND_CELL_M
                if body == self.hand
                else COVER_CELL_M
            )
            c, r = mesh_cover(points, cell, 0.5 * SURFACE_STEP_M)
            links.append(np.full(len(c), body))
            centres.append(c)
            radii.append(r)
        self.cover = SphereCover(np.concatenate(links), np.concatenate(centres), np.concatenate(radii))
        self._widths = self._width_table(samples)
        self.gripper_max_width = float(self._widths[1].max())

    # --- the gripper -----------------------------------------------------------------------------

    def _width_table(self, samples: dict[str, FloatArray]) -> tuple[FloatArray, FloatArray]:
        """The gap between the fingers' pads (their facing surfaces, within ``pad_height`` of the
        tips, along the TCP's y axis) for drive angles from open to ``closed``."""
        d = self.description.gripper
        model = self._model
        angles = np.linspace(0.0, d.closed, 60)
        joints = [model.frames[model.getFrameId(name)].parentJoint for name in d.fingers]
        widths = []
        for angle in angles:
            q = self._full(self.ready, angle)
            self._place(q)
            tcp = self._data.oMf[self._tcp_frame]
            to_tcp = tcp.inverse()
            pads = []
            for joint in joints:
                world = self._data.oMi[joint]
                points = samples[model.names[joint]] @ np.asarray(world.rotation).T + np.asarray(
                    world.translation
                )
                local = points @ np.asarray(to_tcp.rotation).T + np.asarray(to_tcp.translation)
                pads.append(local[local[:, 2] > local[:, 2].max() - d.pad_height])
            left, right = pads
            if left[:, 1].mean() > right[:, 1].mean():
                left, right = right, left
            widths.append(float(right[:, 1].min() - left[:, 1].max()))
        return angles, np.asarray(widths)

    def drive_angle(self, width: float) -> float:
        """The drive angle at which the pads are ``width`` apart (closed past it for less)."""
        angles, widths = self._widths
        order = np.argsort(widths)
        if width < widths.min():  # squeezing: beyond the table, on its slope at the closed end
            slope = (angles[-1] - angles[-2]) / (widths[-1] - widths[-2])
            return float(angles[-1] + slope * (width - widths[-1]))
        return float(np.interp(width, widths[order], angles[order]))

    def gripper_positions(self, width: float) -> list[tuple[str, float]]:
        """Each gripper joint's position for the fingers ``width`` apart."""
        angle = self.drive_angle(width)
        return [(name, gain * angle) for name, gain in self.description.gripper.joints]

    # --- kinematics ------------------------------------------------------------------------------

    def _full(self, q: FloatArray, angle: float) -> FloatArray:
        full = np.zeros(self._model.nq)
        full[self._arm_index] = q
        full[self._gripper_index] = self._gripper_gain * angle
        return full

    def _place(self, full: FloatArray) -> None:
        import pinocchio as pin

        pin.forwardKinematics(self._model, self._data, full)
        pin.updateFramePlacements(self._model, self._data)

    def forward_kinematics(self, q: FloatArray) -> FloatArray:
        q = np.asarray(q, dtype=float)
        flat = q.reshape(-1, q.shape[-1])
        out = np.empty((len(flat), 4, 4))
        for k, row in enumerate(flat):
            self._place(self._full(row, 0.0))
            out[k] = self._data.oMf[self._tcp_frame].homogeneous
        return out.reshape(*q.shape[:-1], 4, 4)

    def jacobian(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        import pinocchio as pin

        q = np.asarray(q, dtype=float)
        flat = q.reshape(-1, q.shape[-1])
        poses = np.empty((len(flat), 4, 4))
        jacobians = np.empty((len(flat), 6, len(self._arm_index)))
        columns = np.array([self._model.joints[self._model.getJointId(n)].idx_v for n in self.joint_names])
        for k, row in enumerate(flat):
            full = self._full(row, 0.0)
            jac = pin.computeFrameJacobian(
                self._model, self._data, full, self._tcp_frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
            )
            poses[k] = self._data.oMf[self._tcp_frame].homogeneous
            jacobians[k] = jac[:, columns]
        return poses.reshape(*q.shape[:-1], 4, 4), jacobians.reshape(*q.shape[:-1], 6, len(columns))

    def link_frames(self, q: FloatArray, finger_width: float) -> FloatArray:
        q = np.asarray(q, dtype=float)
        flat = q.reshape(-1, q.shape[-1])
        angle = self.drive_angle(finger_width)
        out = np.empty((len(flat), len(self._body_joints), 4, 4))
        for k, row in enumerate(flat):
            self._place(self._full(row, angle))
            for b, joint in enumerate(self._body_joints):
                out[k, b] = self._data.oMi[joint].homogeneous
        return out.reshape(*q.shape[:-1], len(self._body_joints), 4, 4)


@functools.cache
def load_arm(robot: str) -> UrdfArm:
    """The ``UrdfArm`` of the shipped description ``robot`` (built once per process)."""
    if robot not in ROBOTS:
        raise ValueError(f"unknown robot {robot!r}; known: {', '.join(sorted(ROBOTS))}")
    return UrdfArm(ROBOTS[robot])


class UrdfPickAndPlace(PickAndPlace):
    """Entry point ``urdf`` of ``pickgraph.motion``: the primitive of ``panda`` for the arm of a
    shipped ``RobotDescription`` (option ``robot``, default ``xarm6``); the other options are
    ``PickAndPlace``'s. Its ``stack_room_m``, ``footprint_radius_m`` (``StatesHandRoom``),
    ``can_reach`` (``ReachCheck``) and ``ready_joints`` (``StatesReadyJoints``) are its own arm's."""

    def __init__(
        self,
        robot: str = "xarm6",
        cell: CellDescription | None = None,
        open_width: float | None = None,
        **options: Any,
    ) -> None:
        cube = cell.cube_edge_m if cell is not None else options.get("cube_size", CUBE_EDGE_M)
        # 1 cm to spare on each side: the spheres over the pads' meshes overreach them by up to 5 mm.
        open_width = cube + OPEN_SPARE_M if open_width is None else open_width
        super().__init__(cell=cell, arm=load_arm(robot), open_width=open_width, **options)

    def _hand_reach(self, fingers_only: bool) -> float:
        """How far from the TCP's axis (in its xy plane) the spheres of the gripper (or of its
        fingers alone) reach, fingers open."""
        arm = self.arm
        frames = arm.link_frames(arm.ready, self.open_width)
        to_tcp = np.linalg.inv(arm.forward_kinematics(arm.ready))
        reach = 0.0
        for link, local, radii, _ in arm.cover.by_link:
            if link in arm.finger_links or (not fingers_only and link == arm.hand):
                world = local @ frames[link, :3, :3].T + frames[link, :3, 3]
                tcp = world @ to_tcp[:3, :3].T + to_tcp[:3, 3]
                reach = max(reach, float((np.hypot(tcp[:, 0], tcp[:, 1]) + radii).max()))
        return reach

    @property
    def ready_joints(self) -> tuple[float, ...]:
        """``StatesReadyJoints``: the robot description's ready pose."""
        return tuple(float(q) for q in self.arm.ready)

    @property
    def footprint_radius_m(self) -> float:
        """``StatesHandRoom``: how far from a site the open hand reaches (its spheres' farthest
        from the TCP's axis), plus the clearance kept and a cube's half-diagonal."""
        return self._hand_reach(False) + self.keep_clear + self.cube_size / math.sqrt(2)

    @property
    def stack_room_m(self) -> float:
        """``StatesHandRoom``: the open gripper's moving parts' farthest from the TCP's axis, plus
        the clearance kept and a cube's half-diagonal: two stacks that far apart leave the fingers
        room beside either."""
        return self._hand_reach(True) + self.keep_clear + self.cube_size / math.sqrt(2)


def _factory_signature() -> inspect.Signature:
    """``UrdfPickAndPlace``'s own options, then ``PickAndPlace``'s but those it sets itself: the
    registry reads a factory's signature for what to pass it."""
    own = list(inspect.signature(UrdfPickAndPlace.__init__).parameters.values())[:4]
    theirs = [
        p
        for p in inspect.signature(PickAndPlace.__init__).parameters.values()
        if p.name not in ("self", "arm", "cell", "open_width")
    ]
    return inspect.signature(UrdfPickAndPlace.__init__).replace(parameters=[*own, *theirs])


UrdfPickAndPlace.__init__.__signature__ = _factory_signature()  # type: ignore[attr-defined]
