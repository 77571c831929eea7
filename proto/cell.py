"""The description of one robot cell: cube edge, table, workspace, the type palette and the cameras.

One file a user writes for their cell (JSON or TOML; ``load_cell``), read by every component
(service, perception, motion and sim plugins) so that none keeps its own copy of these numbers.
``CellDescription.default()`` is the world of ``pickgraph.proto.world`` with a fixed camera in
front of the workspace and a wrist camera on the Panda's hand. Its JSON Schema is
``proto/schemas/CellDescription.json``.

Cameras follow OpenCV's pinhole model and axes (x right, y down, z forward). A fixed camera has a
``pose`` (camera-to-world); a wrist camera names the link it is screwed to (``mount_link``) and its
``mount_pose`` in that link's frame (camera-to-link): its world pose is the link's pose times it.
"""

from __future__ import annotations

import colorsys
import json
import math
import tomllib
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import ConfigDict, Field, ValidationError, model_validator
from pydantic_core import PydanticCustomError

from pickgraph.proto.base import WireModel
from pickgraph.proto.errors import CodedError
from pickgraph.proto.geometry import matrix_to_quaternion, quaternion_to_matrix
from pickgraph.proto.messages import MAX_IMAGE_SIDE, CameraInfo, Intrinsics, Pose
from pickgraph.proto.world import (
    CUBE_EDGE_M,
    TABLE_RGB,
    TABLE_X_M,
    TABLE_Y_M,
    TABLE_Z_M,
    TYPE_COLOURS_RGB,
    WORKSPACE_X_M,
    WORKSPACE_Y_M,
)

CELL_FORMAT: Literal["pickgraph-cell/1"] = "pickgraph-cell/1"

TYPE_NAMES = ("red", "green", "blue", "yellow", "magenta", "cyan", "orange", "violet")
"""Names of ``TYPE_COLOURS_RGB``, in order."""

MIN_HUE_GAP_DEG = 16.0
"""Two palette colours closer in hue than this are one colour: perception tells types apart by hue
and accepts a pixel within half the gap to its nearest palette colour."""

MIN_SATURATION = 0.45
"""A palette colour less saturated than this (HSV, 0..1) looks like the grey table under coloured light."""

HAND_LINK = "panda_hand"
"""The Panda's hand link, as the SAPIEN cell's URDF names it (z along the fingers)."""


class CellError(CodedError, ValueError):
    """A cell description refused: ``code`` is stable (``bad_cell``), ``field`` the dotted path of
    the offending field. The message is one line."""

    def __init__(self, message: str, field: str | None = None, code: str = "bad_cell"):
        super().__init__(code, message, field)

    def describe(self) -> str:
        return f"{self.code}: {self.field + ': ' if self.field else ''}{self.message}"


def _refusal(field: str, message: str) -> PydanticCustomError:
    """A validator's refusal; ``field`` is relative to the model that raises it."""
    return PydanticCustomError("bad_cell", "{message}", {"message": message, "field": field})


def hue_deg(rgb: tuple[int, int, int]) -> float:
    """HSV hue of an sRGB colour, degrees in [0, 360)."""
    h, _, _ = colorsys.rgb_to_hsv(*(c / 255.0 for c in rgb))
    return h * 360.0


def hue_gap_deg(a: float, b: float) -> float:
    """Distance between two hues on the colour circle, degrees in [0, 180]."""
    return abs((a - b + 180.0) % 360.0 - 180.0)


class TypeColour(WireModel):
    """One cube type: a name (what a person calls it) and its colour under white light (sRGB)."""

    model_config = ConfigDict(frozen=True)

    name: str = Field(min_length=1, max_length=32)
    rgb: tuple[int, int, int]

    @model_validator(mode="after")
    def _vivid(self) -> TypeColour:
        if any(not 0 <= c <= 255 for c in self.rgb):
            raise _refusal("rgb", f"components must be 0..255, got {self.rgb}")
        _, saturation, _ = colorsys.rgb_to_hsv(*(c / 255.0 for c in self.rgb))
        if saturation < MIN_SATURATION:
            raise _refusal(
                "rgb",
                f"{self.name} {self.rgb} has saturation {saturation:.2f} < {MIN_SATURATION}: "
                "it cannot be told from the table",
            )
        return self

    @property
    def hue_deg(self) -> float:
        return hue_deg(self.rgb)


def look_at(position: tuple[float, float, float], target: tuple[float, float, float]) -> Pose:
    """The camera-to-world pose of a camera at ``position`` whose optical axis points at ``target``
    (image x stays horizontal)."""
    forward = np.subtract(target, position).astype(float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward], axis=1)  # columns: camera axes in the world
    quaternion = tuple(matrix_to_quaternion(rotation).tolist())
    return Pose(position=position, orientation=quaternion)  # type: ignore[arg-type]


def pose_matrix(pose: Pose) -> np.ndarray:
    """The 4x4 homogeneous matrix of a pose."""
    out = np.eye(4)
    out[:3, :3] = quaternion_to_matrix(pose.orientation)
    out[:3, 3] = pose.position
    return out


def matrix_pose(matrix: np.ndarray) -> Pose:
    """The pose of a 4x4 homogeneous matrix."""
    quaternion = tuple(float(q) for q in matrix_to_quaternion(matrix[:3, :3]))
    position = tuple(float(p) for p in matrix[:3, 3])
    return Pose(position=position, orientation=quaternion)  # type: ignore[arg-type]


class CameraSpec(WireModel):
    """One camera of the cell: picture size, pinhole intrinsics (pixels, no distortion), and either
    a fixed ``pose`` (camera-to-world) or a ``mount_link`` with the camera's ``mount_pose`` in that
    link's frame (camera-to-link)."""

    model_config = ConfigDict(frozen=True)

    name: str = Field(min_length=1, max_length=64)
    width: int = Field(ge=1, le=MAX_IMAGE_SIDE)
    height: int = Field(ge=1, le=MAX_IMAGE_SIDE)
    intrinsics: Intrinsics
    pose: Pose | None = None
    mount_link: str | None = Field(None, min_length=1)
    mount_pose: Pose | None = None

    @model_validator(mode="after")
    def _one_mount(self) -> CameraSpec:
        if (self.pose is None) == (self.mount_link is None):
            raise _refusal("pose", "a camera has either pose (fixed) or mount_link (wrist), not both")
        if (self.mount_link is None) != (self.mount_pose is None):
            raise _refusal("mount_pose", "mount_link and mount_pose go together")
        return self

    @property
    def is_wrist(self) -> bool:
        return self.mount_link is not None

    def camera_info(self, link_pose: Pose | None = None) -> CameraInfo:
        """The camera's intrinsics and world pose; a wrist camera needs the pose of its link in the
        world (``link_pose``), a fixed camera takes none."""
        if self.pose is not None:
            if link_pose is not None:
                raise CellError(f"camera {self.name!r} is fixed: it takes no link pose", "link_pose")
            return CameraInfo(intrinsics=self.intrinsics, pose=self.pose)
        if link_pose is None:
            raise CellError(
                f"wrist camera {self.name!r} needs the pose of link {self.mount_link!r}",
                "link_pose",
                code="missing_link_pose",
            )
        assert self.mount_pose is not None  # the validator pairs it with mount_link
        world = pose_matrix(link_pose) @ pose_matrix(self.mount_pose)
        return CameraInfo(intrinsics=self.intrinsics, pose=matrix_pose(world))


def _default_intrinsics(width: int, height: int, focal_per_width: float) -> Intrinsics:
    focal = focal_per_width * width
    return Intrinsics(fx=focal, fy=focal, cx=width / 2, cy=height / 2)


def default_fixed_camera(width: int = 640, height: int = 480) -> CameraSpec:
    """In front of the workspace, 0.85 m above the table, looking down at a point 10 cm above its
    centre at ~57°, horizontal field of view ~71°: the tallest stacks the task generator makes (18
    cubes of 2 cm) stay in the picture anywhere in the workspace (how well it reads them:
    docs/results.md, "Protocol/service notes moved from docstrings")."""
    return CameraSpec(
        name="fixed",
        width=width,
        height=height,
        intrinsics=_default_intrinsics(width, height, 0.7),
        pose=look_at((0.5, -0.45, TABLE_Z_M + 0.85), (0.5, 0.0, TABLE_Z_M + 0.1)),
    )


def default_wrist_camera(width: int = 640, height: int = 480) -> CameraSpec:
    """On the Panda's hand, 6 cm off the finger axis (across the fingers' travel), looking along
    the fingers: a wide lens (horizontal field of view ~67°, as an Intel D435's colour camera)."""
    return CameraSpec(
        name="wrist",
        width=width,
        height=height,
        intrinsics=_default_intrinsics(width, height, 0.75),
        mount_link=HAND_LINK,
        mount_pose=Pose(position=(0.06, 0.0, 0.02)),
    )


def _default_palette() -> list[TypeColour]:
    return [TypeColour(name=n, rgb=c) for n, c in zip(TYPE_NAMES, TYPE_COLOURS_RGB, strict=True)]


class CellDescription(WireModel):
    """A robot cell: what every pickgraph component must agree on. Lengths in metres, world frame
    of ``pickgraph.proto.world`` (z up, table top at ``table_z_m``)."""

    model_config = ConfigDict(frozen=True)

    format: Literal["pickgraph-cell/1"] = CELL_FORMAT
    cube_edge_m: float = Field(CUBE_EDGE_M, gt=0.0, le=0.2, allow_inf_nan=False)
    table_z_m: float = Field(TABLE_Z_M, allow_inf_nan=False)
    workspace_x_m: tuple[float, float] = WORKSPACE_X_M
    workspace_y_m: tuple[float, float] = WORKSPACE_Y_M
    table_x_m: tuple[float, float] = Field(
        TABLE_X_M,
        description="the table top's extent (objects may lie anywhere on it; goals lie in the workspace)",
    )
    table_y_m: tuple[float, float] = TABLE_Y_M
    max_stack_m: float = Field(
        0.18,
        gt=0.0,
        allow_inf_nan=False,
        description="the tallest stack (m above the table) the cell's arm builds and takes apart: "
        "tasks are drawn within it. The default is what the default Panda, top-down with its transfer "
        "clearance, picks from at the workspace's far corners",
    )
    table_rgb: tuple[int, int, int] = Field(
        TABLE_RGB,
        description="the table top's colour under the light the palette was measured in: perception "
        "white-balances each picture so that the table shows it",
    )
    palette: list[TypeColour] = Field(default_factory=_default_palette, min_length=1, max_length=64)
    cameras: list[CameraSpec] = Field(
        default_factory=lambda: [default_fixed_camera(), default_wrist_camera()]
    )

    @model_validator(mode="after")
    def _consistent(self) -> CellDescription:
        for axis, (low, high) in (
            ("workspace_x_m", self.workspace_x_m),
            ("workspace_y_m", self.workspace_y_m),
            ("table_x_m", self.table_x_m),
            ("table_y_m", self.table_y_m),
        ):
            if not (math.isfinite(low) and math.isfinite(high) and low < high):
                raise _refusal(axis, "must be (low, high) with low < high")
        table = (self.table_x_m, self.table_y_m)
        for axis, (low, high), (t_low, t_high) in zip(
            ("workspace_x_m", "workspace_y_m"), (self.workspace_x_m, self.workspace_y_m), table, strict=True
        ):
            if low < t_low or high > t_high:
                raise _refusal(axis, f"({low}, {high}) is not on the table ({t_low}, {t_high})")
        if self.max_stack_m < self.cube_edge_m:
            raise _refusal("max_stack_m", f"{self.max_stack_m} m holds no cube of {self.cube_edge_m} m")
        if any(not 0 < c <= 255 for c in self.table_rgb):
            raise _refusal("table_rgb", f"components must be 1..255, got {self.table_rgb}")
        _unique("palette", [c.name for c in self.palette])
        _unique("cameras", [c.name for c in self.cameras])
        for i, a in enumerate(self.palette):
            for b in self.palette[:i]:
                gap = hue_gap_deg(a.hue_deg, b.hue_deg)
                if gap < MIN_HUE_GAP_DEG:
                    raise _refusal(
                        f"palette.{i}",
                        f"{a.name} (hue {a.hue_deg:.0f}°) and {b.name} (hue {b.hue_deg:.0f}°) are one "
                        f"colour: hues {gap:.0f}° apart, perception needs {MIN_HUE_GAP_DEG:.0f}°",
                    )
        return self

    @classmethod
    def default(cls) -> CellDescription:
        """Today's world (``pickgraph.proto.world``) with the default fixed and wrist cameras."""
        return cls()

    @property
    def max_stack_cubes(self) -> int:
        """The most cubes one stack holds in this cell."""
        return int(self.max_stack_m / self.cube_edge_m + 1e-9)

    @property
    def colours(self) -> tuple[tuple[int, int, int], ...]:
        return tuple(c.rgb for c in self.palette)

    def camera(self, name: str) -> CameraSpec:
        for spec in self.cameras:
            if spec.name == name:
                return spec
        names = ", ".join(c.name for c in self.cameras) or "none"
        raise CellError(f"no camera named {name!r} (cameras: {names})", "cameras", code="unknown_camera")

    def fixed_cameras(self) -> list[CameraSpec]:
        return [c for c in self.cameras if not c.is_wrist]

    def wrist_cameras(self) -> list[CameraSpec]:
        return [c for c in self.cameras if c.is_wrist]

    def with_palette(self, palette: list[TypeColour]) -> CellDescription:
        """The same cell with another palette (validated)."""
        return parse_cell({**self.model_dump(), "palette": [c.model_dump() for c in palette]})


def _unique(field: str, names: list[str]) -> None:
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise _refusal(field, f"two entries named {name!r}")
        seen.add(name)


def _field_of(exc: ValidationError) -> tuple[str | None, str]:
    first = exc.errors(include_url=False)[0]
    inner = (first.get("ctx") or {}).get("field")
    path = [str(step) for step in first["loc"]] + ([inner] if inner else [])
    return ".".join(path) or None, first["msg"]


def parse_cell(data: dict[str, Any]) -> CellDescription:
    """A cell description from plain data (parsed JSON or TOML), or CellError naming the field."""
    try:
        return CellDescription.model_validate(data)
    except ValidationError as exc:
        field, message = _field_of(exc)
        raise CellError(message, field) from None


def load_cell(path: str | Path) -> CellDescription:
    """Read a cell description from ``.json`` or ``.toml``; CellError (``bad_cell``) for bad input."""
    path = Path(path)
    if path.suffix not in (".json", ".toml"):
        raise CellError(f"{path} is neither .json nor .toml", "path")
    try:
        text = path.read_text()
    except OSError as exc:
        raise CellError(f"cannot read {path}: {exc.strerror}", "path") from None
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise CellError(f"{path} is not valid {path.suffix[1:].upper()}: {exc}", "path") from None
    if not isinstance(data, dict):
        raise CellError(f"{path} must hold one object", "path")
    return parse_cell(data)


def save_cell(cell: CellDescription, path: str | Path) -> None:
    """Write a cell description as JSON (TOML is read, not written: the standard library has no writer)."""
    path = Path(path)
    if path.suffix != ".json":
        raise CellError(f"cell files are written as .json, got {path.name}", "path")
    path.write_text(cell.model_dump_json(indent=2) + "\n")
