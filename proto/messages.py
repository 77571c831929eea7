"""The planner service's wire messages (protocol ``pickgraph/1``), as pydantic models.

Every top-level message carries ``protocol: "pickgraph/1"`` and refuses unknown fields. Poses follow
``pickgraph.proto.world``: cube centres in the world frame in metres, unit quaternions (w, x, y, z).
Requests and replies are JSON (``application/json``) except when they carry RGB-D frames: then the
JSON message is the header of the binary layout of ``pickgraph.proto.frames``. PROTOCOL.md is the
reference for other languages.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    Discriminator,
    Field,
    StrictInt,
    Tag,
    model_validator,
)
from pydantic_core import PydanticCustomError

from pickgraph.proto.base import WireMessage, WireModel
from pickgraph.proto.codes import ErrorCode

REVISION = 5
"""The compatible revision of ``pickgraph/1`` this code speaks: PROTOCOL.md, "Revisions", lists what
each added. Every addition is optional with a default, so earlier messages parse unchanged."""

# Limits. Each one refused gets its own error code (pickgraph.proto.codes.ErrorCode).
MAX_ENTITIES = 256
"""Entities (objects + goals) in one scene graph: ``too_many_entities``."""
MAX_ID_CHARS = 64
"""An entity id's length: ``invalid_request``."""
MAX_JSON_BYTES = 1 << 20
"""A JSON request (application/json): ``payload_too_large``."""
MAX_FRAMES_BYTES = 128 << 20
"""A request with frames (application/x-pickgraph-frames): ``payload_too_large``."""
MAX_MODEL_BYTES = 64 << 20
"""A model push: ``payload_too_large``."""
MAX_ATTACHMENT_BYTES = 1024
"""A request's zenoh attachment (its deadline): ``invalid_request``."""
QUATERNION_NORM_TOL = 0.01
"""A quaternion whose length is within this of 1 is normalised; farther: ``bad_orientation``."""
TILT_TOL_DEG = 10.0
"""A cube whose nearest face normal is farther than this from vertical rests on an edge: ``tilted``."""
MAX_IMAGE_SIDE = 4096
"""Width or height of one frame: ``image_too_large``."""
MAX_IMAGE_PIXELS = 3840 * 2160
"""Width x height of one frame (4K UHD): ``image_too_large``."""
REPORTED_LIMITS: dict[str, int] = {
    "max_entities": MAX_ENTITIES,
    "max_json_bytes": MAX_JSON_BYTES,
    "max_frames_bytes": MAX_FRAMES_BYTES,
    "max_model_bytes": MAX_MODEL_BYTES,
    "max_image_side": MAX_IMAGE_SIDE,
    "max_image_pixels": MAX_IMAGE_PIXELS,
}
"""The limits an instance reports in ``InfoReply.limits``, by name (PROTOCOL.md's "Limits" table shows
them all; a test reads it back)."""

Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Vec3 = tuple[Finite, Finite, Finite]
QuaternionWXYZ = tuple[Finite, Finite, Finite, Finite]
EntityId = Annotated[str, Field(strict=True, min_length=1, max_length=MAX_ID_CHARS)]


# --- scene graph ---------------------------------------------------------------------------------


class EntityMsg(WireModel):
    """One cube: an object to move or a goal to fill (``kind``), of a ``type`` (0, 1, ...)."""

    id: EntityId
    kind: Literal["object", "goal"]
    type: StrictInt = Field(ge=0, le=1023)
    position: Vec3
    orientation: QuaternionWXYZ = (1.0, 0.0, 0.0, 0.0)
    inferred: bool = Field(
        False,
        description="no view showed this cube: the client inferred it from the goal configuration and "
        "the moves it executed (r2); a decision on it says so",
    )


class SceneGraph(WireMessage):
    """The entities of one instant; the service derives stacks and occupancy from the poses."""

    entities: list[EntityMsg] = Field(max_length=MAX_ENTITIES)
    cube_edge_m: Finite | None = Field(
        None, gt=0.0, le=0.2, description="the edge of every cube (metres); null: the service's cell (r2)"
    )


# --- RGB-D frames --------------------------------------------------------------------------------


class Intrinsics(WireModel):
    """Pinhole intrinsics in pixels (no distortion: undistort before sending)."""

    fx: Finite = Field(gt=0)
    fy: Finite = Field(gt=0)
    cx: Finite
    cy: Finite


class Pose(WireModel):
    position: Vec3
    orientation: QuaternionWXYZ = (1.0, 0.0, 0.0, 0.0)


class CameraInfo(WireModel):
    """The camera of a frame: intrinsics, and its pose in the world (camera-to-world).

    Camera axes are OpenCV's: x right, y down, z forward (the optical axis).
    """

    intrinsics: Intrinsics
    pose: Pose


class BlobRef(WireModel):
    """Where an array lies in the data section of a frames payload (bytes)."""

    offset: StrictInt = Field(ge=0)
    length: StrictInt = Field(ge=0)


class FrameHeader(WireModel):
    """One RGB-D frame's metadata; its arrays follow the JSON header (pickgraph.proto.frames).

    ``colour`` is uint8 [height, width, 3] RGB; ``depth`` is [height, width] little-endian uint16
    (``depth_unit_m`` metres per count, 0.001 for millimetres) or float32 (``depth_unit_m`` = 1 for
    metres); 0 (or NaN in float32) means no measurement. Both row-major, depth registered to colour.
    """

    width: StrictInt = Field(ge=1, le=MAX_IMAGE_SIDE)
    height: StrictInt = Field(ge=1, le=MAX_IMAGE_SIDE)
    camera: CameraInfo | None = Field(
        None, description="intrinsics and world pose; null: those of camera_name in the service's cell"
    )
    camera_name: str | None = Field(
        None, max_length=64, description="the cell's camera that took the frame; names the view in replies"
    )
    link_pose: Pose | None = Field(
        None, description="world pose of a wrist camera's link when the frame was taken (with camera_name)"
    )
    colour_format: Literal["rgb8"] = "rgb8"
    depth_format: Literal["uint16", "float32"] = "uint16"
    depth_unit_m: Finite = Field(0.001, gt=0)
    colour: BlobRef
    depth: BlobRef

    @model_validator(mode="after")
    def _size(self) -> FrameHeader:
        if self.camera is None and self.camera_name is None:
            raise PydanticCustomError("invalid_request", "a frame needs camera or camera_name")
        if self.width * self.height > MAX_IMAGE_PIXELS:
            raise PydanticCustomError(
                "image_too_large",
                "a frame of {width}x{height} has more than {limit} pixels",
                {"width": self.width, "height": self.height, "limit": MAX_IMAGE_PIXELS},
            )
        return self


MAX_VIEWS = 8
"""Frames in one FrameSet."""


class FrameSet(WireModel):
    """Several frames of one instant (a fixed camera and wrist views), fused into one scene graph:
    a cube seen in several is one cube. Added to pickgraph/1 compatibly: a service without it
    refuses the field."""

    frames: list[FrameHeader] = Field(min_length=1, max_length=MAX_VIEWS)


def _source_tag(value: Any) -> str:
    """A scene source is a frame set when it has ``frames``, a frame when it looks like one
    (``width`` or ``colour``), else a graph."""
    if isinstance(value, dict):
        if "frames" in value:
            return "frames"
        return "frame" if "width" in value or "colour" in value else "graph"
    if isinstance(value, FrameSet):
        return "frames"
    return "frame" if isinstance(value, FrameHeader) else "graph"


SceneSource = Annotated[
    Annotated[SceneGraph, Tag("graph")]
    | Annotated[FrameHeader, Tag("frame")]
    | Annotated[FrameSet, Tag("frames")],
    Discriminator(_source_tag),
]


# --- decide --------------------------------------------------------------------------------------


class AvoidMove(WireModel):
    """A move the cell cannot carry out (its motion was refused): the guard chooses another."""

    object: EntityId
    goal: EntityId | None = Field(None, description="null: the object's set-aside")
    target: Vec3 | None = Field(
        None, description="a set-aside's refused table spot: the object may still go to another spot"
    )
    blocker: EntityId | None = Field(
        None, description="the cube the refusal names as in the way: set aside when no other move is left"
    )
    stage: Literal["pick", "place"] = Field(
        "place",
        description="pick (r4): every move of the object is avoided, goal and target ignored (the cell "
        "cannot pick it, or holds it back); place: only this goal, or this table spot",
    )
    reason: str = Field("", max_length=512, description="why, for the decision's correction")


class DecideOptions(WireModel):
    guard: bool | None = Field(
        None, description="check the network's choice against the rules and correct it; null: service default"
    )
    scores: bool = Field(True, description="include every node's score in the reply")
    set_aside: bool = Field(
        True,
        description="the guard may answer a set-aside (r2); false: a client that only places gets "
        "`deadlock` where a set-aside is needed",
    )
    avoid: list[AvoidMove] = Field(
        default_factory=list,
        max_length=MAX_ENTITIES,
        description="moves the cell cannot carry out, e.g. refused no_clearance by its motion plugin (r2)",
    )
    clear_for: list[EntityId] = Field(
        default_factory=list,
        max_length=MAX_ENTITIES,
        description="r4: objects whose refused moves the cell cleared the way for; when every other "
        "move is avoided, one of them is set aside, to be picked anew from the table",
    )
    build_order: Literal["policy", "low_first"] = Field(
        "policy",
        description="low_first (r4): of the placements that keep to the fewest set-asides, one into the "
        "lowest goal (a hand that keeps clear of its neighbours cannot reach down between stacks "
        "built taller); policy: the network's choice",
    )


GOAL_ID_PREFIX = "goal/"
"""In the one-shot form (``goal`` + ``current``) the goal configuration's cubes become goals named
with this prefix: a decision's ``goal.id`` and ``options.avoid``'s goals use it."""


class DecideRequest(WireMessage):
    """Which object to pick and in which goal to place it.

    Either ``scene`` (objects and goals in one graph), or ``goal`` (the goal configuration, shown once:
    its cubes become the goals, ids prefixed with ``goal/``) with ``current`` (the cubes to move: all
    become objects). ``goal`` and ``current`` may each be a scene graph, an RGB-D frame or a FrameSet
    (several frames of one instant).
    """

    scene: SceneGraph | None = None
    goal: SceneSource | None = None
    current: SceneSource | None = None
    options: DecideOptions = Field(default_factory=DecideOptions)
    request_id: str | None = Field(None, max_length=128, description="echoed in the reply")

    @model_validator(mode="after")
    def _one_form(self) -> DecideRequest:
        if (self.scene is None) == (self.goal is None and self.current is None):
            raise PydanticCustomError("invalid_request", "give either scene, or goal and current")
        if self.scene is None and (self.goal is None or self.current is None):
            raise PydanticCustomError("invalid_request", "goal and current go together")
        return self


class ChosenEntity(WireModel):
    id: str
    type: int
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    inferred: bool = Field(False, description="the request flagged this cube inferred, not seen (r2)")


class TargetPose(WireModel):
    """Where the picked object is put: a goal's pose, or a free spot of the table."""

    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]


class Outlook(WireModel):
    """What it takes to finish the task from this scene (guard on)."""

    completable: bool = Field(description="placements and set-asides can fill every goal")
    direct: bool = Field(description="placements alone can (no set-aside needed)")
    set_asides: int = Field(
        ge=0, description="the fewest set-asides needed when exact, else those of a plan found greedily"
    )
    lower_bound: int = Field(ge=0, description="no plan needs fewer set-asides (proved)")
    exact: bool = Field(description="set_asides is the optimum (the search finished within its budget)")


class DecideTimings(WireModel):
    """Milliseconds: waiting in the queue, parsing and checking, perception, the batched forward pass,
    and from arrival to the reply."""

    queue: float = 0.0
    parse: float = 0.0
    perceive: float = 0.0
    policy: float = 0.0
    total: float = 0.0


class DecideReply(WireMessage):
    """``ok``: pick ``object`` and, by ``action``, place it in ``goal`` or set it aside on the table
    (``goal`` null); either way ``target`` is the pose to put it at. ``done``: every goal is filled;
    ``deadlock``: no move can finish the task; ``no_goals`` (r5): the scene has no goal to fill (a
    goal configuration sent as the current scene, most likely). ``corrected``: the guard replaced
    the network's choice (``correction`` says why; every set-aside is one). ``outlook``: the
    set-asides the task needs."""

    status: Literal["ok", "done", "deadlock", "no_goals"]
    action: Literal["place", "set_aside"] | None = Field(None, description="with status ok (r2)")
    object: ChosenEntity | None = None
    goal: ChosenEntity | None = None
    target: TargetPose | None = Field(None, description="where to put the object (r2)")
    outlook: Outlook | None = Field(None, description="null when the guard is off (r2)")
    object_scores: dict[str, Finite] = Field(default_factory=dict)
    goal_scores: dict[str, Finite] = Field(default_factory=dict)
    corrected: bool = False
    correction: str | None = None
    model_id: str
    instance: str
    batch_size: int = Field(1, description="requests answered by the same forward pass")
    request_id: str | None = None
    timings_ms: DecideTimings = Field(default_factory=DecideTimings)


# --- perceive ------------------------------------------------------------------------------------


class PerceiveRequest(WireMessage):
    """Turn one RGB-D frame, or a set of frames of one instant, into a scene graph (how a client
    memorises a goal configuration)."""

    frame: FrameHeader | None = None
    frames: FrameSet | None = None
    request_id: str | None = Field(None, max_length=128)

    @model_validator(mode="after")
    def _one_source(self) -> PerceiveRequest:
        if (self.frame is None) == (self.frames is None):
            raise PydanticCustomError("invalid_request", "give either frame or frames")
        return self


class PerceiveTimings(WireModel):
    queue: float = 0.0
    decode: float = 0.0
    perceive: float = 0.0
    total: float = 0.0


class PerceiveReply(WireMessage):
    scene: SceneGraph
    plugin: str
    instance: str
    request_id: str | None = None
    timings_ms: PerceiveTimings = Field(default_factory=PerceiveTimings)
    views: dict[str, list[str]] | None = Field(
        None, description="for frames: entity id -> the views (camera_name, else frames.N) that saw it"
    )


# --- model roll-out --------------------------------------------------------------------------------


def model_files(path: str | Path) -> tuple[Path, Path]:
    """A model on disk: ``<stem>.safetensors`` (weights) and ``<stem>.json`` (card); ``path`` is the
    stem or either file."""
    path = Path(path)
    stem = path.with_suffix("") if path.suffix in (".safetensors", ".json") else path
    return stem.with_suffix(".safetensors"), stem.with_suffix(".json")


class ModelPush(WireMessage):
    """A new model for one instance (``<ns>/<fleet>/<instance>/model``), sent as a frames payload:
    this header, then the safetensors weights as one blob. ``card`` is the model's JSON card, whose
    ``sha256`` must be that of the weights. The instance swaps models between two batches."""

    card: dict[str, Any]
    weights: BlobRef


class ModelRollback(WireMessage):
    """Go back to the model before the current one (``<ns>/<fleet>/<instance>/model``, JSON)."""

    rollback: Literal[True] = True


class ModelReply(WireMessage):
    model_id: str
    previous_model_id: str
    instance: str
    load_ms: float


# --- info and errors -----------------------------------------------------------------------------


class LatencyStats(WireModel):
    """Milliseconds from arrival to reply, over the most recent requests (``count`` of them)."""

    count: int
    p50: float
    p90: float
    p99: float
    max: float


class InfoReply(WireMessage):
    instance: str
    fleet: str
    version: str
    protocol_revision: int = Field(REVISION, description="the additions to pickgraph/1 it speaks")
    model_id: str
    model_card: dict[str, Any]
    n_types: int
    guard_default: bool
    perception: str | None = Field(description="the perception plugin in use, or null")
    perception_available: list[str] = Field(description="perception plugins installed")
    keys: dict[str, str] = Field(description="the key expressions this instance answers")
    limits: dict[str, int]
    batching: dict[str, float]
    uptime_s: float
    requests: dict[str, int] = Field(description="requests received, per endpoint")
    errors: dict[str, int] = Field(description="error replies, per code")
    latency_ms: dict[str, LatencyStats] = Field(description="per endpoint")
    batches: dict[str, float] = Field(description="count, mean_size, max_size of decide batches")


class ErrorReply(WireMessage):
    """Sent as a zenoh error reply. ``code`` is stable (clients switch on it); ``message`` is for
    people; ``field`` is the dotted path of the offending field, ``entity`` the offending entity id;
    ``instance`` the instance that refused (a client retries ``overloaded`` and ``shutting_down`` on
    another one)."""

    code: ErrorCode
    message: str
    field: str | None = None
    entity: str | None = None
    instance: str | None = None


MESSAGES: tuple[type[BaseModel], ...] = (
    SceneGraph,
    FrameHeader,
    DecideRequest,
    DecideReply,
    PerceiveRequest,
    PerceiveReply,
    ModelPush,
    ModelRollback,
    ModelReply,
    InfoReply,
    ErrorReply,
)
"""Every top-level message and the frame header, in the order PROTOCOL.md lists them."""
