"""Decoding a request from its zenoh payload and encoding, whatever the encoding."""

from __future__ import annotations

from typing import TypeVar

from pydantic import BaseModel

from pickgraph.proto.errors import ProtocolError, decode_json
from pickgraph.proto.frames import FramesPayload, decode_frames
from pickgraph.proto.transport import FRAMES_ENCODING, JSON_ENCODING

M = TypeVar("M", bound=BaseModel)


def base_encoding(encoding: str | None) -> str:
    """``application/json;charset=utf-8`` -> ``application/json``; no encoding counts as JSON."""
    return (encoding or JSON_ENCODING).split(";", 1)[0].strip() or JSON_ENCODING


def decode_request(model: type[M], payload: bytes, encoding: str | None) -> tuple[M, FramesPayload | None]:
    """The message, and the frames' data section when the payload carries frames."""
    kind = base_encoding(encoding)
    if kind == FRAMES_ENCODING:
        return decode_frames(model, payload)
    # zenoh's generic encodings (zenoh/bytes, text/plain...) are accepted as JSON text.
    if kind in (JSON_ENCODING, "zenoh/bytes", "zenoh/string", "text/plain", "text/json"):
        return decode_json(model, payload), None
    raise ProtocolError(
        "unsupported_encoding", f"encoding {kind!r}; use {JSON_ENCODING} or {FRAMES_ENCODING}", "encoding"
    )
