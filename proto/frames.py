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

Why raw arrays and not PNG: measured here on a synthetic 640x480 table scene (noisy colour, uint16
depth), opencv 4.x with one thread, medians of 20, on a 2-core machine shared with a training run:

    layout                 encode    decode    size
    raw (this layout)      0.28 ms   0.02 ms   1.54 MB
    PNG, compression 1     32 ms     10 ms     0.71 MB  (colour 0.53 + depth 0.18)
    PNG, compression 3     50 ms     9.5 ms    0.69 MB

PNG saves 0.8 MB, about 7 ms on a 1 Gbit/s link, for ~40 ms of codec time; on loopback and shared
memory (zenoh's default above 3 KB) the bytes are nearly free. ``benchmarks/bench_service.py --frames``
reproduces the table. Clients holding PNG files decode them before sending.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from pydantic import BaseModel, ValidationError

from pickgraph.proto.cell import CellDescription, CellError
from pickgraph.proto.errors import ProtocolError, from_validation_error
from pickgraph.proto.messages import (
    ERROR_CODES,
    MAX_FRAMES_BYTES,
    MAX_IMAGE_PIXELS,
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
