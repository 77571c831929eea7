"""Shared test helpers: the repository's paths, hand-built scenes, plugin and cell helpers, and the
pieces of the service tests (free loopback ports, a perception plugin the tests define, ``pickgraph
serve`` subprocesses). Test modules import them from here; the fixtures live in conftest.py."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path

import numpy as np
import pytest

from pickgraph.plugins import registry
from pickgraph.policy.scene import Entity, Scene
from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.geometry import quaternion_to_matrix
from pickgraph.proto.messages import CameraInfo, EntityMsg, Intrinsics, Pose, SceneGraph
from pickgraph.proto.motion import GripperCommand, JointTrajectory, MotionRequest, Segment
from pickgraph.proto.world import CUBE_EDGE_M, TABLE_Z_M

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "pickgraph" / "examples"


def example_scene(name: str = "stacks_18") -> SceneGraph:
    return SceneGraph.model_validate_json((EXAMPLES / f"{name}.json").read_bytes())


Z0 = TABLE_Z_M + CUBE_EDGE_M / 2
"""Centre height of a cube lying on the table."""


def column(kind: str, types: list[int], x: float, y: float, first: int = 0) -> list[Entity]:
    return [
        Entity(f"{kind[0]}{first + level}", kind, t, (x, y, TABLE_Z_M + CUBE_EDGE_M * (level + 0.5)))  # type: ignore[arg-type]
        for level, t in enumerate(types)
    ]


def stacks(object_stacks: list[list[int]], goal_stacks: list[list[int]]) -> Scene:
    """Object stacks at y = -0.1, goal stacks at y = +0.1, 0.06 m apart along x."""
    objects: list[Entity] = []
    for k, types in enumerate(object_stacks):
        objects += column("object", types, 0.35 + 0.06 * k, -0.1, len(objects))
    goals: list[Entity] = []
    for k, types in enumerate(goal_stacks):
        goals += column("goal", types, 0.35 + 0.06 * k, 0.1, len(goals))
    return Scene(tuple(objects), tuple(goals))


class ScriptedPolicy:
    """A planner stand-in whose moves are chosen by ``choose(state, scene) -> (object, goal)``."""

    def __init__(self, choose):  # type: ignore[no-untyped-def]
        self.choose = choose

    def decide_batch(self, scenes, guard=None):  # type: ignore[no-untyped-def]
        from pickgraph.policy.planner import Decision
        from pickgraph.policy.rules import TaskState

        out = []
        for scene in scenes:
            state = TaskState.of(scene)
            if state.done or state.deadlocked:
                out.append(Decision("done" if state.done else "deadlock", None, None, {}, {}))
                continue
            obj, goal = self.choose(state, scene)
            out.append(Decision("ok", scene.objects[obj], scene.goals[goal], {}, {}))
        return out


def cell_with(name: str, entities: list[EntityMsg]):  # type: ignore[no-untyped-def]
    """The ``pickgraph.sim`` plugin ``name``, reset to a task of ``entities``."""
    cell = registry.load("sim", name)
    cell.reset(SceneGraph(entities=entities))
    return cell


def pick_and_place(cell, pick, place) -> MotionRequest:  # type: ignore[no-untyped-def]
    """A motion request from the cell's current arm and cubes: the cube at ``pick`` to ``place``."""
    return MotionRequest(
        pick={"position": pick},
        place={"position": place},
        joint_positions=cell.joint_positions,
        gripper_width=0.08,
        obstacles=[e.position for e in cell.observe().entities],
    )


TEMPLATE_PLUGINS = {
    "pickgraph.motion": {"gantry": "pickgraph_example_plugins.gantry:GantryPickAndPlace"},
    "pickgraph.sim": {"gantry": "pickgraph_example_plugins.gantry_cell:GantryCell"},
    "pickgraph.perception": {"blobs": "pickgraph_example_plugins.blobs:BlobPerception"},
}
"""The template distribution's entry points (examples/plugins/pyproject.toml)."""


def install_template(monkeypatch: pytest.MonkeyPatch) -> None:
    """The template distribution's plugins as if installed, beside the real ones."""
    monkeypatch.syspath_prepend(str(REPO / "examples" / "plugins"))

    def with_template(group: str) -> list[EntryPoint]:
        ours = [EntryPoint(name, value, group) for name, value in TEMPLATE_PLUGINS.get(group, {}).items()]
        return [*entry_points(group=group), *ours]

    monkeypatch.setattr(registry, "entry_points", with_template)


# --- a perception plugin the tests define: marker pixels back-projected through the camera --------

DOWNWARD_CAMERA = CameraInfo(
    intrinsics=Intrinsics(fx=200.0, fy=200.0, cx=160.0, cy=120.0),
    # Looking straight down from 0.6 m above the table centre: camera x = world x, y = -y, z = -z.
    pose=Pose(position=(0.5, 0.0, 0.8), orientation=(0.0, 1.0, 0.0, 0.0)),
)


class MarkerPerception:
    """Every pixel with red > 0 is a cube of type ``red - 1`` at its back-projected depth."""

    def __init__(self) -> None:
        self.calls = 0

    def perceive(self, frame: RgbdFrame) -> SceneGraph:
        self.calls += 1
        k, pose = frame.camera.intrinsics, frame.camera.pose
        rotation, origin = quaternion_to_matrix(pose.orientation), np.asarray(pose.position)
        depth = frame.depth_m()
        entities: list[EntityMsg] = []
        for v, u in zip(*np.nonzero(frame.colour[:, :, 0]), strict=True):
            d = float(depth[v, u])
            camera_point = np.array([(u - k.cx) / k.fx * d, (v - k.cy) / k.fy * d, d])
            x, y, z = (rotation @ camera_point + origin).tolist()
            entities.append(
                EntityMsg(
                    id=f"c{len(entities)}",
                    kind="object",
                    type=int(frame.colour[v, u, 0]) - 1,
                    position=(x, y, z),
                )
            )
        return SceneGraph(entities=entities)


def render_markers(graph: SceneGraph, camera: CameraInfo = DOWNWARD_CAMERA, size=(240, 320)) -> RgbdFrame:
    """The frame MarkerPerception reads back as ``graph``'s cubes (to a fraction of a millimetre)."""
    k, pose = camera.intrinsics, camera.pose
    world_to_camera = quaternion_to_matrix(pose.orientation).T
    colour = np.zeros((*size, 3), np.uint8)
    depth = np.zeros(size, np.uint16)
    for e in graph.entities:
        x, y, z = world_to_camera @ (np.asarray(e.position) - np.asarray(pose.position))
        u, v = round(k.fx * x / z + k.cx), round(k.fy * y / z + k.cy)
        colour[v, u] = (e.type + 1, 255, 255)
        depth[v, u] = round(z * 1e4)
    return RgbdFrame(colour, depth, camera, depth_unit_m=1e-4)


# --- services: real zenoh sessions on free loopback ports, multicast scouting off -------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def unique_fleet() -> str:
    return f"t{uuid.uuid4().hex[:8]}"


def client_for(service, **options):
    from pickgraph.clients.client import PickgraphClient

    settings = service.settings
    return PickgraphClient(fleet=settings.fleet, connect=list(settings.listen), **options)


class PickgraphProcess:
    """``python -m pickgraph COMMAND ARGS`` in a subprocess, its output kept in ``lines``; ready when
    it printed ``pickgraph COMMAND: ready``."""

    def __init__(self, command: str, args: list[str], env: dict[str, str] | None = None):
        self.command = command
        self.args = list(args)
        self.process = subprocess.Popen(
            [sys.executable, "-m", "pickgraph", command, *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, **(env or {}), "PYTHONUNBUFFERED": "1"},
            cwd=REPO,
        )
        self.lines: list[str] = []
        self._ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self.lines.append(line.rstrip())
            if line.startswith(f"pickgraph {self.command}: ready"):
                self._ready.set()

    def wait_ready(self, timeout: float = 30.0) -> None:
        if not self._ready.wait(timeout):
            self.kill()
            raise AssertionError(f"pickgraph {self.command} did not get ready:\n" + "\n".join(self.lines))

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
        self.process.wait()


class ServeProcess(PickgraphProcess):
    """``pickgraph serve`` in a subprocess (with the test session's model, when there is one)."""

    def __init__(self, args: list[str], model_path: Path | None, env: dict[str, str] | None = None):
        super().__init__(
            "serve", [*args, *(["--model", str(model_path)] if model_path is not None else [])], env
        )

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 5.0) -> float:
        """Send ``sig``; seconds until the process was gone."""
        start = time.monotonic()
        if self.process.poll() is None:
            self.process.send_signal(sig)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        return time.monotonic() - start


def flat_scene() -> tuple[SceneGraph, SceneGraph]:
    """Cubes side by side on the table (no two on one camera ray): a goal and a current graph."""
    goal = SceneGraph(
        entities=[
            EntityMsg(id=f"g{i}", kind="object", type=t, position=(0.45 + 0.05 * i, 0.08, 0.21))
            for i, t in enumerate((0, 1, 1))
        ]
    )
    current = SceneGraph(
        entities=[
            EntityMsg(id=f"o{i}", kind="object", type=t, position=(0.42 + 0.06 * i, -0.1, 0.21))
            for i, t in enumerate((1, 0, 1))
        ]
    )
    return goal, current


def sample_trajectory() -> JointTrajectory:
    """A short two-joint trajectory with one gripper command and one segment."""
    return JointTrajectory(
        joint_names=["j1", "j2"],
        times=[0.0, 0.5, 1.0],
        positions=[[0.0, 0.0], [0.1, 0.2], [0.2, 0.4]],
        velocities=[[0.0, 0.0], [0.2, 0.4], [0.0, 0.0]],
        accelerations=[[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]],
        gripper=[GripperCommand(t=0.5, width=0.02, force=20.0)],
        segments=[Segment(name="transfer", t_start=0.0, t_end=1.0)],
        tcp_positions=[(0.4, 0.0, 0.3)] * 3,
        tcp_quaternions=[(0.0, 1.0, 0.0, 0.0)] * 3,
    )


class RouterProcess(PickgraphProcess):
    """``pickgraph router`` in a subprocess."""

    def __init__(self, *args: str):
        super().__init__("router", list(args))

    def wait_ready(self, timeout: float = 20.0) -> RouterProcess:  # type: ignore[override]
        super().wait_ready(timeout)
        return self
