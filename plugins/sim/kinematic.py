"""A kinematic robot cell: trajectories are executed exactly, cubes follow the fingers.

The cell stands in for hardware (or for a physics simulator) in closed-loop runs. It reads what a
motion backend sends — the fingertip path and the gripper commands of a ``JointTrajectory`` — and
moves cubes accordingly: closing the gripper takes the free cube at the fingertips; opening it
releases the cube, which drops onto whatever is under it (the table or another cube). So a
trajectory that does not bring the fingers to the right place visibly fails to move the cube.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pickgraph.proto.cell import CellDescription
from pickgraph.proto.messages import EntityMsg, SceneGraph
from pickgraph.proto.motion import ExecutionReport, JointTrajectory

GRASP_TOL = 0.4
"""How near (in cube edges) the fingers must close to a cube's centre to carry it."""
"""How close the fingertips' centre must be to a cube's centre for the gripper to take it."""
READY_Q = (0.0, -0.7854, 0.0, -2.3562, 0.0, 1.5708, 0.7854)
"""The Panda's usual ready configuration, where the arm starts."""


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def _conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


@dataclass
class _Cube:
    id: str
    type: int
    position: np.ndarray
    orientation: np.ndarray


@dataclass
class KinematicCell:
    """Entry point ``kinematic`` of ``pickgraph.sim``; options: ``cell`` (a ``CellDescription``: its
    cube edge and table), ``table_z`` (overrides the cell's), ``start_q``."""

    cell: CellDescription = field(default_factory=CellDescription.default)
    table_z: float | None = None
    start_q: tuple[float, ...] = READY_Q
    _cubes: list[_Cube] = field(default_factory=list)
    _goals: list[EntityMsg] = field(default_factory=list)
    _q: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.table_z is None:
            self.table_z = self.cell.table_z_m

    @property
    def edge(self) -> float:
        return self.cell.cube_edge_m

    def reset(self, task: SceneGraph) -> None:
        self._cubes = [
            _Cube(e.id, e.type, np.array(e.position, float), np.array(e.orientation, float))
            for e in task.entities
            if e.kind == "object"
        ]
        self._goals = [e for e in task.entities if e.kind == "goal"]
        self._q = list(self.start_q)

    def goal_configuration(self) -> SceneGraph:
        return SceneGraph(entities=self._goals)

    def observe(self) -> SceneGraph:
        return SceneGraph(
            entities=[
                EntityMsg(
                    id=c.id,
                    kind="object",
                    type=c.type,
                    position=tuple(c.position.tolist()),  # type: ignore[arg-type]
                    orientation=tuple(c.orientation.tolist()),  # type: ignore[arg-type]
                )
                for c in self._cubes
            ]
        )

    @property
    def joint_positions(self) -> list[float]:
        return list(self._q)

    def _rest_height(self, xy: np.ndarray, ignore: _Cube) -> float:
        """Centre height of a cube dropped at ``xy``: on the table or on the highest cube under it."""
        assert self.table_z is not None
        z = self.table_z + self.edge / 2
        for c in self._cubes:
            if c is not ignore and np.linalg.norm(c.position[:2] - xy) < self.edge:
                z = max(z, c.position[2] + self.edge)
        return z

    def _covered(self, cube: _Cube) -> bool:
        return any(
            c is not cube
            and np.linalg.norm(c.position[:2] - cube.position[:2]) < self.edge
            and 0 < c.position[2] - cube.position[2] < 1.5 * self.edge
            for c in self._cubes
        )

    def execute(self, trajectory: JointTrajectory) -> ExecutionReport:
        times = np.asarray(trajectory.times)
        tcp = np.asarray(trajectory.tcp_positions, float)
        tcp_q = np.asarray(trajectory.tcp_quaternions, float)
        held: _Cube | None = None
        grasp_q = np.array([1.0, 0, 0, 0])
        report = ExecutionReport(duration_s=trajectory.duration)
        for command in sorted(trajectory.gripper, key=lambda c: c.t):
            k = int(np.clip(np.searchsorted(times, command.t), 0, len(times) - 1))
            closing = command.force is not None
            if closing and held is None:
                near = min(self._cubes, key=lambda c: np.linalg.norm(c.position - tcp[k]), default=None)
                if near is None or np.linalg.norm(near.position - tcp[k]) > GRASP_TOL * self.edge:
                    report.message = f"the gripper closed on nothing at {np.round(tcp[k], 3).tolist()}"
                    continue
                if self._covered(near):
                    report.message = f"cube {near.id} is covered: the gripper could not take it"
                    continue
                held, grasp_q = near, tcp_q[k]
                report.carried = near.id
            elif not closing and held is not None:
                turn = _quat_mul(tcp_q[k], _conj(grasp_q))
                held.orientation = _quat_mul(turn, held.orientation)
                held.orientation /= np.linalg.norm(held.orientation)
                held.position = np.array([tcp[k, 0], tcp[k, 1], self._rest_height(tcp[k, :2], held)])
                report.released_at = tuple(held.position.tolist())  # type: ignore[assignment]
                held = None
        if held is not None:  # still in the fingers at the end: it stays where the fingers are
            held.position = tcp[-1].copy()
            report.message = f"cube {held.id} was not released"
        if trajectory.positions:
            self._q = list(trajectory.positions[-1])
        return report

    def close(self) -> None:
        self._cubes.clear()
