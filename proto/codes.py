"""The stable error codes of a refused request: a client switches on them (PROTOCOL.md, "Error codes")."""

from __future__ import annotations

from typing import Literal

ErrorCode = Literal[
    "malformed_json",  # not UTF-8 JSON, or a frames payload whose layout is broken
    "invalid_request",  # valid JSON of the wrong shape: missing/extra fields, wrong types
    "unsupported_protocol",  # a protocol other than pickgraph/1
    "unsupported_encoding",  # a zenoh encoding the endpoint does not take
    "payload_too_large",
    "too_many_entities",
    "image_too_large",
    "bad_frame",  # frame header inconsistent with its arrays, or a frame sent as plain JSON
    "bad_depth",  # depth that cannot show a table scene: out of range, in the wrong unit, or no valid pixel
    "bad_intrinsics",  # a focal length that is not positive, or a principal point outside the picture
    "non_finite",  # NaN or infinity in a pose
    "duplicate_id",  # the rest are the policy's scene checks (pickgraph.policy.geometry)
    "bad_orientation",  # a zero quaternion, or one off unit length by more than messages.QUATERNION_NORM_TOL
    "tilted",  # a cube that does not rest on a face (tilted beyond TILT_TOL_DEG, messages)
    "type_out_of_range",
    "count_mismatch",
    "goals_exceed_objects",  # a type with more goals than objects to fill them
    "overlap",
    "interpenetrating",  # two cubes of one kind whose volumes overlap
    "floating",  # a cube neither on the table nor resting on cubes of its kind
    "outside_workspace",  # a goal outside the cell's workspace, or an object off the table
    "bad_cube_edge",  # a cube edge that is not a positive length
    "no_free_spot",  # a set-aside was needed, but no spot of the table is free
    "no_perception_plugin",
    "perception_failed",
    "views_disagree",  # frames of one instant that cannot show one scene (FrameSet)
    "missing_link_pose",  # a frame of a wrist camera named by camera_name, without its link's pose
    "unknown_camera",  # a camera_name that the service's cell description does not have
    "bad_model",  # a pushed model whose weights do not match its card, or do not load
    "not_accepted",  # a model pushed to an instance started without --accept-models
    "wildcard_key",  # a model push or rollback not addressed to one instance by its own key
    "incompatible_model",  # a pushed model of other types or another feature layout than the serving one
    "no_previous_model",  # a rollback on an instance that has no model to go back to
    "expired",  # the request's deadline passed before it was worked on
    "overloaded",  # the service's queue is full: retry later or on another instance
    "shutting_down",
    "internal",
]
ERROR_CODES: tuple[str, ...] = ErrorCode.__args__  # type: ignore[attr-defined]
