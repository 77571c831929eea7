"""The planner service over real zenoh sessions on loopback: round trips, bad input, RGB-D, batching."""

from __future__ import annotations

import json
import threading
import time

import pytest
import zenoh

from pickgraph.clients.client import PickgraphError
from pickgraph.proto import messages as m
from pickgraph.proto.transport import FRAMES_ENCODING
from pickgraph.service.convert import scene_of
from tests.helpers import EXAMPLES, client_for, example_scene, flat_scene, render_markers


@pytest.fixture
def raw_session(service):
    """A plain zenoh session to the service, for payloads the client would never send."""
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("connect/endpoints", json.dumps(list(service.settings.listen)))
    config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    config.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(config)
    try:
        yield session
    finally:
        session.close()


def raw_get(session, key: str, payload: bytes, encoding: str = "application/json", timeout: float = 5.0):
    """("ok", dict) or ("error", dict); waits out the moment before the queryable is known."""
    give_up = time.monotonic() + timeout
    while time.monotonic() < give_up:
        replies = list(session.get(key, payload=payload, encoding=zenoh.Encoding(encoding), timeout=timeout))
        if replies:
            reply = replies[0]
            if reply.ok is not None:
                return "ok", json.loads(reply.ok.payload.to_bytes())
            return "error", json.loads(reply.err.payload.to_bytes())
        time.sleep(0.02)
    raise AssertionError(f"no reply on {key}")


def good_request() -> bytes:
    return m.DecideRequest(scene=example_scene()).model_dump_json().encode()


def test_examples_are_valid_scenes(planner):
    for path in EXAMPLES.glob("*.json"):
        graph = m.SceneGraph.model_validate_json(path.read_bytes())
        if any(e.kind == "goal" for e in graph.entities):
            planner.validate(scene_of(graph))


def test_round_trip(service):
    with client_for(service) as client:
        reply = client.decide(example_scene(), request_id="r-1")
    assert reply.status == "ok"
    assert reply.object is not None and reply.goal is not None
    assert reply.object.type == reply.goal.type  # the guard is on by default: a valid move
    assert reply.object.id in reply.object_scores and reply.goal.id in reply.goal_scores
    assert reply.model_id == service.planner.model_id
    assert reply.instance == "inproc-a" and reply.request_id == "r-1"
    assert 0 < reply.timings_ms.policy <= reply.timings_ms.total


def test_both_keys_answer_and_info_counts(service, raw_session):
    keys = service.settings.keys
    for key in (keys.shared("decide"), keys.instance("inproc-a", "decide")):
        assert raw_get(raw_session, key, good_request())[0] == "ok"
    assert raw_get(raw_session, keys.shared("decide"), b"{")[1]["code"] == "malformed_json"
    kind, info = raw_get(raw_session, keys.instance("inproc-a", "info"), b"")
    assert kind == "ok"
    info = m.InfoReply.model_validate(info)
    assert info.requests["decide"] == 3 and info.errors == {"malformed_json": 1}
    assert info.latency_ms["decide"].count == 3
    assert info.model_id == service.planner.model_id and info.perception == "MarkerPerception"


def _entity(i, kind, type_, x):
    return {"id": f"{kind[0]}{i}", "kind": kind, "type": type_, "position": [x, 0.0, 0.21]}


def _scene(entities, **top) -> bytes:
    return json.dumps({"scene": {"entities": entities}, **top}).encode()


OBJECT, GOAL = _entity(0, "object", 0, 0.4), _entity(0, "goal", 0, 0.6)
BAD_INPUTS = {
    "malformed_json": (b'{"scene": [', "application/json"),
    "invalid_request": (_scene([{**OBJECT, "type": "red"}, GOAL]), "application/json"),
    "non_finite": (_scene([{**OBJECT, "position": [float("nan"), 0.0, 0.21]}, GOAL]), "application/json"),
    "goals_exceed_objects": (_scene([OBJECT, GOAL, _entity(1, "goal", 1, 0.5)]), "application/json"),
    "too_many_entities": (
        _scene([_entity(i, "object", 0, 0.3 + 0.001 * i) for i in range(m.MAX_ENTITIES + 1)]),
        "application/json",
    ),
    "unsupported_protocol": (_scene([OBJECT, GOAL], protocol="pickgraph/9"), "application/json"),
    "duplicate_id": (_scene([OBJECT, {**GOAL, "id": OBJECT["id"]}]), "application/json"),
    "type_out_of_range": (_scene([{**OBJECT, "type": 99}, {**GOAL, "type": 99}]), "application/json"),
    "payload_too_large": (b" " * (m.MAX_JSON_BYTES + 10), "application/json"),
    "unsupported_encoding": (_scene([OBJECT, GOAL]), "image/png"),
    "bad_frame": (
        json.dumps(
            {
                "goal": {
                    "width": 2,
                    "height": 2,
                    "camera": {
                        "intrinsics": {"fx": 1, "fy": 1, "cx": 0, "cy": 0},
                        "pose": {"position": [0, 0, 1]},
                    },
                    "colour": {"offset": 0, "length": 12},
                    "depth": {"offset": 16, "length": 8},
                },
                "current": {"entities": []},
            }
        ).encode(),
        "application/json",
    ),
}


def _oversized_frame() -> bytes:
    """A frames payload whose header claims an 8K image: refused before any array is touched."""
    header = {
        "width": 4096,
        "height": 4096,
        "camera": {"intrinsics": {"fx": 1, "fy": 1, "cx": 0, "cy": 0}, "pose": {"position": [0, 0, 1]}},
        "colour": {"offset": 0, "length": 0},
        "depth": {"offset": 0, "length": 0},
    }
    text = json.dumps({"frame": header}).encode()
    return b"PGF1" + len(text).to_bytes(4, "little") + text


@pytest.mark.parametrize("code", sorted(BAD_INPUTS))
def test_bad_input_gets_its_code_and_the_service_keeps_serving(service, raw_session, code):
    payload, encoding = BAD_INPUTS[code]
    key = service.settings.keys.shared("decide")
    kind, body = raw_get(raw_session, key, payload, encoding)
    assert kind == "error", body
    error = m.ErrorReply.model_validate(body)
    assert error.code == code, error.message
    assert error.instance == "inproc-a"
    if code in ("non_finite", "invalid_request", "duplicate_id", "type_out_of_range"):
        assert error.entity is not None
    assert raw_get(raw_session, key, good_request())[0] == "ok"


def test_oversized_frame_and_broken_frames_payload(service, raw_session):
    key = service.settings.keys.shared("perceive")
    kind, body = raw_get(raw_session, key, _oversized_frame(), FRAMES_ENCODING)
    assert (kind, body["code"]) == ("error", "image_too_large")
    kind, body = raw_get(raw_session, key, b"PGF1\x00", FRAMES_ENCODING)
    assert (kind, body["code"]) == ("error", "malformed_json")
    assert raw_get(raw_session, service.settings.keys.shared("decide"), good_request())[0] == "ok"


def test_rgbd_perceive_and_decide(service, marker_perception):
    goal, current = flat_scene()
    with client_for(service) as client:
        perceived = client.perceive(render_markers(goal))
        assert perceived.plugin == "MarkerPerception" and len(perceived.scene.entities) == 3
        for seen, truth in zip(
            sorted(perceived.scene.entities, key=lambda e: e.position), goal.entities, strict=True
        ):
            assert seen.type == truth.type
            assert max(abs(a - b) for a, b in zip(seen.position, truth.position, strict=True)) < 2e-3

        from_frames = client.decide(goal=render_markers(goal), current=render_markers(current))
        from_graphs = client.decide(goal=perceived.scene, current=current)
    assert from_frames.status == from_graphs.status == "ok"
    assert from_frames.goal is not None and from_frames.goal.id.startswith("goal/")
    assert from_frames.object is not None and from_frames.object.type == from_frames.goal.type
    assert from_frames.timings_ms.perceive > 0
    assert marker_perception.calls == 3


def test_no_perception_plugin(service_factory):
    bare = service_factory(instance="bare")
    goal, current = flat_scene()
    with client_for(bare) as client, pytest.raises(PickgraphError) as caught:
        client.decide(goal=render_markers(goal), current=current)
    assert caught.value.code == "no_perception_plugin"
    assert caught.value.field == "goal"


def test_perception_failure_is_reported(service_factory):
    class Broken:
        def perceive(self, frame):
            raise RuntimeError("lens cap on")

    broken = service_factory(perception=Broken(), instance="broken")
    goal, _ = flat_scene()
    with client_for(broken) as client, pytest.raises(PickgraphError) as caught:
        client.perceive(render_markers(goal))
    assert caught.value.code == "perception_failed" and "lens cap on" in caught.value.message


def test_cubes_on_an_edge_long_quaternions_and_empty_goal_sets_get_their_own_answers(service):
    goal, current = flat_scene()
    scene = [*current.entities, *(e.model_copy(update={"kind": "goal"}) for e in goal.entities)]
    on_edge = scene[0].model_copy(update={"orientation": (0.9239, 0.3827, 0.0, 0.0)})
    too_long = scene[0].model_copy(update={"orientation": (2.0, 0.0, 0.0, 0.0)})
    near_unit = scene[0].model_copy(update={"orientation": (1.004, 0.0, 0.0, 0.0)})
    with client_for(service) as client:
        for cube, code in ((on_edge, "tilted"), (too_long, "bad_orientation")):
            with pytest.raises(PickgraphError) as caught:
                client.decide(m.SceneGraph(entities=[cube, *scene[1:]]))
            assert (caught.value.code, caught.value.entity) == (code, "o0")
        assert client.decide(m.SceneGraph(entities=[near_unit, *scene[1:]])).status == "ok"
        assert client.decide(current).status == "no_goals"
        assert client.decide(goal=goal, current=goal).status == "done"


@pytest.mark.parametrize(
    ("position", "orientation", "code"),
    [
        ((0.5, 0.0, 1.41), (1.0, 0.0, 0.0, 0.0), "floating"),  # 1.2 m above the table
        ((0.5, 0.0, 0.15), (1.0, 0.0, 0.0, 0.0), "interpenetrating"),  # inside the table top
        ((0.5, 0.0, 0.21), (0.9239, 0.3827, 0.0, 0.0), "tilted"),  # 45° about x: on an edge
        ((0.5, 0.9, 0.21), (1.0, 0.0, 0.0, 0.0), "outside_workspace"),  # off the table
    ],
)
def test_what_perception_returns_is_checked_like_a_scene(service_factory, position, orientation, code):
    class Impossible:
        def perceive(self, frame):
            cubes = [m.EntityMsg(id="c0", kind="object", type=0, position=(0.4, 0.0, 0.21))]
            cubes.append(
                m.EntityMsg(id="c1", kind="object", type=0, position=position, orientation=orientation)
            )
            return m.SceneGraph(entities=cubes)

    impossible = service_factory(perception=Impossible(), instance="impossible")
    goal, current = flat_scene()
    with client_for(impossible) as client:
        with pytest.raises(PickgraphError) as caught:
            client.perceive(render_markers(goal))
        assert (caught.value.code, caught.value.entity, caught.value.field) == (code, "c1", "frame")
        with pytest.raises(PickgraphError) as caught:
            client.decide(goal=render_markers(goal), current=current)
        assert (caught.value.code, caught.value.field) == (code, "goal")
        assert "Impossible" in caught.value.message or "perception plugin" in caught.value.message


def _concurrent_decides(service, count: int, timeout: float = 10.0) -> list[object]:
    """``count`` gets fired at once from one session: replies or PickgraphErrors, in order."""
    results: list[object] = [None] * count
    start = threading.Barrier(count)
    with client_for(service, timeout=timeout, retries=0, wait=timeout) as client:
        client.decide(example_scene())  # connected and warm

        def one(k: int) -> None:
            start.wait()
            try:
                results[k] = client.decide(example_scene())
            except PickgraphError as exc:
                results[k] = exc

        threads = [threading.Thread(target=one, args=(k,)) for k in range(count)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout + 5)
    return results


def test_concurrent_requests_share_forward_passes(service):
    results = _concurrent_decides(service, 16)
    assert all(isinstance(r, m.DecideReply) for r in results), results
    assert max(r.batch_size for r in results) > 1  # type: ignore[union-attr]
    assert service.stats.batches()["max_size"] > 1


class SlowPlanner:
    """The real planner, 0.2 s slower per batch: a queue that fills."""

    def __init__(self, planner):
        self._planner = planner

    def __getattr__(self, name):
        return getattr(self._planner, name)

    def decide_batch(self, scenes, *args, **kwargs):
        time.sleep(0.2)
        return self._planner.decide_batch(scenes, *args, **kwargs)


def test_full_queue_is_refused_not_hung(service_factory, planner):
    slow = service_factory(planner_override=SlowPlanner(planner), queue_size=2, max_batch=1, instance="slow")
    started = time.monotonic()
    results = _concurrent_decides(slow, 12)
    codes = [r.code if isinstance(r, PickgraphError) else "ok" for r in results]
    assert "overloaded" in codes and "ok" in codes, codes
    assert set(codes) <= {"ok", "overloaded"}
    assert time.monotonic() - started < 8.0


def test_a_bad_scene_in_a_batch_fails_alone(service, raw_session):
    key = service.settings.keys.shared("decide")
    bad = BAD_INPUTS["goals_exceed_objects"][0]
    results: list[tuple[str, dict]] = [("", {})] * 12
    start = threading.Barrier(12)

    def one(k: int) -> None:
        start.wait()
        results[k] = raw_get(raw_session, key, bad if k % 2 else good_request())

    threads = [threading.Thread(target=one, args=(k,)) for k in range(12)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(20)
    for k, (kind, body) in enumerate(results):
        assert (kind, body.get("code")) == (("error", "goals_exceed_objects") if k % 2 else ("ok", None)), (
            body
        )
