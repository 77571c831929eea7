"""A physics robot cell in SAPIEN: entry point ``sapien`` of ``pickgraph.sim``.

Cubes are rigid boxes of the cell's cube edge on a table (``sapien_scene``); the robot
(``sapien_robot``: the Franka Panda built from the planner's own collision model, or a shipped URDF
arm) collides with the cubes and the table, so a motion that touches a cube other than the one it
picks moves it, as it would in the world; the report of ``execute`` names every such cube
(``knocked``). Trajectories are tracked at 240 Hz by joint drives with the planned velocities fed
forward, the fingers driven at the gripper's speed, and a cube moves only by contact.

Pictures (``picture``): with ``render=True`` SAPIEN's renderer draws the fixed and wrist cameras of
the cell description (``sapien_render``); the goal markers are hidden from every picture of the
current scene (a semi-transparent marker still writes depth). A wrist camera's picture from another
link pose (``link_pose``, looking again) is taken with the arm put in that pose (inverse kinematics,
no physics step, so no cube moves) and put back after: the arm and the hand show in it as they
would; a fixed camera's, with the arm parked out of its view (``sapien_robot.PARK_Q``, or a URDF
description's ``park``). On a machine without a Vulkan device (SAPIEN's software renderer needs
Mesa >= 24.3) the cell falls back to the ray caster of ``pickgraph.plugins.sim.camera``, logs it
and says so in ``renderer``. The cell description's wrist camera on the hand (``HAND_LINK``) is
mounted on the link that holds the TCP, ``HAND_TCP_D`` up the TCP's axis as on the Panda.

Faults, seeded by ``fault_seed``: ``knock()`` pushes the top cube of a stack off it; ``drop_next()``
makes the next ``execute`` open the fingers halfway through the move between grasp and release.
Friction, masses and drive gains are working values for grasping 2 cm cubes (sapien_robot.py,
sapien_scene.py).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pickgraph.plugins.motion.kinematics import HAND_TCP_D
from pickgraph.plugins.sim.camera import RayCastCamera
from pickgraph.plugins.sim.kinematic import READY_Q
from pickgraph.plugins.sim.sapien_render import add_cameras, pose_or_identity, read_picture
from pickgraph.plugins.sim.sapien_robot import TIMESTEP_S, FingerRamp, load_robot
from pickgraph.plugins.sim.sapien_scene import Cube, add_cubes, add_goal_markers, add_table, new_scene
from pickgraph.proto.cell import HAND_LINK, CameraSpec, CellDescription, matrix_pose
from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.messages import EntityMsg, Pose, SceneGraph
from pickgraph.proto.motion import ExecutionReport, JointTrajectory

SETTLE_STEPS = 60
MOVED_M = 0.003
"""A cube that ends farther than this from where it started was moved."""
KNOCK_SPEED_M_S = 0.8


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
    _cubes: list[Cube] = field(default_factory=list)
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

        scene, self.renderer = new_scene(sapien, self.render, warned=self.renderer == "raycast")
        scene.set_timestep(TIMESTEP_S)
        assert self.table_z is not None
        visuals = self.renderer == "sapien"
        add_table(sapien, scene, self.cell, self.table_z, visuals)
        self._cubes = add_cubes(sapien, scene, self.cell, task, visuals)
        self._goals = [e for e in task.entities if e.kind == "goal"]
        self._markers = add_goal_markers(sapien, scene, self.cell, self._goals) if visuals else []
        self._robot, self._rig = load_robot(scene, self.robot, self.start_q, visuals)
        self._scene = scene
        self._cameras = add_cameras(sapien, scene, self.cell, self._robot, self._rig) if visuals else {}
        for _ in range(SETTLE_STEPS):
            scene.step()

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
        camera's mount, see ``sapien_robot.Rig``)."""
        if name == HAND_LINK:
            return matrix_pose(self._link_matrix(self._rig.tcp_link) @ self._rig.hand_in_link)
        return matrix_pose(self._link_matrix(name))

    def _link_matrix(self, name: str) -> np.ndarray:
        link = next(link for link in self._robot.links if link.name == name)
        return np.asarray(link.entity_pose.to_transformation_matrix(), dtype=float)

    def _tcp(self) -> np.ndarray:
        return self._link_matrix(self._rig.tcp_link) @ np.append(self._rig.tcp_offset, 1.0)

    def _between_fingers(self) -> Cube | None:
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
        ramp = FingerRamp(fingers, self._rig.finger_speed)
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

    def _on_a_cube(self, cube: Cube) -> bool:
        assert self.table_z is not None
        # On the table a centre is half an edge up, on a cube one and a half: split the difference.
        return float(cube.actor.pose.p[2]) > self.table_z + self.edge

    def _covered(self, cube: Cube) -> bool:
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
        tcp = pose_or_identity(pose)
        tcp[:3, 3] += HAND_TCP_D * tcp[:3, 2]  # the tool centre point, down the hand's z axis
        return np.asarray(self._rig.reach(tcp, np.asarray(self.joint_positions, dtype=float)))

    def _rendered(self, spec: CameraSpec, goal: bool) -> RgbdFrame:
        import sapien

        for actors, shown in ((self._markers, goal), ([c.actor for c in self._cubes], not goal)):
            for actor in actors:
                actor.find_component_by_type(sapien.render.RenderBodyComponent).visibility = float(shown)
        link_pose = self.link_pose(spec.mount_link) if spec.mount_link else None
        self._scene.update_render()
        return read_picture(self._cameras[spec.name], spec, link_pose)

    def close(self) -> None:
        self._scene = self._robot = None
        self._cubes = []
        self._markers = []
        self._cameras = {}
