"""Wire messages between the planner service and a motion backend (any robot).

Conventions: metres, seconds, radians; world frame; quaternions are (w, x, y, z); cube poses are
cube centres. A ``MotionRequest`` asks for one pick-and-place; the backend answers with a sampled
``JointTrajectory`` or refuses with a ``MotionFailure`` carrying a stable ``code``.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, Field, field_validator, model_validator

from pickgraph.proto.base import WireMessage, WireModel
from pickgraph.proto.errors import CodedError
from pickgraph.proto.messages import Pose, QuaternionWXYZ, SceneGraph, Vec3

# Reasons a backend refuses a request; stable strings clients may switch on.
FailureCode = Literal[
    "unreachable", "joint_limits", "collision", "limits_exceeded", "invalid_request", "no_clearance"
]
"""``no_clearance``: every motion the backend tried passes closer to another cube than it keeps
clear (``MotionFailure.entity`` names the cube most in the way)."""
MotionStage = Literal["pick", "place"]
"""Where a refused motion fails: at ``pick`` no move of the cube can be made (whatever its goal or
table spot); at ``place`` another goal or spot may do."""


class MotionPose(Pose):
    """A pose whose quaternion must be of unit length (rounding aside); it is normalised."""

    @field_validator("orientation")
    @classmethod
    def _unit_quaternion(cls, q: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        norm = math.sqrt(sum(c * c for c in q))
        if not 0.9 < norm < 1.1:  # a unit quaternion with rounding, not an arbitrary 4-vector
            raise ValueError(f"quaternion must be unit length (w, x, y, z), got norm {norm:.3f}")
        w, x, y, z = (c / norm for c in q)
        return (w, x, y, z)


class SpeedScales(WireModel):
    """Fractions of full speed per motion segment: a segment at ``s`` plays ``1 / s`` times slower
    than it could (``s`` of the velocity limits, ``s²`` of the acceleration and ``s³`` of the jerk
    limits).

    Full speed everywhere by default.
    """

    pre_grasp: float = Field(1.0, gt=0.0, le=1.0)
    descend: float = Field(1.0, gt=0.0, le=1.0)
    lift: float = Field(1.0, gt=0.0, le=1.0)
    transfer: float = Field(1.0, gt=0.0, le=1.0)
    descend_place: float = Field(1.0, gt=0.0, le=1.0)
    retreat: float = Field(1.0, gt=0.0, le=1.0)


class MotionRequest(WireMessage):
    """Pick the cube at ``pick`` and put it down at ``place`` (both cube-centre poses).

    ``obstacles`` are the centres of the other cubes in the scene (stacks included); the transfer
    flies high enough to clear the tallest of them, and of ``clearance_z`` if given (a world z
    the held cube's bottom must stay above, e.g. the tallest stack's top). The whole arm keeps
    clear of every obstacle but the picked cube; ``obstacle_orientations`` (their yaws; without
    them a cube counts as the cylinder around it) and ``obstacle_ids`` (named in a refusal), when
    given, run parallel to ``obstacles``. ``place`` may be any free spot on the table (a set-aside).
    """

    pick: MotionPose
    place: MotionPose
    joint_positions: list[float] = Field(min_length=1)
    gripper_width: float = Field(ge=0.0)
    obstacles: list[Vec3] = Field(default_factory=list)
    obstacle_orientations: list[QuaternionWXYZ] = Field(default_factory=list)
    obstacle_ids: list[str] = Field(default_factory=list)
    clearance_z: float | None = None
    base_pose: MotionPose = Field(default_factory=lambda: MotionPose(position=(0.0, 0.0, 0.0)))
    speed: SpeedScales | None = None  # None: the backend's defaults

    @model_validator(mode="after")
    def _parallel_obstacles(self) -> MotionRequest:
        for name in ("obstacle_orientations", "obstacle_ids"):
            given = len(getattr(self, name))
            if given and given != len(self.obstacles):
                raise ValueError(f"{name} has {given} entries for {len(self.obstacles)} obstacles")
        return self

    @classmethod
    def among(
        cls,
        pick: Pose,
        place: Pose,
        joint_positions: list[float],
        cubes: SceneGraph,
        gripper_width: float = 0.08,
    ) -> MotionRequest:
        """Pick at ``pick`` and put at ``place`` with every cube of ``cubes`` (the picked one
        included: the planner leaves out the cube it picks) an obstacle, yaw and id with it."""
        return cls(
            pick=pick.model_dump(),
            place=place.model_dump(),
            joint_positions=joint_positions,
            gripper_width=gripper_width,
            obstacles=[e.position for e in cubes.entities],
            obstacle_orientations=[e.orientation for e in cubes.entities],
            obstacle_ids=[e.id for e in cubes.entities],
        )


class GripperCommand(WireModel):
    """At time ``t`` drive the fingers to ``width``; with ``force`` it is a grasp that squeezes."""

    t: float = Field(ge=0.0)
    width: float = Field(ge=0.0)
    force: float | None = Field(None, gt=0.0)


class Segment(WireModel):
    name: str
    t_start: float
    t_end: float


class JointTrajectory(WireMessage):
    """A time-sampled joint trajectory, one row per sample in ``times``.

    ``tcp_positions``/``tcp_quaternions`` are the fingertip (tool centre point) pose in the world
    frame at each sample, for display and checking without the robot's kinematics.
    """

    joint_names: list[str]
    times: list[float]
    positions: list[list[float]]
    velocities: list[list[float]]
    accelerations: list[list[float]]
    jerks: list[list[float]] = Field(default_factory=list, description="rad/s³ per sample; may be empty")
    gripper: list[GripperCommand]
    segments: list[Segment]
    tcp_positions: list[Vec3]
    tcp_quaternions: list[tuple[float, float, float, float]]

    @property
    def duration(self) -> float:
        return self.times[-1] if self.times else 0.0

    def segment(self, name: str) -> Segment:
        for segment in self.segments:
            if segment.name == name:
                return segment
        raise KeyError(name)


class MotionFailure(WireMessage):
    """The wire form of a refusal: ``code`` is stable, ``message`` is for people."""

    code: FailureCode
    message: str
    entity: str | None = Field(None, description="the cube the refusal is about (id or position), if any")
    stage: MotionStage | None = Field(
        None, description="pick: the cube cannot be picked at all; place: not put there; null: unknown"
    )


class MotionRefusal(CodedError, RuntimeError):
    """Raised by a motion plugin's ``plan`` for a request it will not carry out: a refusal, not a
    bug. The closed loop asks the service for another move (``stage`` says which: ``pick``, none
    of this cube; ``place``, not this goal or spot; None, this move only). Any other exception
    from ``plan`` is a plugin failure that stops the loop.

    Args:
        code: a stable ``FailureCode``.
        message: for people.
        entity: the cube the refusal is about (the one in the way, for ``no_clearance``), if any.
        stage: ``pick``, ``place`` or None.
    """

    code: FailureCode

    def __init__(
        self, code: FailureCode, message: str, entity: str | None = None, stage: MotionStage | None = None
    ) -> None:
        self.stage = stage
        super().__init__(code, message, None, entity)  # no field

    def describe(self) -> str:
        return f"{self.code}: {self.message}"

    def failure(self) -> MotionFailure:
        """The refusal's wire form."""
        return MotionFailure(code=self.code, message=self.message, entity=self.entity, stage=self.stage)


class ExecutionReport(WireMessage):
    """What a cell did with a trajectory: which cube it carried from where to where, and which
    other cubes it moved (``knocked``: a run that touched them says so)."""

    carried: str | None = Field(None, description="id of the cube that was picked up, if any")
    knocked: list[str] = Field(
        default_factory=list, description="ids of the cubes that moved without being picked"
    )
    released_at: Vec3 | None = Field(None, description="where the carried cube came to rest")
    duration_s: float = Field(0.0, ge=0.0)
    message: str = ""


MESSAGES: tuple[type[BaseModel], ...] = (MotionRequest, JointTrajectory, MotionFailure, ExecutionReport)
"""The messages between a planner and a robot backend, for the JSON Schema export."""
