"""Errors with stable codes (``CodedError``), the protocol's refusal of a request (``ProtocolError``),
and the JSON decoding that produces it."""

from __future__ import annotations

import json
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from pickgraph.proto.codes import ERROR_CODES
from pickgraph.proto.messages import MAX_JSON_BYTES, ErrorReply

M = TypeVar("M", bound=BaseModel)


class CodedError(Exception):
    """An error a program can tell apart by its stable ``code`` (an ``ErrorCode`` or a motion
    ``FailureCode``): ``message`` is one line for people, ``field`` the dotted path of the offending
    field and ``entity`` the id of the offending entity, where known. Catch this class, never an
    attribute ``code`` of any exception."""

    def __init__(self, code: str, message: str, field: str | None = None, entity: str | None = None):
        self.code = code
        self.message = message
        self.field = field
        self.entity = entity
        super().__init__(self.describe())

    def describe(self) -> str:
        """The error as ``str()`` shows it: the message, then the code."""
        return f"{self.message} ({self.code})"


class ProtocolError(CodedError, ValueError):
    """A request refused before planning; ``reply()`` is its wire form."""

    def reply(self, instance: str | None = None) -> ErrorReply:
        return ErrorReply(
            code=self.code,  # type: ignore[arg-type]
            message=self.message,
            field=self.field,
            entity=self.entity,
            instance=instance,
        )


# The first error of the highest-ranked kind names the request's code: a message of an unknown protocol
# version is refused as such even if its fields are unknown too.
_RANK = ("malformed_json", "unsupported_protocol", "too_many_entities", "image_too_large", "non_finite")


def _code_of(error: Any) -> str:
    kind, loc = error["type"], error["loc"]
    if kind == "json_invalid" or kind == "json_type":
        return "malformed_json"
    if loc and loc[-1] == "protocol":
        return "unsupported_protocol"
    if kind == "too_long" and loc and loc[-1] == "entities":
        return "too_many_entities"
    if kind == "finite_number":
        return "non_finite"
    # A frame's bounds have the codes of the checks on its arrays (pickgraph.proto.frames).
    if kind == "greater_than" and "intrinsics" in loc:
        return "bad_intrinsics"
    if kind == "greater_than" and loc and loc[-1] == "depth_unit_m":
        return "bad_depth"
    if kind == "less_than_equal" and loc and loc[-1] in ("width", "height"):
        return "image_too_large"
    return kind if kind in ERROR_CODES else "invalid_request"


def _entity_at(raw: Any, loc: tuple[Any, ...]) -> str | None:
    """The id of the entity an error location points into, read from the raw JSON."""
    node = raw
    entity = None
    for step in loc:
        try:
            node = node[step]
        except (KeyError, IndexError, TypeError):
            return entity
        if isinstance(node, dict) and isinstance(node.get("id"), str) and "kind" in node:
            entity = node["id"]
    return entity


def from_validation_error(exc: ValidationError, raw_json: bytes | str | None = None) -> ProtocolError:
    errors = exc.errors(include_url=False)
    codes = [_code_of(e) for e in errors]
    ranked = sorted(
        range(len(errors)), key=lambda i: _RANK.index(codes[i]) if codes[i] in _RANK else len(_RANK)
    )
    first = errors[ranked[0]]
    code = codes[ranked[0]]
    # Union members are tagged in locations ("goal", "graph", ...): keep the path readable.
    steps = first["loc"]
    loc = tuple(
        step
        for k, step in enumerate(steps)
        if not (k > 0 and steps[k - 1] in ("goal", "current") and step in ("graph", "frame", "frames"))
    )
    field = ".".join(str(step) for step in loc) or None
    if code == "malformed_json":
        return ProtocolError(code, f"the payload is not valid JSON: {first['msg']}")
    if code == "unsupported_protocol":
        return ProtocolError(code, f"protocol must be 'pickgraph/1', got {first.get('input')!r}", "protocol")
    entity = None
    if raw_json is not None:
        try:
            entity = _entity_at(json.loads(raw_json), tuple(first["loc"]))
        except ValueError:
            entity = None
    message = f"{field}: {first['msg']}" if field else first["msg"]
    return ProtocolError(code, message, field, entity)


def decode_json(model: type[M], payload: bytes, limit: int = MAX_JSON_BYTES) -> M:
    """Parse and check one JSON message, or raise ProtocolError with its code."""
    if len(payload) > limit:
        raise ProtocolError(
            "payload_too_large", f"the payload has {len(payload)} bytes; the limit is {limit}"
        )
    try:
        return model.model_validate_json(payload)
    except ValidationError as exc:
        raise from_validation_error(exc, payload) from None
