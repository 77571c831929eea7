"""Reading client inputs from files: scene graphs (JSON) and RGB-D frames (PNG/NPY + camera JSON).

A camera file is a CameraInfo (``{"intrinsics": {"fx", "fy", "cx", "cy"}, "pose": {"position",
"orientation"}}``) with an optional ``depth_unit_m`` (default 0.001 for integer depth, 1 for float).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.messages import CameraInfo, SceneGraph


class InputError(ValueError):
    """An input file that cannot be used; the message names the file (after its flag, if given)."""


FRAME_FLAGS = ("--colour", "--depth", "--camera")
"""The flags ``perceive`` and ``calibrate`` read a frame from; ``decide`` names its own."""


def load_scene(path: str | Path, flag: str | None = None) -> SceneGraph:
    """A scene graph file, or what ``pickgraph perceive --json`` printed (its ``scene`` is taken);
    ``flag``: the command-line flag that gave ``path``, named in the InputError."""
    shown = f"{flag} {path}" if flag else str(path)
    try:
        text = Path(path).read_bytes()
        raw = json.loads(text)
    except OSError as exc:
        raise InputError(f"{shown}: {exc.strerror}") from None
    except ValueError as exc:
        raise InputError(f"{shown} is not JSON: {exc}") from None
    if isinstance(raw, dict) and isinstance(raw.get("scene"), dict) and "entities" not in raw:
        text = json.dumps(raw["scene"]).encode()  # a PerceiveReply
    try:
        return SceneGraph.model_validate_json(text)
    except ValidationError as exc:
        raise InputError(
            f"{shown} is not a scene graph: {_first_error(exc)}; give a scene graph "
            "(pickgraph/examples/*.json) or the output of `pickgraph perceive --json`"
        ) from None


def _first_error(exc: ValidationError) -> str:
    """pydantic's first complaint on one line (its full report is a screenful per field)."""
    first = exc.errors()[0]
    where = ".".join(str(step) for step in first["loc"]) or "top level"
    more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    return f"{where}: {first['msg']}{more}"


def _read_image(path: Path, mode: int, flag: str) -> np.ndarray:
    import cv2  # only the RGB-D inputs need opencv

    if not path.is_file():  # opencv says nothing useful about a missing file or a directory
        raise InputError(f"{flag} {path}: {'is a directory' if path.is_dir() else 'no such file'}")
    image = cv2.imread(str(path), mode)
    if image is None:
        raise InputError(f"{flag} {path}: not a readable image")
    return image


def load_frame(
    colour: str | Path, depth: str | Path, camera: str | Path, flags: tuple[str, str, str] = FRAME_FLAGS
) -> RgbdFrame:
    """A frame from a colour image (PNG, JPEG...), a depth image (16-bit PNG, or NPY) and a camera;
    an InputError names the file and its flag (``flags``: colour's, depth's, camera's)."""
    import cv2

    colour_flag, depth_flag, camera_flag = flags
    colour_bgr = _read_image(Path(colour), cv2.IMREAD_COLOR, colour_flag)
    depth_path = Path(depth)
    if depth_path.suffix == ".npy":
        try:
            depth_array = np.load(depth_path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
            raise InputError(f"{depth_flag} {depth_path}: not a readable NPY array: {reason}") from None
    else:
        depth_array = _read_image(depth_path, cv2.IMREAD_UNCHANGED, depth_flag)
    if depth_array.dtype not in (np.uint16, np.float32):
        depth_array = (
            depth_array.astype(np.float32) if depth_array.dtype.kind == "f" else depth_array.astype(np.uint16)
        )
    try:
        raw = json.loads(Path(camera).read_text())
        if not isinstance(raw, dict):
            raise ValueError("not a JSON object")
        unit = float(raw.pop("depth_unit_m", 0.001 if depth_array.dtype == np.uint16 else 1.0))
        info = CameraInfo.model_validate(raw)
    except ValidationError as exc:
        raise InputError(f"{camera_flag} {camera} is not a camera file: {_first_error(exc)}") from None
    except OSError as exc:
        raise InputError(f"{camera_flag} {camera}: {exc.strerror or exc}") from None
    except (ValueError, TypeError) as exc:
        raise InputError(f"{camera_flag} {camera} is not a camera file: {exc}") from None
    try:
        return RgbdFrame(cv2.cvtColor(colour_bgr, cv2.COLOR_BGR2RGB), depth_array, info, unit)
    except ValueError as exc:
        raise InputError(
            f"{colour_flag} {colour} and {depth_flag} {depth} do not make one frame: {exc}"
        ) from None
