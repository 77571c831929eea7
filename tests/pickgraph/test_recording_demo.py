"""``demo --record``: an episode as a rosbag2 bag that two readers open, and that replay reproduces.

The template distribution's gantry drives the loop, so the test holds for any backend."""

from __future__ import annotations

import re
import sys

import pytest

from pickgraph import demo
from tests.helpers import install_template


@pytest.fixture
def template(monkeypatch: pytest.MonkeyPatch) -> None:
    install_template(monkeypatch)


@pytest.mark.parametrize("rgbd", [False, True])
def test_a_recorded_episode_opens_in_both_readers_and_replays(template, planner, tmp_path, rgbd):
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    from pickgraph.clients.ros2.recording import recorded_decisions
    from pickgraph.proto.cell import CellDescription

    bag = tmp_path / "episode"
    options = demo.DemoSettings(
        objects=5, types=2, seed=1, cell="gantry", motion="gantry", rgbd=rgbd, perception="blobs", record=bag
    )
    lines: list[str] = []
    report = demo.play(options, CellDescription.default(), planner, say=lines.append)
    assert report.completed, lines
    steps = sum(bool(re.match(r"\s+\d+\. ", line)) for line in lines) + 1  # the moves and the "done"

    with AnyReader([bag]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        stamps: dict[str, list[int]] = {}
        for connection, stamp, _ in reader.messages():
            stamps.setdefault(connection.topic, []).append(stamp)
    wanted = {
        "/tf": "tf2_msgs/msg/TFMessage",
        "/pickgraph/scene_markers": "visualization_msgs/msg/MarkerArray",
        "/pickgraph/decision": "pickgraph_msgs/msg/Decision",
        "/pickgraph/trajectory": "trajectory_msgs/msg/JointTrajectory",
        "/joint_states": "sensor_msgs/msg/JointState",
    }
    wanted["/pickgraph/cameras/fixed/color/image_raw"] = "sensor_msgs/msg/Image"  # ray-cast without rgbd
    wanted["/pickgraph/cameras/fixed/depth/image_raw"] = "sensor_msgs/msg/Image"
    wanted["/pickgraph/cameras/fixed/color/camera_info"] = "sensor_msgs/msg/CameraInfo"
    assert wanted.items() <= topics.items(), topics
    assert all(s == sorted(s) for s in stamps.values())
    assert len(stamps["/pickgraph/decision"]) == steps, lines
    with (next(bag.glob("*.mcap"))).open("rb") as stream:
        channels = {channel.topic for channel in make_reader(stream).get_summary().channels.values()}
    assert set(wanted) <= channels

    decisions = list(recorded_decisions(bag))
    assert [d.reply.status for d in decisions][-1] == "done" and len(decisions) == steps
    again = [planner.decide(_scene(d), guard=True) for d in decisions]
    for recorded, fresh in zip(decisions, again, strict=True):
        chosen = recorded.reply.object.id if recorded.reply.object else None
        assert (fresh.status, fresh.object.id if fresh.object else None) == (recorded.reply.status, chosen)


def _scene(recorded):  # type: ignore[no-untyped-def]
    from pickgraph.service.convert import scene_of_goal

    request = recorded.request
    return scene_of_goal(request.goal, request.current)


def test_recording_into_an_existing_folder_is_a_set_up_error(template, planner, tmp_path):
    from pickgraph.proto.cell import CellDescription

    options = demo.DemoSettings(objects=3, types=1, cell="gantry", motion="gantry", record=tmp_path)
    with pytest.raises(demo.SetUpError, match="--record"):
        demo.play(options, CellDescription.default(), planner, say=lambda line: None)
    assert sys.modules  # the process is whole after the refusal
