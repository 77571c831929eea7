"""Shared pytest fixtures, and the markers of the tests that start zenoh or another program.

Helpers that test modules import live in tests/helpers.py, not here."""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from pickgraph.proto.messages import SceneGraph
from tests.helpers import MarkerPerception, RouterProcess, ServeProcess, endpoint, free_port, unique_fleet

# ==== Markers: `zenoh` (opens a zenoh session in the test process) and `subprocess` (runs another
# program). Given by the fixtures a test uses and by the list below; a test that starts either
# without its marker fails at teardown, naming what it started.

FIXTURE_MARKS = {
    "service_factory": "zenoh",
    "router": "zenoh",
    "serve_process": "subprocess",
    "router_process": "subprocess",
}
"""Every test using one of these fixtures (directly or through another fixture) gets its marker."""

MARKS: dict[str, tuple[str, ...]] = {
    # Whole modules: most of their tests start zenoh or programs without those fixtures.
    "test_bad_invocations": ("subprocess",),
    "test_cli_errors": ("subprocess",),
    "test_client": ("zenoh", "subprocess"),
    "test_closed_loop": ("zenoh",),
    "test_episode": ("zenoh",),
    "test_fleet": ("zenoh", "subprocess"),
    "test_fleet_hosts": ("zenoh", "subprocess"),
    "test_frames_fuzz": ("zenoh",),
    "test_plugin_template": ("subprocess",),
    "test_recording_demo": ("zenoh",),
    "test_rollout": ("zenoh",),
    "test_ros2_bridge": ("zenoh", "subprocess"),
    "test_security": ("zenoh", "subprocess"),
    "test_serve": ("zenoh", "subprocess"),
    "test_service": ("zenoh",),
    "test_viewing": ("zenoh",),
    # Single tests (MODULE::FUNCTION) in modules of tests that start nothing.
    "test_commands::test_eval_refuses_a_broken_model_file_with_a_message": ("subprocess",),
    "test_operations::test_serve_mistakes_are_one_line_errors": ("subprocess",),
    "test_physical::test_the_service_takes_the_cube_edge_from_its_cell_or_the_scene": ("zenoh", "subprocess"),
    "test_sapien::test_the_demo_completes_a_task_with_physics": ("zenoh",),
}
"""Tests that start zenoh or programs without those fixtures, by module (its file name) or by
``module::function``. Test modules of one's own may say it with ``@pytest.mark.zenoh`` instead."""

QUICK_PROGRAMS = {"git"}
"""Programs not counted as a subprocess: the model card's commit lookup (policy.checkpoint.code_version)."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        module = item.nodeid.split("::", 1)[0].rsplit("/", 1)[-1].removesuffix(".py")
        function = getattr(item, "originalname", item.name)  # without the parameters
        marks = {*MARKS.get(module, ()), *MARKS.get(f"{module}::{function}", ())}
        fixtures = getattr(item, "fixturenames", ())  # test functions have them, other items not
        marks |= {mark for fixture, mark in FIXTURE_MARKS.items() if fixture in fixtures}
        for mark in sorted(marks):
            item.add_marker(mark)


@pytest.fixture(autouse=True)
def starts_only_what_it_is_marked_for(request: pytest.FixtureRequest) -> Iterator[None]:
    """Fail a test that opened zenoh or ran a program without the marker that says so."""
    started: set[str] = set()
    open_zenoh, execute_child = zenoh.open, subprocess.Popen._execute_child  # type: ignore[attr-defined]

    def counted_open(*args, **kwargs):  # type: ignore[no-untyped-def]
        started.add("zenoh")
        return open_zenoh(*args, **kwargs)

    def counted_child(popen, args, *rest, **kwargs):  # type: ignore[no-untyped-def]
        program = args if isinstance(args, str | bytes | os.PathLike) else args[0]
        if Path(os.fsdecode(program)).name not in QUICK_PROGRAMS:
            started.add("subprocess")
        return execute_child(popen, args, *rest, **kwargs)

    # Patched by hand, not with monkeypatch: a test's own monkeypatch.undo() must not lift it.
    zenoh.open = counted_open
    subprocess.Popen._execute_child = counted_child  # type: ignore[attr-defined]
    try:
        yield
    finally:
        zenoh.open = open_zenoh
        subprocess.Popen._execute_child = execute_child  # type: ignore[attr-defined]
    unmarked = sorted(started - {mark.name for mark in request.node.iter_markers()})
    if unmarked:
        pytest.fail(
            f"this test starts {' and '.join(unmarked)} but is not marked so: add it (or its module) "
            "to MARKS in tests/conftest.py, or mark it",
            pytrace=False,
        )


# ==== Planner service fixtures: real zenoh sessions on free loopback ports with multicast scouting
# off, so nothing leaves the machine and parallel test runs do not meet.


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


@pytest.fixture
def marker_perception() -> MarkerPerception:
    return MarkerPerception()


# --- services ---------------------------------------------------------------------------------------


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


@pytest.fixture
def router_process() -> Iterator:
    started: list[RouterProcess] = []

    def start(*args: str) -> RouterProcess:
        started.append(RouterProcess(*args))
        return started[-1]

    yield start
    for router in started:
        if router.process.poll() is None:
            router.kill()
