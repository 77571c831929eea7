"""The wire protocol: messages, error codes, the frames layout, and the committed JSON schemas."""

from __future__ import annotations

import json
import re
import struct
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from pickgraph.proto import messages as m
from pickgraph.proto.codec import decode_request
from pickgraph.proto.errors import ProtocolError, decode_json
from pickgraph.proto.export_schemas import MESSAGES as EXPORTED
from pickgraph.proto.export_schemas import SCHEMA_DIR, schemas
from pickgraph.proto.frames import MAGIC, FrameWriter, RgbdFrame, decode_frames
from pickgraph.proto.transport import FRAMES_ENCODING, Keys

CAMERA = m.CameraInfo(
    intrinsics=m.Intrinsics(fx=500.0, fy=500.0, cx=32.0, cy=24.0), pose=m.Pose(position=(0.5, 0.0, 0.8))
)


def entity(i: int, kind: str = "object", **overrides) -> dict:
    return {"id": f"e{i}", "kind": kind, "type": 0, "position": [0.4, 0.0, 0.21 + 0.02 * i], **overrides}


def decide(entities: list[dict], **fields) -> bytes:
    return json.dumps({"scene": {"entities": entities}, **fields}).encode()


def code_of(payload: bytes) -> ProtocolError:
    with pytest.raises(ProtocolError) as caught:
        decode_json(m.DecideRequest, payload)
    return caught.value


def test_schemas_match_the_models():
    written = {p.name: p.read_text() for p in SCHEMA_DIR.glob("*.json")}
    assert written == schemas(), "proto/schemas drifted: run python -m pickgraph.proto.export_schemas"


@pytest.mark.parametrize("model", EXPORTED, ids=lambda model: model.__name__)
def test_every_exported_message_refuses_an_unknown_field(model):
    with pytest.raises(ValidationError) as caught:
        model.model_validate({"surprise": 1})
    refused = [e["loc"] for e in caught.value.errors() if e["type"] == "extra_forbidden"]
    assert refused == [("surprise",)]


@pytest.mark.parametrize("model", m.MESSAGES, ids=lambda model: model.__name__)
def test_every_message_refuses_another_protocol(model):
    with pytest.raises(ValidationError) as caught:
        model.model_validate({"protocol": "pickgraph/2"})
    assert ("protocol",) in [e["loc"] for e in caught.value.errors()]


def test_an_unknown_top_level_field_is_refused_by_name():
    error = code_of(decide([entity(0), entity(1, "goal")], surprise=1))
    assert (error.code, error.field) == ("invalid_request", "surprise")


def test_a_good_request_parses():
    request = decode_json(m.DecideRequest, decide([entity(0), entity(1, "goal")], options={"guard": False}))
    assert request.scene is not None and len(request.scene.entities) == 2
    assert request.options.guard is False and request.protocol == "pickgraph/1"


@pytest.mark.parametrize(
    ("payload", "code", "field", "entity_id"),
    [
        (b"{not json", "malformed_json", None, None),
        (b"\xff\xfe", "malformed_json", None, None),
        (b"[1, 2]", "invalid_request", None, None),
        (decide([entity(0, type="red")]), "invalid_request", "scene.entities.0.type", "e0"),
        (decide([entity(0, position=[0.1, 0.2])]), "invalid_request", "scene.entities.0.position.2", "e0"),
        (decide([entity(0, colour="red")]), "invalid_request", "scene.entities.0.colour", "e0"),
        (
            decide([entity(0, position=[float("nan"), 0.0, 0.0])]),
            "non_finite",
            "scene.entities.0.position.0",
            "e0",
        ),
        (decide([entity(0, orientation=[1.0, 0.0, float("inf"), 0.0])]), "non_finite", None, "e0"),
        (decide([entity(i) for i in range(m.MAX_ENTITIES + 1)]), "too_many_entities", "scene.entities", None),
        (
            decide([entity(0)], protocol="pickgraph/2", future_field=1),
            "unsupported_protocol",
            "protocol",
            None,
        ),
        (b'{"options": {}}', "invalid_request", None, None),
        (
            b'{"scene": {"entities": []}, "goal": {"entities": []}, "current": {"entities": []}}',
            "invalid_request",
            None,
            None,
        ),
    ],
)
def test_bad_requests_get_their_code(payload, code, field, entity_id):
    error = code_of(payload)
    assert error.code == code, error.message
    if field is not None:
        assert error.field == field
    assert error.entity == entity_id
    assert m.ErrorReply.model_validate_json(error.reply().model_dump_json()).code == code


PROTOCOL_MD = Path(m.__file__).with_name("PROTOCOL.md").read_text()


def _amount(text: str) -> int:
    """A size as PROTOCOL.md writes it: ``256``, ``8 294 400``, ``1 KiB``, ``128 MiB + 64 KiB``."""
    units = {None: 1, "KiB": 1 << 10, "MiB": 1 << 20}
    total = 0
    for part in text.split("+"):
        number, unit = re.fullmatch(r"\s*([\d ]+?)\s*(KiB|MiB)?\s*", part).groups()
        total += int(number.replace(" ", "")) * units[unit]
    return total


def test_protocol_md_states_the_limits_of_proto():
    from pickgraph.service.settings import TRANSPORT_MAX_MESSAGE_BYTES

    section = PROTOCOL_MD.split("## Limits", 1)[1].split("\n## ", 1)[0]
    table = {
        cells[0]: cells[1]
        for line in section.splitlines()
        if line.startswith("|") and not line.startswith("|--")
        for cells in [[cell.strip() for cell in line.strip("|").split("|")]]
    }
    stated = {
        "entities per scene graph": [_amount(table["entities per scene graph"])],
        "entity id": [_amount(table["entity id"].removeprefix("1–").removesuffix(" characters"))],
        "JSON payload": [_amount(table["JSON payload"])],
        "frames payload": [_amount(table["frames payload"])],
        "model push": [_amount(table["model push"])],
        "any zenoh message": [_amount(table["any zenoh message"])],
        "attachment (the deadline)": [_amount(table["attachment (the deadline)"])],
        "frame side / pixels": [_amount(part) for part in table["frame side / pixels"].split("/")],
    }
    assert stated == {
        "entities per scene graph": [m.MAX_ENTITIES],
        "entity id": [m.MAX_ID_CHARS],
        "JSON payload": [m.MAX_JSON_BYTES],
        "frames payload": [m.MAX_FRAMES_BYTES],
        "model push": [m.MAX_MODEL_BYTES],
        "any zenoh message": [TRANSPORT_MAX_MESSAGE_BYTES],
        "attachment (the deadline)": [m.MAX_ATTACHMENT_BYTES],
        "frame side / pixels": [m.MAX_IMAGE_SIDE, m.MAX_IMAGE_PIXELS],
    }
    example = re.search(r'"limits": (\{[^}]*\})', PROTOCOL_MD.split("### InfoReply", 1)[1])
    assert example is not None and json.loads(example.group(1)) == m.REPORTED_LIMITS


def test_payload_limit():
    assert code_of(b" " * (m.MAX_JSON_BYTES + 1)).code == "payload_too_large"


def test_image_limit_in_the_header():
    blob = {"offset": 0, "length": 0}
    frame = {"width": 4096, "height": 4096, "camera": CAMERA.model_dump(), "colour": blob, "depth": blob}
    payload = json.dumps({"goal": frame, "current": {"entities": []}}).encode()
    assert code_of(payload).code == "image_too_large"


def test_unknown_encoding():
    with pytest.raises(ProtocolError) as caught:
        decode_request(m.DecideRequest, decide([]), "image/png")
    assert caught.value.code == "unsupported_encoding"


def _frame(depth_dtype=np.uint16, height=48, width=64) -> RgbdFrame:
    rng = np.random.default_rng(0)
    colour = rng.integers(0, 255, (height, width, 3), dtype=np.uint8)
    depth = rng.integers(0, 5000, (height, width)).astype(depth_dtype)
    return RgbdFrame(colour, depth, CAMERA, 0.001 if depth_dtype == np.uint16 else 1.0)


@pytest.mark.parametrize("depth_dtype", [np.uint16, np.float32])
def test_frames_round_trip_byte_layout(depth_dtype):
    frame = _frame(depth_dtype, height=7, width=5)  # odd sizes: the padding has work to do
    writer = FrameWriter()
    header = writer.add(frame)
    payload = writer.encode(m.PerceiveRequest(frame=header, request_id="r1"))
    magic, header_length = struct.unpack_from("<4sI", payload)
    assert magic == MAGIC
    header_json = json.loads(payload[8 : 8 + header_length])
    assert header_json["frame"]["depth_format"] == np.dtype(depth_dtype).name
    data_start = 8 + header_length + (-(8 + header_length) % 8)
    depth_ref = header_json["frame"]["depth"]
    assert depth_ref["offset"] % 8 == 0
    raw_depth = payload[
        data_start + depth_ref["offset"] : data_start + depth_ref["offset"] + depth_ref["length"]
    ]
    assert np.array_equal(
        np.frombuffer(raw_depth, np.dtype(depth_dtype).newbyteorder("<")).reshape(7, 5), frame.depth
    )

    message, frames = decode_frames(m.PerceiveRequest, payload)
    decoded = frames.frame(message.frame)
    assert message.request_id == "r1"
    assert np.array_equal(decoded.colour, frame.colour) and np.array_equal(decoded.depth, frame.depth)
    assert decoded.camera == CAMERA


def test_decide_with_two_frames():
    writer = FrameWriter()
    goal, current = _frame(), _frame(np.float32)
    request = m.DecideRequest(goal=writer.add(goal), current=writer.add(current))
    message, frames = decode_request(m.DecideRequest, writer.encode(request), FRAMES_ENCODING)
    assert isinstance(message.goal, m.FrameHeader) and isinstance(message.current, m.FrameHeader)
    assert np.array_equal(frames.frame(message.current).depth, current.depth)


def test_depth_in_metres():
    frame = _frame()
    metres = frame.depth_m()
    assert metres.dtype == np.float32
    assert np.allclose(metres[frame.depth > 0], frame.depth[frame.depth > 0] * 0.001)
    assert np.isnan(metres[frame.depth == 0]).all()


def test_broken_frames_payloads():
    writer = FrameWriter()
    header = writer.add(_frame())
    payload = writer.encode(m.PerceiveRequest(frame=header))
    for broken, code in [
        (b"PNG!" + payload[4:], "malformed_json"),
        (payload[:4] + struct.pack("<I", 1 << 30) + payload[8:], "malformed_json"),
        (payload[: len(payload) // 2], "bad_frame"),
    ]:
        with pytest.raises(ProtocolError) as caught:
            message, frames = decode_frames(m.PerceiveRequest, broken)
            frames.frame(message.frame)
        assert caught.value.code == code
    wrong_size = header.model_copy(update={"width": 10})
    message, frames = decode_frames(m.PerceiveRequest, payload)
    with pytest.raises(ProtocolError) as caught:
        frames.frame(wrong_size, "frame")
    assert caught.value.code == "bad_frame" and caught.value.field == "frame.colour"


def test_key_layout():
    keys = Keys("pickgraph", "lab")
    assert keys.shared("decide") == "pickgraph/lab/decide"
    assert keys.instance("arm-1", "info") == "pickgraph/lab/arm-1/info"
    assert keys.instance_of_alive(keys.alive("arm-1")) == "arm-1"
    assert keys.instance_of_alive("pickgraph/other/arm-1/alive") is None
    with pytest.raises(ValueError):
        keys.instance("a/b", "decide")


def test_every_coded_error_is_one_class_with_its_own_line():
    from pickgraph.policy.geometry import SceneError
    from pickgraph.proto.cell import CellError
    from pickgraph.proto.errors import CodedError
    from pickgraph.proto.motion import MotionRefusal
    from pickgraph.proto.plugins import ViewsDisagree

    errors = [
        (ProtocolError("bad_depth", "no depth", "frame.depth"), "no depth (bad_depth)"),
        (SceneError("overlap", "two cubes at one place", "e1"), "two cubes at one place (overlap)"),
        (CellError("must be positive", "cube_edge_m"), "bad_cell: cube_edge_m: must be positive"),
        (
            MotionRefusal("no_clearance", "a cube is in the way", "e2", "pick"),
            "no_clearance: a cube is in the way",
        ),
        (ViewsDisagree("two tables", ("fixed", "wrist")), "views_disagree: two tables"),
    ]
    for error, line in errors:
        assert isinstance(error, CodedError) and str(error) == line
    fields = [(error.code, error.field, error.entity) for error, _ in errors]
    assert fields == [
        ("bad_depth", "frame.depth", None),
        ("overlap", None, "e1"),
        ("bad_cell", "cube_edge_m", None),
        ("no_clearance", None, "e2"),
        ("views_disagree", None, None),
    ]
