"""Shared pytest fixtures."""

# ==== Planner service fixtures (tests/test_service.py, tests/test_client.py) =====================
# Real zenoh sessions on free loopback ports with multicast scouting off: nothing leaves the machine
# and parallel test runs do not meet. Add other fixtures below the end marker.

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.geometry import quaternion_to_matrix
from pickgraph.proto.messages import CameraInfo, EntityMsg, Intrinsics, Pose, SceneGraph

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "pickgraph" / "examples"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def example_scene(name: str = "stacks_18") -> SceneGraph:
    return SceneGraph.model_validate_json((EXAMPLES / f"{name}.json").read_bytes())


@pytest.fixture(scope="session")
def model_path(tmp_path_factory: pytest.TempPathFactory) -> Path | None:
    """The shipped default model (None), or an untrained one saved for the tests until it ships."""
    from pickgraph.policy import checkpoint
    from pickgraph.policy.network import PolicyConfig, TwoGNNPolicy

    if checkpoint.default_model_exists():
        return None
    import torch

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("model") / "untrained.safetensors"
    checkpoint.save(path, TwoGNNPolicy(PolicyConfig(n_types=5)), {"note": "untrained, for service tests"})
    return path


@pytest.fixture(scope="session")
def planner(model_path: Path | None):
    from pickgraph.policy.planner import Planner

    return Planner.load(model_path, guard=True)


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
        entities = []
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


@pytest.fixture
def marker_perception() -> MarkerPerception:
    return MarkerPerception()


# --- services ---------------------------------------------------------------------------------------


def unique_fleet() -> str:
    return f"t{uuid.uuid4().hex[:8]}"


@pytest.fixture
def service_factory(planner) -> Iterator:
    """Start in-process services: ``service_factory(**settings)`` -> started PlannerService."""
    from pickgraph.service.server import PlannerService
    from pickgraph.service.settings import ServiceSettings

    started = []

    def start(perception=None, planner_override=None, **settings):
        settings.setdefault("fleet", unique_fleet())
        settings.setdefault("instance", "inproc")
        settings.setdefault("listen", (endpoint(free_port()),))
        service = PlannerService(planner_override or planner, ServiceSettings(**settings), perception)
        started.append(service.start())
        return service

    yield start
    for service in started:
        service.close()


@pytest.fixture
def service(service_factory, marker_perception):
    """One in-process instance with the marker perception plugin."""
    return service_factory(perception=marker_perception, instance="inproc-a")


def client_for(service, **options):
    from pickgraph.clients.client import PickgraphClient

    settings = service.settings
    return PickgraphClient(fleet=settings.fleet, connect=list(settings.listen), **options)


@pytest.fixture
def router() -> Iterator[str]:
    """A zenoh router on a free loopback port (services and clients then run in client mode)."""
    import zenoh

    port = free_port()
    config = zenoh.Config()
    config.insert_json5("mode", '"router"')
    config.insert_json5("listen/endpoints", f'["{endpoint(port)}"]')
    config.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(config)
    try:
        yield endpoint(port)
    finally:
        session.close()


class ServeProcess:
    """``pickgraph serve`` in a subprocess; ``ready`` when it printed its ready line."""

    def __init__(self, args: list[str], model_path: Path | None, env: dict[str, str] | None = None):
        command = [sys.executable, "-m", "pickgraph", "serve", *args]
        if model_path is not None:
            command += ["--model", str(model_path)]
        env = {**os.environ, **(env or {}), "PYTHONUNBUFFERED": "1"}
        self.process = subprocess.Popen(
            command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=REPO
        )
        self.lines: list[str] = []
        self._ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self.lines.append(line.rstrip())
            if line.startswith("pickgraph serve: ready"):
                self._ready.set()

    def wait_ready(self, timeout: float = 30.0) -> None:
        if not self._ready.wait(timeout):
            self.stop()
            raise AssertionError("pickgraph serve did not get ready:\n" + "\n".join(self.lines))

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


@pytest.fixture
def serve_process(model_path) -> Iterator:
    """Start ``pickgraph serve`` subprocesses: ``serve_process(*args, env=...)``; all are killed afterwards.

    ``env`` adds environment variables to the test's own (PYTHONPATH for a plugin, say)."""
    processes: list[ServeProcess] = []

    def start(*args: str, env: dict[str, str] | None = None) -> ServeProcess:
        process = ServeProcess(list(args), model_path, env)
        processes.append(process)
        return process

    yield start
    for process in processes:
        process.stop(signal.SIGKILL)


# ==== end of planner service fixtures ==============================================================


# --- one rendering SAPIEN cell for every test that renders -------------------------------------------


@pytest.fixture(scope="session")
def rendering_cell():
    """A ``sapien`` cell drawing with SAPIEN's renderer, shared by every rendering test: the first
    picture of a process costs 10-20 s. Tests reset it to their own task; skipped (saying why) on a
    machine without a Vulkan device, where the cell falls back to ray casting."""
    from pickgraph.plugins.sim.sapien_cell import SapienCell

    cell = SapienCell(render=True)
    cell.reset(SceneGraph(entities=[]))
    if cell.renderer != "sapien":
        pytest.skip("no Vulkan device: SAPIEN's renderer needs Mesa >= 24.3 (./dev setup installs it)")
    yield cell
    cell.close()
