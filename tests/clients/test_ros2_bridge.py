"""The ROS 2 bridge against plain zenoh processes that play ROS 2 nodes by rmw_zenoh's rules: a
camera (CDR Image + CameraInfo on rmw_zenoh keys, with attachments and liveliness tokens) and a
ROS 2 client of the bridge's services, all on a loopback zenoh router with scouting off."""

from __future__ import annotations

import contextlib
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest

from pickgraph.clients.ros2 import convert, images, rmw
from pickgraph.clients.ros2.bridge import Bridge, BridgeSettings
from pickgraph.clients.ros2.node import RosError, RosNode
from pickgraph.proto import messages as m
from tests.helpers import DOWNWARD_CAMERA, REPO, client_for, render_markers

DOMAIN = 7
_KEEP = 50
"""Frames the camera keeps of what it sent (the test compares the bridge's decision on one)."""
CAMERA_TOPICS = (
    "/camera/camera/color/image_raw",
    "/camera/camera/aligned_depth_to_color/image_raw",
    "/camera/camera/color/camera_info",
)


def _flat(prefix: str, xs: list[float], y: float, types: tuple[int, ...]) -> m.SceneGraph:
    """Cubes side by side on the table: no two on one ray of the downward camera."""
    return m.SceneGraph(
        entities=[
            m.EntityMsg(id=f"{prefix}{i}", kind="object", type=t, position=(x, y, 0.21))
            for i, (x, t) in enumerate(zip(xs, types, strict=True))
        ]
    )


GOAL = _flat("g", [0.45, 0.5, 0.55], 0.08, (0, 1, 1))
CURRENT = _flat("o", [0.42, 0.48, 0.54], -0.1, (1, 0, 1))


def camera_messages(
    types: Any, scene: m.SceneGraph, seconds: float, depth_encoding: str, colour_encoding: str
):
    """Colour image, depth image and camera info of ``scene`` seen by the downward camera."""
    frame = render_markers(scene)
    optical = "camera_color_optical_frame"
    colour, depth, info = images.ros_frame(types, frame, seconds, optical)
    if depth_encoding == "32FC1":
        depth = images.ros_image(types, frame.depth_m().astype("float32"), "32FC1", seconds, optical)
    if colour_encoding == "bgr8":
        colour = images.ros_image(types, frame.colour[:, :, ::-1], "bgr8", seconds, optical)
    return colour, depth, info


class Camera:
    """A ROS 2 camera node: streams one scene's frame at ~20 Hz, its depth in ``depth_encoding``."""

    def __init__(self, node: RosNode):
        self.node = node
        self.types = node.types
        self.pubs = [
            node.publisher(CAMERA_TOPICS[0], "sensor_msgs/msg/Image", rmw.SENSOR_QOS),
            node.publisher(CAMERA_TOPICS[1], "sensor_msgs/msg/Image", rmw.SENSOR_QOS),
            node.publisher(CAMERA_TOPICS[2], "sensor_msgs/msg/CameraInfo", rmw.SENSOR_QOS),
        ]
        self.scene: m.SceneGraph | None = None
        self.depth_encoding = "16UC1"
        self.colour_encoding = "rgb8"
        self.sent: dict[float, tuple[Any, Any, Any]] = {}
        self.since = 0.0  # the first stamp of the current scene
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._stream, daemon=True)
        self._lock = threading.Lock()

    def show(self, scene: m.SceneGraph, depth_encoding: str, colour_encoding: str = "rgb8") -> float:
        with self._lock:
            self.scene, self.depth_encoding, self.colour_encoding = scene, depth_encoding, colour_encoding
            self.since = time.time()
        return self.since

    def _stream(self) -> None:
        while not self._stop.wait(0.1):
            with self._lock:  # stamped under the lock: no frame of a scene is older than its show()
                scene, depth_encoding, colour_encoding = self.scene, self.depth_encoding, self.colour_encoding
                seconds = time.time()
            if scene is None:
                continue
            messages = camera_messages(self.types, scene, seconds, depth_encoding, colour_encoding)
            self.sent[convert.seconds_of(messages[0].header.stamp)] = messages
            for old in sorted(self.sent)[:-_KEEP]:
                del self.sent[old]
            info_pub, colour_pub, depth_pub = self.pubs[2], self.pubs[0], self.pubs[1]
            info_pub.publish(messages[2])
            depth_pub.publish(messages[1])  # depth first: the bridge pairs whichever comes second
            colour_pub.publish(messages[0])

    def __enter__(self) -> Camera:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def _node(name: str, router: str, **options: Any) -> RosNode:
    return RosNode(name, domain=DOMAIN, connect=[router], **options)


def _call(node: RosNode, name: str, service: str, request: Any, within: float = 15.0) -> Any:
    """Call until a server answers: a fresh session may not have learnt the queryable yet."""
    client = node.client(name, service)
    give_up = time.monotonic() + within
    while True:
        try:
            return client.call(request, timeout=5.0)
        except RosError:
            if time.monotonic() > give_up:
                raise
            time.sleep(0.1)


@pytest.fixture
def ros(router, service) -> Iterator[dict[str, Any]]:
    """A bridge on the router's ROS network asking ``service``, a camera, and a viewer node that
    listens to the bridge's decisions and calls its services."""
    with contextlib.ExitStack() as stack:
        bridge_node = stack.enter_context(_node("pickgraph_bridge", router))
        client = stack.enter_context(client_for(service))
        bridge = stack.enter_context(
            Bridge(bridge_node, client, BridgeSettings(camera_pose=DOWNWARD_CAMERA.pose))
        )
        camera = stack.enter_context(
            Camera(stack.enter_context(_node("camera", router, namespace="/camera")))
        )
        viewer = stack.enter_context(_node("viewer", router))
        received: list[tuple[Any, Any]] = []
        viewer.subscribe(
            "/pickgraph_bridge/decision",
            "pickgraph_msgs/msg/Decision",
            lambda message, info: received.append((message, info)),
        )
        yield {"bridge": bridge, "camera": camera, "viewer": viewer, "received": received}


def _decision_after(received: list[tuple[Any, Any]], since: float, within: float = 20.0) -> tuple[Any, Any]:
    give_up = time.monotonic() + within
    while time.monotonic() < give_up:
        for message, info in list(received):
            if convert.seconds_of(message.header.stamp) >= since:
                return message, info
        time.sleep(0.05)
    raise AssertionError(f"no decision on a frame of {since:.3f} s or later came (got {len(received)})")


def test_bridge_decides_on_camera_frames_and_as_a_ros_service(ros, service):
    bridge, camera, viewer, received = ros["bridge"], ros["camera"], ros["viewer"], ros["received"]
    types = viewer.types
    trigger = types.new("std_srvs/srv/Trigger_Request")

    # The goal configuration, shown to the camera and memorised through the Trigger service.
    shown = camera.show(GOAL, "16UC1", "bgr8")
    give_up = time.monotonic() + 15.0
    while (pair := bridge.latest()) is None or pair.seconds < shown:
        assert time.monotonic() < give_up, "the bridge paired no frame of the camera"
        time.sleep(0.05)
    memorised = _call(viewer, "/pickgraph_bridge/memorise_goal", "std_srvs/srv/Trigger", trigger)
    assert memorised.success, memorised.message
    assert memorised.message.startswith("memorised 3 cubes")
    goal_frame = camera.sent[max(s for s in camera.sent if s >= shown)]  # every goal frame is alike

    # The cubes to move: every new frame is decided on, and the decision published.
    since = camera.show(CURRENT, "32FC1")
    decision, info = _decision_after(received, since)
    stamp = convert.seconds_of(decision.header.stamp)
    assert decision.status == "ok" and decision.goal.id.startswith("goal/")
    # The publisher's attachment: increasing sequence numbers, the GID of its token.
    assert info.sequence_number >= 1 and info.source_gid == bridge.decision_pub.gid

    # The JSON path on the very frames the bridge was sent gives the same decision.
    with client_for(service) as client:
        goal = client.perceive(images.frame_of(*goal_frame, DOWNWARD_CAMERA.pose)).scene
        assert goal == ros["bridge"].goal
        current = client.perceive(images.frame_of(*camera.sent[stamp], DOWNWARD_CAMERA.pose)).scene
        by_json = client.decide(goal=goal, current=current)
        assert convert.ros_decision_key(decision) == convert.decision_key(by_json)
        assert {
            s.id: pytest.approx(s.score, abs=1e-5) for s in decision.object_scores
        } == by_json.object_scores

        # A ROS 2 client's decide call in CDR, on the true scene graphs, and the same by JSON.
        request = convert.ros_decide_request(
            types, m.DecideRequest(goal=GOAL, current=CURRENT, request_id="ros-1")
        )
        response = _call(viewer, "/pickgraph_bridge/decide", "pickgraph_msgs/srv/Decide", request)
        by_json = client.decide(goal=GOAL, current=CURRENT, request_id="ros-1")
    assert response.success, (response.error_code, response.error_message)
    assert convert.ros_decision_key(response.decision) == convert.decision_key(by_json)
    assert response.decision.request_id == "ros-1"
    assert [(s.id, pytest.approx(s.score, abs=1e-5)) for s in response.decision.goal_scores] == list(
        by_json.goal_scores.items()
    )

    # A refusal comes back in the response, with the service's code.
    bad = convert.ros_decide_request(
        types, m.DecideRequest(goal=CURRENT, current=_flat("x", [0.4], 0.0, (0,)))
    )
    refused = _call(viewer, "/pickgraph_bridge/decide", "pickgraph_msgs/srv/Decide", bad)
    assert not refused.success and refused.error_code == "goals_exceed_objects"


def test_bridge_is_in_the_ros_graph(ros):
    viewer, bridge = ros["viewer"], ros["bridge"]
    types = viewer.types
    expected = {
        ("NN", None),
        *(("MS", topic) for topic in CAMERA_TOPICS),
        *(("SS", f"/pickgraph_bridge/{name}") for name in ("memorise_goal", "decide_now", "decide")),
        *(
            ("MP", f"/pickgraph_bridge/{name}")
            for name in ("decision", "decision_json", "scene", "scene_markers", "trajectory")
        ),
    }
    give_up = time.monotonic() + 10.0
    while True:  # the tokens arrive one by one, in no set order
        tokens = viewer.graph()
        mine = [t for t in tokens if t.node == "pickgraph_bridge"]
        kinds = {(t.kind, t.name) for t in mine}
        if expected <= kinds or time.monotonic() > give_up:
            break
        time.sleep(0.1)
    assert expected <= kinds, expected - kinds
    decide = next(t for t in mine if t.name == "/pickgraph_bridge/decide")
    assert decide.typename == "pickgraph_msgs/srv/Decide"
    assert decide.type_hash == types.type_hash("pickgraph_msgs/srv/Decide")
    assert {t.domain for t in tokens} == {DOMAIN}
    image = next(t for t in mine if t.name == CAMERA_TOPICS[0])
    assert (image.typename, image.qos) == ("sensor_msgs/msg/Image", rmw.SENSOR_QOS.key())
    assert any(t.node == "camera" and t.namespace == "/camera" and t.kind == "MP" for t in tokens)
    # Each endpoint's GID is its token's (what ros2 topic info -v shows).
    assert bridge.decision_pub.gid == rmw.gid_of(bridge.decision_pub.token_key)


def test_trajectory_is_published(ros):
    from tests.helpers import sample_trajectory

    viewer, bridge = ros["viewer"], ros["bridge"]
    got: list[Any] = []
    viewer.subscribe(
        "/pickgraph_bridge/trajectory",
        "trajectory_msgs/msg/JointTrajectory",
        lambda msg, info: got.append(msg),
    )
    give_up = time.monotonic() + 10.0
    while not got and time.monotonic() < give_up:
        bridge.publish_trajectory(sample_trajectory(), 5.0)
        time.sleep(0.1)
    assert got and list(got[0].joint_names) == ["j1", "j2"] and len(got[0].points) == 3
    assert convert.seconds_of(got[0].points[-1].time_from_start) == 1.0


@pytest.mark.slow
def test_the_ros2_command_runs_a_bridge(router, service):
    """`pickgraph ros2` (its module's run) joins the ROS network as a node and stops at --duration."""
    code = (
        "import argparse, sys; from pickgraph.clients.commands import ros2; "
        "p = argparse.ArgumentParser(); ros2.add_arguments(p); "
        "sys.exit(ros2.run(p.parse_args(sys.argv[1:])))"
    )
    args = [
        "--ros-connect", router, "--domain", str(DOMAIN), "--node-name", "cmd_bridge",
        "--connect", service.settings.listen[0], "--fleet", service.settings.fleet, "--duration", "3",
    ]  # fmt: skip
    process = subprocess.Popen(
        [sys.executable, "-c", code, *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert process.stdout is not None
        ready = process.stdout.readline()
        assert "ready as node /cmd_bridge on domain 7" in ready, ready
        with RosNode("probe", domain=DOMAIN, connect=[router]) as probe:
            give_up = time.monotonic() + 5.0
            while not any(t.node == "cmd_bridge" and t.kind == "NN" for t in probe.graph()):
                assert time.monotonic() < give_up, "the command's node never showed in the graph"
                time.sleep(0.1)
        out, _ = process.communicate(timeout=20)
    finally:
        process.kill()
    assert process.returncode == 0, out
    assert "stopping after 0 decisions" in out


# --- the bridge's own logic, without zenoh -----------------------------------------------------------


class _FakeNode:
    def __init__(self) -> None:
        from pickgraph.clients.ros2.interfaces import interfaces

        self.types = interfaces()


class _Planner:
    """Records what the bridge asks; perceives the marker frames as MarkerPerception would."""

    def __init__(self) -> None:
        from tests.helpers import MarkerPerception

        self.calls: list[tuple[str, Any]] = []
        self._perception = MarkerPerception()

    def perceive(self, frame: Any, request_id: str | None = None) -> m.PerceiveReply:
        self.calls.append(("perceive", frame))
        return m.PerceiveReply(scene=self._perception.perceive(frame), plugin="fake", instance="fake")

    def perceive_views(self, views: list[Any], request_id: str | None = None) -> m.PerceiveReply:
        self.calls.append(("perceive_views", views))
        return m.PerceiveReply(scene=self._perception.perceive(views[0][0]), plugin="fake", instance="fake")

    def decide(self, scene: m.SceneGraph | None = None, **kwargs: Any) -> m.DecideReply:
        self.calls.append(("decide", kwargs))
        return m.DecideReply(status="done", model_id="fake", instance="fake")


def test_pairing_by_stamp_and_the_camera_of_the_frames():
    node, planner = _FakeNode(), _Planner()
    bridge = Bridge(node, planner, BridgeSettings(max_skew_s=0.005))  # type: ignore[arg-type]
    info: Any = None  # the callbacks do not read their message info
    colour, _, camera_info = camera_messages(node.types, GOAL, 100.0, "16UC1", "rgb8")
    _, late_depth, _ = camera_messages(node.types, GOAL, 100.02, "16UC1", "rgb8")
    bridge._on_colour(colour, info)  # no camera info yet: kept, not paired
    bridge._on_info(camera_info, info)
    bridge._on_depth(late_depth, info)  # 20 ms off: not the same instant
    assert bridge.latest() is None
    _, near_depth, _ = camera_messages(node.types, GOAL, 100.003, "16UC1", "rgb8")
    bridge._on_depth(near_depth, info)
    pair = bridge.latest()
    assert pair is not None and pair.seconds == 100.0 and pair.depth is near_depth

    # Without --camera-pose the frame goes as a one-view frame set naming the cell's camera.
    assert bridge.perceive(pair) == bridge.perceive(pair)
    assert [kind for kind, _ in planner.calls] == ["perceive_views", "perceive_views"]
    (view,) = planner.calls[0][1]
    assert view[1:] == ("fixed", None)
    with pytest.raises(Exception, match="memorise_goal"):
        bridge.decide_pair(pair)

    posed = Bridge(node, planner, BridgeSettings(camera_pose=DOWNWARD_CAMERA.pose))  # type: ignore[arg-type]
    assert posed.frame(pair).camera == DOWNWARD_CAMERA
    assert len(posed.perceive(pair).entities) == 3 and planner.calls[-1][0] == "perceive"


def test_the_bridge_records_its_decisions(ros, tmp_path):
    from pickgraph.clients.ros2.recording import EpisodeRecorder, recorded_decisions

    bridge = ros["bridge"]
    with EpisodeRecorder(tmp_path / "bag") as recorder:
        bridge.recorder = recorder
        try:
            replies = [
                bridge.decide_request(m.DecideRequest(goal=GOAL, current=CURRENT), t) for t in (1.0, 2.0)
            ]
        finally:
            bridge.recorder = None
    recorded = list(recorded_decisions(tmp_path / "bag"))
    assert [r.reply for r in recorded] == replies
    assert all(r.request.current == CURRENT for r in recorded)
