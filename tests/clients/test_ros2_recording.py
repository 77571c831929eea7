"""Episode bags: a small synthetic episode recorded with real decisions, read back with rosbags'
reader and with the mcap library, and replayed against a test service."""

from __future__ import annotations

import argparse
import json
import struct
from pathlib import Path

import pytest
import yaml

from pickgraph.clients.commands import replay
from pickgraph.clients.ros2 import recording
from pickgraph.clients.ros2.interfaces import interfaces
from pickgraph.clients.ros2.recording import EpisodeRecorder, RecordingError, recorded_decisions
from pickgraph.proto import messages as m
from tests.helpers import client_for, render_markers, sample_trajectory

STEPS = 3
EVERY_TOPIC = {
    *recording.camera_topics("fixed"),
    recording.TF,
    recording.SCENE,
    recording.MARKERS,
    recording.DECISION,
    recording.DECISION_JSON,
    recording.REQUEST_JSON,
    recording.TRAJECTORY,
    recording.JOINT_STATES,
}


def _task() -> tuple[m.SceneGraph, m.SceneGraph]:
    """A goal configuration and the cubes to move, side by side on the table."""
    goal = m.SceneGraph(
        entities=[
            m.EntityMsg(id=f"g{i}", kind="object", type=t, position=(0.45 + 0.05 * i, 0.08, 0.21))
            for i, t in enumerate((0, 1, 1))
        ]
    )
    current = m.SceneGraph(
        entities=[
            m.EntityMsg(id=f"o{i}", kind="object", type=t, position=(0.42 + 0.06 * i, -0.1, 0.21))
            for i, t in enumerate((1, 0, 1))
        ]
    )
    return goal, current


def _moved(current: m.SceneGraph, reply: m.DecideReply) -> m.SceneGraph:
    """The cubes after the decided move (the object put at its target)."""
    assert reply.object is not None and reply.target is not None
    target = reply.target
    return m.SceneGraph(
        entities=[
            e.model_copy(update={"position": target.position, "orientation": target.orientation})
            if e.id == reply.object.id
            else e
            for e in current.entities
        ]
    )


@pytest.fixture
def episode(tmp_path, service) -> tuple[Path, list[m.DecideReply]]:
    """STEPS decisions of a closed loop (each move applied to the scene), recorded with frames,
    scenes, trajectories and joint states."""
    path = tmp_path / "episode"
    goal, current = _task()
    replies = []
    with client_for(service) as client, EpisodeRecorder(path) as bag:
        for step in range(STEPS):
            t = 10.0 + 2.0 * step
            request = m.DecideRequest(goal=goal, current=current, request_id=f"step-{step}")
            reply = client.decide(goal=goal, current=current, request_id=f"step-{step}")
            assert reply.status == "ok"
            bag.frame(t, render_markers(current), camera="fixed")
            bag.scene(t, recording.RecordedDecision(step, t, request, reply).scene)
            bag.decision(t, request, reply)
            bag.trajectory(t + 0.1, sample_trajectory())
            assert bag.joint_states(t + 0.1, sample_trajectory(), rate_hz=4.0) == 3
            replies.append(reply)
            current = _moved(current, reply)
        assert bag.steps == STEPS
    return path, replies


def test_rosbags_reads_every_topic_in_order(episode):
    from rosbags.highlevel import AnyReader

    path, replies = episode
    metadata = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert metadata["storage_identifier"] == "mcap" and metadata["version"] == 9
    hashes = {
        t["topic_metadata"]["name"]: t["topic_metadata"]["type_description_hash"]
        for t in metadata["topics_with_message_count"]
    }
    types = interfaces()
    assert hashes[recording.DECISION] == types.type_hash("pickgraph_msgs/msg/Decision")
    assert hashes[recording.TF] == types.type_hash("tf2_msgs/msg/TFMessage")

    # AnyReader builds its types from the definitions in the bag: pickgraph_msgs need not be installed.
    with AnyReader([path]) as reader:
        assert {c.topic for c in reader.connections} == EVERY_TOPIC
        counts = {c.topic: c.msgcount for c in reader.connections}
        stamps: dict[str, list[int]] = {}
        decisions = []
        for connection, stamp, data in reader.messages():
            stamps.setdefault(connection.topic, []).append(stamp)
            if connection.topic == recording.DECISION:
                decisions.append(reader.deserialize(data, connection.msgtype))
    assert counts[recording.DECISION] == counts[recording.DECISION_JSON] == STEPS
    assert counts[recording.JOINT_STATES] == 3 * STEPS and counts[recording.TF] == 2 * STEPS
    assert all(s == sorted(s) for s in stamps.values())
    assert [(d.object.id, d.goal.id, d.request_id) for d in decisions] == [
        (r.object.id, r.goal.id, r.request_id) for r in replies
    ]
    assert [d.header.stamp.sec for d in decisions] == [10, 12, 14]
    assert [round(s.score, 6) for s in decisions[0].object_scores] == [
        round(v, 6) for v in replies[0].object_scores.values()
    ]


def test_the_mcap_library_reads_the_bag_on_its_own(episode):
    from mcap.reader import make_reader

    path, replies = episode
    (mcap_file,) = path.glob("*.mcap")
    with mcap_file.open("rb") as stream:
        reader = make_reader(stream)
        schemas = {s.name: s for s in reader.get_summary().schemas.values()}
        log_times: dict[str, list[int]] = {}
        decision_json = []
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            log_times.setdefault(channel.topic, []).append(message.log_time)
            assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg"
            if channel.topic == recording.DECISION_JSON:
                decision_json.append(_cdr_string(message.data))
    assert set(log_times) == EVERY_TOPIC
    assert all(t == sorted(t) for t in log_times.values())
    assert len(log_times[recording.DECISION]) == STEPS
    # The custom types travel with their definitions; the JSON decodes without rosbags.
    decision_schema = schemas["pickgraph_msgs/msg/Decision"].data.decode()
    assert "MSG: pickgraph_msgs/Entity" in decision_schema and "Score[] object_scores" in decision_schema
    assert [m.DecideReply.model_validate_json(text) for text in decision_json] == replies


def test_recorded_decisions_and_replay(episode, service, capsys):
    path, replies = episode
    recorded = list(recorded_decisions(path))
    assert [r.step for r in recorded] == list(range(STEPS))
    assert [r.reply for r in recorded] == replies
    assert [r.seconds for r in recorded] == [10.0, 12.0, 14.0]
    assert recorded[0].request.request_id == "step-0" and recorded[0].request.goal is not None
    assert {e.kind for e in recorded[0].scene.entities} == {"goal", "object"}

    assert _replay(path, service) == 0
    out = capsys.readouterr().out
    assert f"{STEPS} decisions replayed, 0 differ" in out and out.count(": same: ") == STEPS


def test_replay_reports_a_decision_that_differs(tmp_path, episode, service, capsys):
    path, _ = episode
    tampered = tmp_path / "tampered"
    with EpisodeRecorder(tampered) as bag:
        for step in recorded_decisions(path):
            reply = step.reply
            if step.step == 1:  # another goal of the same type: a move the service would not make
                goal = reply.goal.model_copy(update={"id": "goal/elsewhere"})  # type: ignore[union-attr]
                reply = reply.model_copy(update={"goal": goal})
            bag.decision(step.seconds, step.request, reply)
    assert _replay(tampered, service, "--json") == 1
    report = json.loads(capsys.readouterr().out)
    assert (report["decisions"], report["differ"]) == (STEPS, 1)
    assert [s["same"] for s in report["steps"]] == [True, False, True]
    assert "goal/elsewhere" in report["steps"][1]["recorded"]
    assert _replay(tmp_path, service) == 2  # not a bag


def test_recorder_refuses_what_cannot_be_replayed_or_ordered(tmp_path):
    goal, _ = _task()
    with EpisodeRecorder(tmp_path / "bag") as bag:
        bag.scene(5.0, goal)
        with pytest.raises(RecordingError, match="before the last"):
            bag.scene(4.0, goal)
        frames = m.DecideRequest(
            goal=goal,
            current=m.FrameHeader(
                width=1,
                height=1,
                camera_name="fixed",
                colour={"offset": 0, "length": 3},
                depth={"offset": 8, "length": 2},
            ),
        )
        with pytest.raises(RecordingError, match="perceive first"):
            bag.decision(6.0, frames, _any_reply())
    with pytest.raises(RecordingError, match="no pickgraph decisions"):
        list(recorded_decisions(tmp_path / "bag"))
    with pytest.raises(RecordingError, match="exists"):
        EpisodeRecorder(tmp_path / "bag")


# --- helpers ---------------------------------------------------------------------------------------


def _cdr_string(data: bytes) -> str:
    """A std_msgs/msg/String's text from its CDR bytes: the 4-byte encapsulation header, a uint32
    length (the NUL included), the bytes."""
    assert data[:2] == b"\x00\x01"  # CDR, little-endian
    (length,) = struct.unpack_from("<I", data, 4)
    return data[8 : 8 + length - 1].decode()


def _replay(path: Path, service, *flags: str) -> int:
    parser = argparse.ArgumentParser()
    replay.add_arguments(parser)
    settings = service.settings
    return replay.run(
        parser.parse_args([str(path), "--connect", settings.listen[0], "--fleet", settings.fleet, *flags])
    )


def _any_reply() -> m.DecideReply:
    return m.DecideReply(status="done", model_id="pg-test", instance="test")
