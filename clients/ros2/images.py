"""Camera frames to ROS 2 images and back: ``sensor_msgs/msg/Image`` (rgb8, bgr8; 16UC1 in
millimetres, REP 118, or 32FC1 in metres) and ``sensor_msgs/msg/CameraInfo`` (pinhole, no
distortion), as a RealSense driver publishes them. Conventions: ``pickgraph.clients.ros2.convert``."""

from __future__ import annotations

from typing import Any

import numpy as np

from pickgraph.clients.ros2.convert import ConversionError, header
from pickgraph.clients.ros2.interfaces import Interfaces
from pickgraph.proto import messages as m
from pickgraph.proto.frames import RgbdFrame

_COLOUR_ENCODINGS = {"rgb8": False, "bgr8": True}  # -> whether to swap to RGB
_DEPTH_ENCODINGS = {"16UC1": ("u2", 0.001), "mono16": ("u2", 0.001), "32FC1": ("f4", 1.0)}


def _pixels(image: Any, dtype: str, channels: int) -> np.ndarray:
    """The rows of ``image.data`` as [height, width(, channels)] of ``dtype`` (row padding, the
    ``step`` past width x pixel size, dropped; big-endian data swapped)."""
    item = np.dtype(dtype).itemsize * channels
    height, width, step = int(image.height), int(image.width), int(image.step)
    data = np.asarray(image.data, np.uint8)
    if step < width * item or data.size < step * height:
        raise ConversionError(
            f"an image of {width}x{height} {image.encoding} needs step >= {width * item} and "
            f"{step * height} bytes; it has step {step} and {data.size} bytes"
        )
    rows = data[: step * height].reshape(height, step)[:, : width * item]
    stored = np.dtype(dtype).newbyteorder(">" if image.is_bigendian else "<")
    array = np.ascontiguousarray(rows).view(stored)
    shape = (height, width, channels) if channels > 1 else (height, width)
    return array.reshape(shape).astype(np.dtype(dtype).newbyteorder("<"), copy=False)


def colour_of(image: Any) -> np.ndarray:
    """uint8 [H, W, 3] RGB of a ``sensor_msgs/msg/Image`` in rgb8 or bgr8."""
    if image.encoding not in _COLOUR_ENCODINGS:
        raise ConversionError(f"colour encoding {image.encoding!r}: rgb8 or bgr8 is read")
    pixels = _pixels(image, "u1", 3)
    return np.ascontiguousarray(pixels[:, :, ::-1]) if _COLOUR_ENCODINGS[image.encoding] else pixels


def depth_of(image: Any) -> tuple[np.ndarray, float]:
    """Depth of a ``sensor_msgs/msg/Image`` in 16UC1 (millimetres, REP 118) or 32FC1 (metres),
    and its unit in metres."""
    if image.encoding not in _DEPTH_ENCODINGS:
        raise ConversionError(f"depth encoding {image.encoding!r}: 16UC1 or 32FC1 is read")
    dtype, unit = _DEPTH_ENCODINGS[image.encoding]
    depth = _pixels(image, dtype, 1)
    if dtype == "f4":
        depth = np.where(np.isfinite(depth), depth, np.float32(0.0)).astype(
            "<f4"
        )  # REP 118: NaN/inf, no reading
    return depth, unit


def intrinsics_of(info: Any) -> m.Intrinsics:
    """Pinhole intrinsics of a ``sensor_msgs/msg/CameraInfo`` (its K matrix)."""
    k = np.asarray(info.k, np.float64)
    if not k[0] > 0 or not k[4] > 0:
        raise ConversionError("the camera info has no calibration (K[0] or K[4] is 0)")
    return m.Intrinsics(fx=float(k[0]), fy=float(k[4]), cx=float(k[2]), cy=float(k[5]))


def is_distorted(info: Any) -> bool:
    return bool(np.any(np.abs(np.asarray(info.d, np.float64)) > 1e-9))


def frame_of(colour: Any, depth: Any, info: Any, pose: m.Pose) -> RgbdFrame:
    """The RGB-D frame of a colour image, a depth image registered to it (``aligned_depth_to_color``)
    and the colour camera's info; ``pose`` is the camera's world pose (camera-to-world)."""
    rgb = colour_of(colour)
    depth_array, unit = depth_of(depth)
    if depth_array.shape != rgb.shape[:2]:
        raise ConversionError(
            f"the depth image is {depth_array.shape[1]}x{depth_array.shape[0]} and the colour image "
            f"{rgb.shape[1]}x{rgb.shape[0]}: give depth registered to colour (aligned_depth_to_color)"
        )
    if (int(info.width), int(info.height)) != (rgb.shape[1], rgb.shape[0]) and info.width:
        raise ConversionError(
            f"the camera info is for {info.width}x{info.height}, "
            f"the colour image is {rgb.shape[1]}x{rgb.shape[0]}"
        )
    camera = m.CameraInfo(intrinsics=intrinsics_of(info), pose=pose)
    return RgbdFrame(rgb, depth_array, camera, depth_unit_m=unit)


def ros_image(types: Interfaces, array: np.ndarray, encoding: str, seconds: float, frame_id: str) -> Any:
    """``sensor_msgs/msg/Image`` of an array (uint8 [H, W, 3] for rgb8/bgr8, uint16 [H, W] for
    16UC1, float32 [H, W] for 32FC1), little-endian, unpadded rows."""
    array = np.ascontiguousarray(array)
    height, width = array.shape[:2]
    return types.new(
        "sensor_msgs/msg/Image",
        header=header(types, seconds, frame_id),
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=0,
        step=array.nbytes // height,
        data=array.reshape(-1).view(np.uint8).copy(),
    )


def ros_camera_info(
    types: Interfaces, camera: m.CameraInfo, width: int, height: int, seconds: float, frame_id: str
) -> Any:
    """``sensor_msgs/msg/CameraInfo`` of pinhole intrinsics (no distortion)."""
    k = camera.intrinsics
    return types.new(
        "sensor_msgs/msg/CameraInfo",
        header=header(types, seconds, frame_id),
        height=height,
        width=width,
        distortion_model="plumb_bob",
        d=np.zeros(5, np.float64),
        k=np.array([k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1], np.float64),
        r=np.eye(3).reshape(-1),
        p=np.array([k.fx, 0, k.cx, 0, 0, k.fy, k.cy, 0, 0, 0, 1, 0], np.float64),
    )


def ros_frame(types: Interfaces, frame: RgbdFrame, seconds: float, frame_id: str) -> tuple[Any, Any, Any]:
    """Colour image (rgb8), depth image (16UC1 in millimetres or 32FC1 in metres) and camera info
    of an RGB-D frame, as a RealSense driver publishes them."""
    if frame.depth.dtype == np.uint16:
        depth_mm = frame.depth.astype(np.float64) * (frame.depth_unit_m / 0.001)
        depth = ros_image(
            types, np.clip(np.round(depth_mm), 0, 65535).astype(np.uint16), "16UC1", seconds, frame_id
        )
    else:
        depth = ros_image(types, frame.depth_m().astype(np.float32), "32FC1", seconds, frame_id)
    colour = ros_image(types, frame.colour, "rgb8", seconds, frame_id)
    return colour, depth, ros_camera_info(types, frame.camera, frame.width, frame.height, seconds, frame_id)
