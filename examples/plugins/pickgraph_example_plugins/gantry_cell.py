"""A cell plugin for the gantry: entry point ``gantry`` of ``pickgraph.sim``.

It stands in for the real machine. It reads the fingertip path and the gripper commands of a
trajectory: a grasp takes the free cube at the fingertip, the cube follows the fingertip, and a
release lets it settle on what is under it (the table top, or the highest cube below). The joints
are the fingertip position, so ``joint_positions`` is where the last trajectory ended.

It also offers the optional ``InjectsFaults`` capability (``demo --fault knock`` / ``drop``).

Template: a driver for a real machine sends the trajectory to the robot in ``execute`` and reads the
cubes back (from its own sensing) in ``observe``; keep the report honest: what was carried, what
else moved.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pickgraph.proto.cell import CellDescription
from pickgraph.proto.messages import EntityMsg, SceneGraph
from pickgraph.proto.motion import ExecutionReport, JointTrajectory

JOINT_NAMES = ("x", "y", "z")
GRASP_TOL_EDGES = 0.4
"""How near (in cube edges) the fingertip must close to a cube's centre to take it."""


@dataclass
class _Cube:
    id: str
    type: int
    position: np.ndarray
    orientation: tuple[float, float, float, float]


@dataclass
class GantryCell:
    """Options: ``cell`` (the cell description, given by pickgraph), ``home`` (the fingertip's
    start, world frame; default: above the near edge of the workspace), ``fault_seed`` (which
    stack ``knock`` pushes)."""

    cell: CellDescription = field(default_factory=CellDescription.default)
    home: tuple[float, float, float] | None = None
    fault_seed: int = 0
    _cubes: list[_Cube] = field(default_factory=list)
    _goals: list[EntityMsg] = field(default_factory=list)
    _q: list[float] = field(default_factory=list)
    _drop_next: bool = False

    def __post_init__(self) -> None:
        if self.home is None:
            x0, x1 = self.cell.workspace_x_m
            self.home = ((x0 + x1) / 2, self.cell.workspace_y_m[0] - 0.1, self.cell.table_z_m + 0.3)
        self._rng = np.random.default_rng(self.fault_seed)

    # --- the contract: CellPlugin ---------------------------------------------------------------

    def reset(self, task: SceneGraph) -> None:
        self._cubes = [
            _Cube(e.id, e.type, np.array(e.position, dtype=float), e.orientation)
            for e in task.entities
            if e.kind == "object"
        ]
        self._goals = [e for e in task.entities if e.kind == "goal"]
        assert self.home is not None
        self._q = list(self.home)

    def goal_configuration(self) -> SceneGraph:
        return SceneGraph(entities=self._goals)

    def observe(self) -> SceneGraph:
        return SceneGraph(
            entities=[
                EntityMsg(
                    id=c.id,
                    kind="object",
                    type=c.type,
                    position=(float(c.position[0]), float(c.position[1]), float(c.position[2])),
                    orientation=c.orientation,
                )
                for c in self._cubes
            ]
        )

    @property
    def joint_positions(self) -> list[float]:
        return list(self._q)

    def execute(self, trajectory: JointTrajectory) -> ExecutionReport:
        if tuple(trajectory.joint_names) != JOINT_NAMES:  # another robot's motion: a set-up mistake
            raise ValueError(
                f"the gantry runs trajectories of joints {JOINT_NAMES}, not {trajectory.joint_names}"
            )
        times = np.asarray(trajectory.times)
        tcp = np.asarray(trajectory.tcp_positions, dtype=float)

        def tip(t: float) -> np.ndarray:  # the fingertip at time t
            return np.array([np.interp(t, times, tcp[:, k]) for k in range(3)])

        report = ExecutionReport(duration_s=trajectory.duration)
        # A pick-and-place: the first grasp (a command with force), then the first opening after it.
        commands = sorted(trajectory.gripper, key=lambda c: c.t)
        grasp = next((c for c in commands if c.force is not None), None)
        release = next((c for c in commands if grasp and c.force is None and c.t > grasp.t), None)
        held = self._cube_at(tip(grasp.t)) if grasp else None
        if grasp is None or held is None:
            where = f" at {np.round(tip(grasp.t), 3).tolist()}" if grasp else ""
            report.message = f"the gripper closed on nothing{where}"
        else:
            report.carried = held.id
            offset = held.position - tip(grasp.t)  # the cube follows the fingertip
            if release is None:  # never released: it hangs in the fingers where the path ended
                held.position = tcp[-1] + offset
                report.message = f"cube {held.id} was not released"
            else:
                t = release.t
                if self._drop_next:  # the fault: the fingers open on the way, the cube falls there
                    t, report.carried, report.message = (
                        (grasp.t + release.t) / 2,
                        None,
                        f"cube {held.id} was dropped",
                    )
                xy = tip(t)[:2] + offset[:2]
                held.position = np.array([xy[0], xy[1], self._rest_height(xy, held)])
                if report.carried:
                    report.released_at = (
                        float(held.position[0]),
                        float(held.position[1]),
                        float(held.position[2]),
                    )
        self._drop_next = False
        self._q = list(trajectory.positions[-1])
        return report

    def close(self) -> None:
        self._cubes.clear()

    # --- optional: InjectsFaults ----------------------------------------------------------------

    def knock(self) -> list[str]:
        """Push the top cube of a stack (seeded choice) 1.5 edges sideways; it settles there."""
        tops = [c for c in self._cubes if self._on_a_cube(c) and not self._covered(c)]
        if not tops:
            return []
        cube = tops[int(self._rng.integers(len(tops)))]
        angle = float(self._rng.uniform(0.0, 2 * np.pi))
        xy = cube.position[:2] + 1.5 * self.cell.cube_edge_m * np.array([np.cos(angle), np.sin(angle)])
        cube.position = np.array([xy[0], xy[1], self._rest_height(xy, cube)])
        return [cube.id]

    def drop_next(self) -> None:
        """The next ``execute`` opens the fingers halfway between grasp and release."""
        self._drop_next = True

    # --- helpers ---------------------------------------------------------------------------------

    def _cube_at(self, tip: np.ndarray) -> _Cube | None:
        """The uncovered cube whose centre is nearest the fingertip, if near enough to take."""
        edge = self.cell.cube_edge_m
        near = min(self._cubes, key=lambda c: float(np.linalg.norm(c.position - tip)), default=None)
        if (
            near is None
            or np.linalg.norm(near.position - tip) > GRASP_TOL_EDGES * edge
            or self._covered(near)
        ):
            return None
        return near

    def _rest_height(self, xy: np.ndarray, moving: _Cube) -> float:
        """The centre height of a cube let go above ``xy``: on the table or on the highest cube under it."""
        edge = self.cell.cube_edge_m
        z = self.cell.table_z_m + edge / 2
        for c in self._cubes:
            if c is not moving and np.linalg.norm(c.position[:2] - xy) < edge:
                z = max(z, float(c.position[2]) + edge)
        return z

    def _on_a_cube(self, cube: _Cube) -> bool:
        # Its centre higher than an edge over the table: on a cube (on the table it is half an edge up).
        return float(cube.position[2]) > self.cell.table_z_m + self.cell.cube_edge_m

    def _covered(self, cube: _Cube) -> bool:
        edge = self.cell.cube_edge_m
        return any(
            c is not cube
            and np.linalg.norm(c.position[:2] - cube.position[:2]) < edge
            and 0 < c.position[2] - cube.position[2] < 1.5 * edge
            for c in self._cubes
        )
