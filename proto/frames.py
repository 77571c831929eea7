"""The binary layout of messages that carry RGB-D frames (encoding ``application/x-pickgraph-frames``).

Byte by byte (all integers little-endian)::

    offset   size  content
    0        4     magic b"PGF1"
    4        4     uint32 H: length of the JSON header in bytes
    8        H     the JSON header (UTF-8): the message (PerceiveRequest or DecideRequest); each frame in
                   it is a FrameHeader whose ``colour`` and ``depth`` are {offset, length} into the data
    8+H      P     zero bytes, P = (-(8 + H)) mod 8, so that the data section starts 8-aligned
    D=8+H+P  ...   the data section: each array at D + offset (offsets are multiples of 8), raw and
                   row-major: colour uint8 [height, width, 3] RGB; depth uint16 or float32 [height, width]

Arrays are raw, not PNG (why: docs/results.md, "Protocol/service notes moved from docstrings"):
clients holding PNG files decode them before sending.

What no table scene can be is refused before any perception plugin sees it
(``FramesPayload.scene_frame``, which the service uses for every frame): depth outside
[``MIN_DEPTH_M``, ``MAX_DEPTH_M``] at most pixels, in a unit off by 1000x, with no measured pixel or
as rough as noise (``bad_depth``); a focal length that is not positive, a principal point outside the
picture or a field of view no pinhole has (``bad_intrinsics``); a camera or link pose whose
quaternion is not within ``QUATERNION_NORM_TOL`` of unit length (``bad_orientation``; within it, it
is normalised). Each error names the frame's field. The checks read every pixel once, in place (no
copy of the arrays), and allocate at most four bytes per pixel.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, replace
from typing import TypeVar

import numpy as np
from pydantic import BaseModel, ValidationError

from pickgraph.proto.cell import CellDescription, CellError
from pickgraph.proto.codes import ERROR_CODES
from pickgraph.proto.errors import ProtocolError, from_validation_error
from pickgraph.proto.messages import (
    MAX_FRAMES_BYTES,
    MAX_IMAGE_PIXELS,
    QUATERNION_NORM_TOL,
    BlobRef,
    CameraInfo,
    FrameHeader,
    Pose,
)

MAGIC = b"PGF1"
_PREFIX = struct.Struct("<4sI")
_ALIGN = 8
_DEPTH_DTYPES: dict[str, np.dtype] = {"uint16": np.dtype("<u2"), "float32": np.dtype("<f4")}

M = TypeVar("M", bound=BaseModel)

MIN_DEPTH_M = 0.05
"""The nearest depth a table scene's pixel can have: RGB-D sensors measure from 7 cm (an Intel
D405; a D435 from ~0.2 m), and the cell's cameras look from 0.3 m (the wrist camera, looking again)
to 0.85 m above the table (the fixed one)."""
MAX_DEPTH_M = 5.0
"""The farthest: the fixed camera, 0.85 m above the table, sees the table's far edge 1.3 m away
and the floor behind it at ~2.2 m (its top row); past 5 m nothing of the cell is in view. MAX_DEPTH_M /
MIN_DEPTH_M = 100 < 1000, so a depth in a unit off by 1000x (millimetres declared as metres, or
metres as millimetres) falls outside the range at every pixel."""
DEPTH_UNITS_M = (1e-6, 10.0)
"""The ``depth_unit_m`` a frame may declare (``bad_depth``): finer than a micrometre no sensor
resolves, and one count of 10 m is coarser than a whole table scene."""
MIN_PLAUSIBLE_FRACTION = 0.5
"""Of a frame's measured pixels (depth neither 0 nor NaN) at least this fraction must lie within
[MIN_DEPTH_M, MAX_DEPTH_M] (``bad_depth``); the rest a perception plugin reads as no
measurement (``hsv`` does)."""
MAX_DEPTH_ROUGHNESS = 0.1
"""The most the median step between horizontally neighbouring measured pixels may be, relative to
their depth (``bad_depth``): surfaces seen by an RGB-D sensor are smooth but at their edges, and its
noise stays under 2% of the depth to 5 m, while depth drawn at random steps by ~30%."""
ROUGHNESS_ROW_STEP = 4
"""The roughness is measured on every 4th row (a quarter of the pixels; the median is as sure)."""
MIN_ROUGHNESS_PAIRS = 100
"""Fewer neighbouring measured pairs than this (sparse depth): no roughness measured."""
MAX_HALF_FOV_DEG = 80.0
"""The widest a pinhole (undistorted) picture may reach from its principal point to its border:
160 degrees across; wider is a fisheye's picture, which this layout does not carry
(``bad_intrinsics``)."""


def _pad(n: int) -> int:
    return -n % _ALIGN


@dataclass(frozen=True)
class RgbdFrame:
    """One registered RGB-D image with its camera, as plugins and clients hold it.

    ``colour``: uint8 [H, W, 3] RGB. ``depth``: uint16 [H, W] (times ``depth_unit_m`` gives metres)
    or float32 [H, W] in units of ``depth_unit_m``; 0 (or NaN) is no measurement.
    """

    colour: np.ndarray
    depth: np.ndarray
    camera: CameraInfo
    depth_unit_m: float = 0.001

    def __post_init__(self) -> None:
        if self.colour.dtype != np.uint8 or self.colour.ndim != 3 or self.colour.shape[2] != 3:
            raise ValueError(f"colour must be uint8 [H, W, 3], got {self.colour.dtype} {self.colour.shape}")
        if self.depth.dtype.name not in _DEPTH_DTYPES or self.depth.shape != self.colour.shape[:2]:
            got = f"{self.depth.dtype} {self.depth.shape}"
            raise ValueError(f"depth must be uint16 or float32 {self.colour.shape[:2]}, got {got}")

    @property
    def height(self) -> int:
        return int(self.colour.shape[0])

    @property
    def width(self) -> int:
        return int(self.colour.shape[1])

    def depth_m(self) -> np.ndarray:
        """Depth in metres, float32, NaN where there is no measurement."""
        metres = self.depth.astype(np.float32) * np.float32(self.depth_unit_m)
        metres[self.depth == 0] = np.nan
        return metres


class FrameWriter:
    """Builds a frames payload: ``header = writer.add(frame)`` for each frame, put the headers in the
    message, then ``writer.encode(message)``."""

    def __init__(self) -> None:
        self._arrays: list[np.ndarray] = []
        self._size = 0

    def _blob(self, array: np.ndarray) -> BlobRef:
        array = np.ascontiguousarray(array, dtype=array.dtype.newbyteorder("<"))
        ref = BlobRef(offset=self._size, length=array.nbytes)
        self._arrays.append(array)
        self._size += array.nbytes + _pad(array.nbytes)
        return ref

    def add_bytes(self, data: bytes) -> BlobRef:
        """Any other blob (a model's weights): where it will lie in the data section."""
        return self._blob(np.frombuffer(data, dtype=np.uint8))

    def add(
        self, frame: RgbdFrame, camera_name: str | None = None, link_pose: Pose | None = None
    ) -> FrameHeader:
        """The header of ``frame``; with ``camera_name`` it names the cell's camera instead of
        sending the frame's (a wrist camera's with the world pose of its link, ``link_pose``)."""
        return FrameHeader(
            width=frame.width,
            height=frame.height,
            camera=None if camera_name else frame.camera,
            camera_name=camera_name,
            link_pose=link_pose,
            depth_format=frame.depth.dtype.name,  # type: ignore[arg-type]
            depth_unit_m=frame.depth_unit_m,
            colour=self._blob(frame.colour),
            depth=self._blob(frame.depth),
        )

    def encode(self, message: BaseModel) -> bytes:
        header = message.model_dump_json().encode()
        start = _PREFIX.size + len(header) + _pad(_PREFIX.size + len(header))
        out = bytearray(start + self._size)
        _PREFIX.pack_into(out, 0, MAGIC, len(header))
        out[_PREFIX.size : _PREFIX.size + len(header)] = header
        view = memoryview(out)
        position = start
        for array in self._arrays:
            view[position : position + array.nbytes] = array.reshape(-1).view(np.uint8).data
            position += array.nbytes + _pad(array.nbytes)
        return bytes(out)


@dataclass(frozen=True)
class FramesPayload:
    """A decoded frames payload: the arrays stay views into the received bytes (no copy)."""

    data: memoryview

    def frame(
        self, header: FrameHeader, field: str = "frame", cell: CellDescription | None = None
    ) -> RgbdFrame:
        """The frame a header describes; ``field`` names it in errors. A header without ``camera``
        takes the camera ``camera_name`` of ``cell`` (a wrist camera's pose from ``link_pose``)."""
        camera = header.camera or _camera_of(header, field, cell)
        pixels = header.width * header.height
        if pixels > MAX_IMAGE_PIXELS:  # the model checks this too; arrays are never built past it
            raise ProtocolError("image_too_large", f"{field} has {pixels} pixels", field)
        depth_dtype = _DEPTH_DTYPES[header.depth_format]
        colour = self._array(header.colour, np.dtype(np.uint8), pixels * 3, f"{field}.colour")
        depth = self._array(header.depth, depth_dtype, pixels, f"{field}.depth")
        return RgbdFrame(
            colour=colour.reshape(header.height, header.width, 3),
            depth=depth.reshape(header.height, header.width),
            camera=camera,
            depth_unit_m=header.depth_unit_m,
        )

    def scene_frame(
        self, header: FrameHeader, field: str = "frame", cell: CellDescription | None = None
    ) -> RgbdFrame:
        """``frame`` refused (``ProtocolError``) if it cannot show a table scene: ``bad_intrinsics``,
        ``bad_orientation`` (a camera or link quaternion within ``QUATERNION_NORM_TOL`` of unit
        length is normalised) and ``bad_depth``, see ``check_scene_frame``; a camera of ``cell``
        that fails them is named by ``<field>.camera_name``. The service reads every frame so,
        before any perception plugin sees it."""
        if header.link_pose is not None:  # a zero quaternion would compose as no rotation at all
            _unit_quaternion(header.link_pose.orientation, f"{field}.link_pose.orientation")
        frame = self.frame(header, field, cell)
        try:
            return check_scene_frame(frame, field)
        except ProtocolError as error:
            if header.camera is not None or not str(error.field).startswith(f"{field}.camera."):
                raise
            where = f"{field}.camera_name"
            message = f"{error.message} (camera {header.camera_name!r} of the cell)"
            raise ProtocolError(error.code, message, where) from None

    def blob(self, ref: BlobRef, field: str) -> memoryview:
        """The bytes a ``BlobRef`` points at (a view, no copy)."""
        if ref.offset % _ALIGN or ref.offset + ref.length > len(self.data):
            raise ProtocolError(
                "bad_frame", f"{field} lies outside the data section or is not 8-aligned", field
            )
        return self.data[ref.offset : ref.offset + ref.length]

    def _array(self, ref: BlobRef, dtype: np.dtype, count: int, field: str) -> np.ndarray:
        expected = count * dtype.itemsize
        if ref.length != expected:
            raise ProtocolError(
                "bad_frame", f"{field} has {ref.length} bytes; its shape needs {expected}", field
            )
        return np.frombuffer(self.blob(ref, field), dtype=dtype, count=count)


def _camera_of(header: FrameHeader, field: str, cell: CellDescription | None) -> CameraInfo:
    """The camera of a header that names one of the cell's cameras instead of sending its own."""
    where = f"{field}.camera_name"
    if cell is None:
        raise ProtocolError(
            "unknown_camera", f"{field} names camera {header.camera_name!r}; send camera", where
        )
    try:
        spec = cell.camera(str(header.camera_name))
        camera = spec.camera_info(header.link_pose)
    except CellError as exc:
        code = exc.code if exc.code in ERROR_CODES else "invalid_request"
        raise ProtocolError(code, f"{field}: {exc.message}", f"{field}.{exc.field}") from None
    if (spec.width, spec.height) != (header.width, header.height):
        size = f"{header.width}x{header.height}, camera {spec.name!r} takes {spec.width}x{spec.height}"
        raise ProtocolError("bad_frame", f"{field} is {size}", field)
    return camera


def check_scene_frame(frame: RgbdFrame, field: str = "frame") -> RgbdFrame:
    """``frame`` if it can show a table scene (with its camera's quaternion normalised), else
    ProtocolError naming the field under ``field`` (``<field>.camera.intrinsics.fx``, ...):

    - ``bad_intrinsics``: fx or fy not positive, the principal point outside the picture
      (0 <= cx <= width, 0 <= cy <= height), or a ray to the border more than MAX_HALF_FOV_DEG
      from the optical axis;
    - ``bad_orientation``: the camera pose's quaternion farther than QUATERNION_NORM_TOL from unit
      length (a zero one included);
    - ``bad_depth`` (``<field>.depth``): no measured pixel (all 0 or NaN); fewer than
      MIN_PLAUSIBLE_FRACTION of the measured ones within [MIN_DEPTH_M, MAX_DEPTH_M] (noise, or a
      unit off by 1000x: the message says which unit would fit); or rougher than
      MAX_DEPTH_ROUGHNESS (noise within the range).

    Time and memory: a few passes over the depth, at most four bytes per pixel allocated."""
    _check_intrinsics(frame, f"{field}.camera.intrinsics")
    pose = frame.camera.pose
    orientation = _unit_quaternion(pose.orientation, f"{field}.camera.pose.orientation")
    _check_depth(frame, f"{field}.depth")
    if orientation == pose.orientation:
        return frame
    camera = frame.camera.model_copy(update={"pose": pose.model_copy(update={"orientation": orientation})})
    return replace(frame, camera=camera)


def _check_intrinsics(frame: RgbdFrame, field: str) -> None:
    k = frame.camera.intrinsics
    for name, focal in (("fx", k.fx), ("fy", k.fy)):
        if not focal > 0:
            where = f"{field}.{name}"
            raise ProtocolError("bad_intrinsics", f"{where} is {focal}: a focal length is positive", where)
    for name, centre, side in (("cx", k.cx, frame.width), ("cy", k.cy, frame.height)):
        if not 0 <= centre <= side:
            where = f"{field}.{name}"
            inside = f"the principal point lies in the picture (0..{side})"
            raise ProtocolError("bad_intrinsics", f"{where} is {centre}: {inside}", where)
    reach = math.tan(math.radians(MAX_HALF_FOV_DEG))
    for name, focal, centre, side in (("fx", k.fx, k.cx, frame.width), ("fy", k.fy, k.cy, frame.height)):
        if max(centre, side - centre) > reach * focal:
            where = f"{field}.{name}"
            wide = f"the picture would reach over {MAX_HALF_FOV_DEG:.0f} degrees from its axis"
            raise ProtocolError("bad_intrinsics", f"{where} is {focal}: {wide} (undistort first)", where)


Quaternion = tuple[float, float, float, float]


def _unit_quaternion(quaternion: Quaternion, field: str) -> Quaternion:
    """``quaternion`` normalised if its length is within QUATERNION_NORM_TOL of 1, else bad_orientation."""
    norm = math.sqrt(sum(q * q for q in quaternion))
    if abs(norm - 1.0) > QUATERNION_NORM_TOL:
        unit = f"a rotation's is 1 (within {QUATERNION_NORM_TOL} it is normalised)"
        raise ProtocolError("bad_orientation", f"{field} has length {norm:.6g}; {unit}", field)
    if norm == 1.0:
        return quaternion
    w, x, y, z = (q / norm for q in quaternion)
    return (w, x, y, z)


def _check_depth(frame: RgbdFrame, field: str) -> None:
    depth, unit = frame.depth, frame.depth_unit_m
    if not DEPTH_UNITS_M[0] <= unit <= DEPTH_UNITS_M[1]:
        where = f"{field}_unit_m"
        units = f"{DEPTH_UNITS_M[0]:g}-{DEPTH_UNITS_M[1]:g} m"
        raise ProtocolError("bad_depth", f"{where} is {unit}: no depth camera counts in it ({units})", where)
    # The range in the frame's own unit: compared in place, no copy of the picture in metres.
    low: np.generic
    high: np.generic
    if depth.dtype.kind == "u":
        low = np.uint16(math.ceil(MIN_DEPTH_M / unit))  # at most 50000 (DEPTH_UNITS_M)
        high = np.uint16(min(math.floor(MAX_DEPTH_M / unit), 65535))
        measured = np.count_nonzero(depth)
    else:
        low, high = np.float32(MIN_DEPTH_M / unit), np.float32(MAX_DEPTH_M / unit)
        measured = depth.size - np.count_nonzero(np.isnan(depth)) - np.count_nonzero(depth == 0)
    if measured == 0:
        raise ProtocolError("bad_depth", f"{field} has no measured pixel (every depth is 0 or NaN)", field)
    plausible = np.count_nonzero((depth >= low) & (depth <= high))
    if plausible < MIN_PLAUSIBLE_FRACTION * measured:
        median = _median_measured_m(frame)
        message = (
            f"{field}: {plausible} of {measured} measured pixels lie within {MIN_DEPTH_M}-{MAX_DEPTH_M} m "
            f"(where the cell's cameras see a table scene); their median is {median:.6g} m at "
            f"depth_unit_m {unit}"
        )
        if MIN_DEPTH_M <= median * 1e-3 <= MAX_DEPTH_M:
            message += "; it looks like millimetres declared as metres (millimetres take depth_unit_m 0.001)"
        elif MIN_DEPTH_M <= median * 1e3 <= MAX_DEPTH_M:
            message += "; it looks like metres declared as millimetres (float32 metres take depth_unit_m 1)"
        raise ProtocolError("bad_depth", message, field)
    roughness = _roughness(depth[::ROUGHNESS_ROW_STEP], low, high)
    if roughness > MAX_DEPTH_ROUGHNESS:
        message = (
            f"{field} is noise: neighbouring pixels differ by {100 * roughness:.0f}% of their depth "
            f"(median); surfaces a depth camera sees differ by under {100 * MAX_DEPTH_ROUGHNESS:.0f}%"
        )
        raise ProtocolError("bad_depth", message, field)


def _median_measured_m(frame: RgbdFrame) -> float:
    """The median measured depth in metres (of at most ~64k evenly spread pixels)."""
    flat = frame.depth.reshape(-1)
    with np.errstate(over="ignore", invalid="ignore"):  # infinities and NaN: left out below
        sample = flat[:: max(1, flat.size // 65536)].astype(np.float64) * frame.depth_unit_m
        sample = sample[(sample != 0) & np.isfinite(sample)]
        if len(sample) == 0:  # the measured pixels fell between the samples, or are infinite
            sample = flat[(flat != 0) & ~np.isnan(flat)][:65536].astype(np.float64) * frame.depth_unit_m
        return float(np.median(sample))


def _roughness(rows: np.ndarray, low: np.generic, high: np.generic) -> float:
    """The median relative step between horizontally neighbouring pixels of ``rows`` whose depths
    both lie in [low, high] (0 where fewer than MIN_ROUGHNESS_PAIRS such pairs)."""
    inside = (rows >= low) & (rows <= high)
    pairs = inside[:, 1:] & inside[:, :-1]
    if np.count_nonzero(pairs) < MIN_ROUGHNESS_PAIRS:
        return 0.0
    left, right = rows[:, :-1][pairs].astype(np.float32), rows[:, 1:][pairs].astype(np.float32)
    step = right - left
    np.abs(step, out=step)
    step /= np.minimum(left, right, out=left)  # in place: three arrays of at most a quarter picture
    return float(np.median(step, overwrite_input=True))


def decode_frames(model: type[M], payload: bytes, limit: int = MAX_FRAMES_BYTES) -> tuple[M, FramesPayload]:
    """Split a frames payload into its message and its data section, or raise ProtocolError."""
    if len(payload) > limit:
        raise ProtocolError(
            "payload_too_large", f"the payload has {len(payload)} bytes; the limit is {limit}"
        )
    if len(payload) < _PREFIX.size:
        raise ProtocolError("malformed_json", "a frames payload starts with b'PGF1' and a header length")
    magic, header_length = _PREFIX.unpack_from(payload)
    if magic != MAGIC:
        raise ProtocolError("malformed_json", f"a frames payload starts with b'PGF1', got {magic!r}")
    end = _PREFIX.size + header_length
    if end > len(payload):
        raise ProtocolError("malformed_json", "the header length runs past the end of the payload")
    header = bytes(payload[_PREFIX.size : end])
    try:
        message = model.model_validate_json(header)
    except ValidationError as exc:
        raise from_validation_error(exc, header) from None
    return message, FramesPayload(memoryview(payload)[end + _pad(end) :])
