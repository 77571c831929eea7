"""Good and bad RGB-D frame requests, drawn from a seed: the frames fuzzer
(``tests/service/test_frames_fuzz.py``) and the frames soak (``benchmarks/soak_frames.py``) share them.

A ``FrameCase`` is a whole frames payload for ``perceive`` or ``decide`` and what the service must
answer: a good case a reply (a scene, a decision), a bad one the refusal ``code`` naming ``field``
(a suffix of the dotted path, after the frame's own field), and an adversarial one (``code`` None)
any documented code or a reply. Bad frames sit where a client puts them: the one frame of a
perceive, one view of a FrameSet, a decide's goal or current frame beside a good one.

Good frames are ray-cast table scenes of generated tasks (the default cell's fixed camera, colour
noise 2 counts, depth noise 0.5 mm) that ``hsv`` reads whole and that pass the scene checks, so
that a good request that is refused is the service's fault.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from pickgraph.plugins.perception.hsv import HsvDepthPerception
from pickgraph.plugins.sim.camera import RayCastCamera
from pickgraph.policy.generator import TaskSpec, sample_task
from pickgraph.policy.table import table_of
from pickgraph.proto.cell import CellDescription
from pickgraph.proto.frames import MAGIC, RgbdFrame
from pickgraph.proto.messages import SceneGraph
from pickgraph.service.convert import graph_of, scene_of

CELL = CellDescription.default()
MAX_SIDE_DRAWN = 1280
"""The largest frame side the adversarial cases draw (the protocol's limit, 4096, is refused from
the header alone: a 4K frame's ``hsv`` work is not what this fuzzer times)."""


@dataclass(frozen=True)
class FrameCase:
    """One request: ``name`` (its family), ``endpoint``, the frames ``payload``; ``good``: it must
    be answered; else ``code``: the refusal it must get (None: any documented code, or a reply) and
    ``field``: the suffix the refusal's field must end with (None: any)."""

    name: str
    endpoint: str
    payload: bytes
    good: bool = False
    code: str | None = None
    field: str | None = None
    where: str = "frame"


@dataclass(frozen=True)
class GoodTask:
    """The goal configuration's and the current cubes' frames of one task, both read whole."""

    goal: RgbdFrame
    current: RgbdFrame


def good_tasks(seed: int, count: int, objects: tuple[int, int] = (2, 8)) -> list[GoodTask]:
    """``count`` tasks whose frames ``hsv`` reads whole (every cube once, none cut) and whose
    readings pass the service's scene checks."""
    rng = np.random.default_rng(seed)
    spec = TaskSpec(type_slots=5, types=(1, 4), objects=objects, region="anywhere", stack_spacing=0.06)
    camera = RayCastCamera.of(CELL, "fixed", colour_noise=2.0, depth_noise_m=0.0005)
    perception = HsvDepthPerception(cell=CELL)
    workspace = table_of(CELL).workspace
    out: list[GoodTask] = []
    while len(out) < count:
        graph = graph_of(sample_task(spec, rng))
        frames = []
        for kind in ("goal", "object"):
            truth = [e for e in graph.entities if e.kind == kind]
            frame = camera.render(SceneGraph(entities=truth), rng)
            reading = perception.read(frame)
            if reading.cut or sorted(c.type for c in reading.cubes) != sorted(e.type for e in truth):
                break
            try:
                scene_of(reading.graph(), CELL.cube_edge_m).validate(
                    workspace=workspace, table_z=CELL.table_z_m
                )
            except ValueError:
                break
            frames.append(frame)
        else:
            out.append(GoodTask(goal=frames[0], current=frames[1]))
    return out


# --- the frames layout, by hand: headers may say anything -------------------------------------------


def _layout(arrays: list[bytes]) -> tuple[list[dict[str, int]], bytes]:
    """Where each blob lies in a data section of them, 8-aligned (refs), and the section."""
    refs, data = [], bytearray()
    for blob in arrays:
        refs.append({"offset": len(data), "length": len(blob)})
        data += blob + bytes(-len(blob) % 8)
    return refs, bytes(data)


def _payload(message: dict[str, Any], data: bytes, header: bytes | None = None) -> bytes:
    """A frames payload of ``message`` (or raw ``header`` bytes) and the data section."""
    text = header if header is not None else json.dumps(message).encode()
    start = 8 + len(text)
    return MAGIC + struct.pack("<I", len(text)) + text + bytes(-start % 8) + data


def _header(frame: RgbdFrame, colour: dict[str, int], depth: dict[str, int]) -> dict[str, Any]:
    return {
        "width": frame.width,
        "height": frame.height,
        "camera": frame.camera.model_dump(mode="json"),
        "depth_format": frame.depth.dtype.name,
        "depth_unit_m": frame.depth_unit_m,
        "colour": colour,
        "depth": depth,
    }


def _blobs(frame: RgbdFrame) -> list[bytes]:
    return [
        np.ascontiguousarray(frame.colour).tobytes(),
        np.ascontiguousarray(frame.depth).astype(frame.depth.dtype.newbyteorder("<")).tobytes(),
    ]


def perceive_payload(frame: RgbdFrame, change: Callable[[dict[str, Any]], None] | None = None) -> bytes:
    """A perceive of ``frame``; ``change`` may edit its header (a JSON object) first."""
    refs, data = _layout(_blobs(frame))
    header = _header(frame, *refs)
    if change is not None:
        change(header)
    return _payload({"frame": header}, data)


def decide_payload(goal: RgbdFrame, current: RgbdFrame) -> bytes:
    refs, data = _layout(_blobs(goal) + _blobs(current))
    return _payload({"goal": _header(goal, *refs[:2]), "current": _header(current, *refs[2:])}, data)


def good_cases(tasks: list[GoodTask]) -> list[FrameCase]:
    """Per task: its current frame perceived alone and as a FrameSet of one view, and a decide on
    its two frames."""
    out = []
    for task in tasks:
        out.append(FrameCase("good_perceive", "perceive", perceive_payload(task.current), good=True))
        refs, data = _layout(_blobs(task.current))
        frames = {"frames": {"frames": [_header(task.current, *refs)]}}
        out.append(FrameCase("good_frame_set", "perceive", _payload(frames, data), good=True))
        out.append(FrameCase("good_decide", "decide", decide_payload(task.goal, task.current), good=True))
    return out


# --- bad and adversarial frames ----------------------------------------------------------------------


@dataclass
class _Bad:
    """A bad frame as a family makes it: its arrays, header changes, and the expected refusal."""

    colour: bytes
    depth: bytes
    header: Callable[[dict[str, Any]], None] | None = None
    code: str | None = None
    field: str | None = None
    width: int | None = None
    height: int | None = None
    frame: RgbdFrame | None = None  # another frame than the base one (its camera and size)
    raw: Callable[[bytes], bytes] | None = None  # a change to the whole payload


def _depth_bytes(depth: np.ndarray) -> bytes:
    return np.ascontiguousarray(depth).astype(depth.dtype.newbyteorder("<")).tobytes()


def _with_depth(frame: RgbdFrame, depth: np.ndarray, unit: float, code: str | None = "bad_depth") -> _Bad:
    def header(h: dict[str, Any]) -> None:
        h["depth_format"], h["depth_unit_m"] = depth.dtype.name, unit

    return _Bad(frame.colour.tobytes(), _depth_bytes(depth), header, code, ".depth" if code else None)


def _metres(frame: RgbdFrame) -> np.ndarray:
    return frame.depth.astype(np.float32) * np.float32(frame.depth_unit_m)


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def change(h: dict[str, Any]) -> None:
        node = h
        *steps, last = path.split(".")
        for step in steps:
            node = node[step]
        node[last] = value

    return change


def _mm_as_m(rng: np.random.Generator, f: RgbdFrame) -> _Bad:  # the user's frame (issue 21)
    return _with_depth(f, _metres(f) * np.float32(1e3), 1.0)


def _mm_as_m_uint16(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    return _with_depth(f, f.depth, 1.0)


def _m_as_mm(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    return _with_depth(f, _metres(f), 0.001)


def _no_depth(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    dtype = rng.choice(["uint16", "float32"])
    depth = np.zeros(f.depth.shape, dtype)
    if dtype == "float32" and rng.random() < 0.5:
        depth[:] = np.nan
    return _with_depth(f, depth, 0.001 if dtype == "uint16" else 1.0)


def _noise_counts(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    return _with_depth(f, rng.integers(0, 65536, f.depth.shape).astype(np.uint16), 0.001)


def _noise_in_range(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    return _with_depth(f, rng.uniform(0.05, 5.0, f.depth.shape).astype(np.float32), 1.0)


def _random_bits(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    bits = rng.integers(0, 1 << 32, f.depth.shape, dtype=np.uint64).astype(np.uint32)
    return _with_depth(f, bits.view(np.float32), 1.0)


def _negative_or_infinite(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    depth = -_metres(f) if rng.random() < 0.5 else np.full(f.depth.shape, np.inf, np.float32)
    return _with_depth(f, depth, 1.0)


def _unit_off(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    """A uint16 frame whose unit is off by 10^3 to 10^6 either way (or not positive)."""
    choice = rng.integers(0, 3)
    unit = [
        f.depth_unit_m * 10.0 ** int(rng.integers(3, 7)),
        f.depth_unit_m / 10.0 ** int(rng.integers(3, 7)),
        -f.depth_unit_m * float(rng.integers(0, 2)),
    ][choice]
    bad = _with_depth(f, f.depth, unit)
    bad.field = None  # the unit's field (depth_unit_m) or the depth's: either names it
    return bad


def _focal(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    name = str(rng.choice(["fx", "fy"]))
    value = float(rng.choice([0.0, -600.0, -1e-9, 1.0]))  # 1 px: a field of view no pinhole has
    return _Bad(
        *_blobs(f), _set(f"camera.intrinsics.{name}", value), "bad_intrinsics", f".camera.intrinsics.{name}"
    )


def _principal_point(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    name, side = (("cx", f.width), ("cy", f.height))[int(rng.integers(0, 2))]
    value = float(rng.choice([-1.0, side + 5.0, 1e9, -1e9]))
    return _Bad(
        *_blobs(f), _set(f"camera.intrinsics.{name}", value), "bad_intrinsics", f".camera.intrinsics.{name}"
    )


def _nan_focal(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    return _Bad(*_blobs(f), _set("camera.intrinsics.fx", float("nan")), "non_finite", ".camera.intrinsics.fx")


def _quaternion(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    q = np.asarray(f.camera.pose.orientation) * float(rng.choice([0.0, 2.0, 0.5, 0.98, 1.02]))
    return _Bad(
        *_blobs(f), _set("camera.pose.orientation", q.tolist()), "bad_orientation", ".camera.pose.orientation"
    )


def _near_unit_quaternion(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    q = np.asarray(f.camera.pose.orientation) * (1.0 + float(rng.uniform(-0.009, 0.009)))
    return _Bad(*_blobs(f), _set("camera.pose.orientation", q.tolist()))  # normalised: answered


def _colour_length(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    colour, depth = _blobs(f)
    cut = int(rng.choice([1, 3, 8, len(colour) // 2]))
    return _Bad(
        colour[:-cut] if rng.random() < 0.5 else colour + bytes(cut), depth, None, "bad_frame", ".colour"
    )


def _depth_format(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    """uint16 data declared float32: the length does not match."""
    return _Bad(*_blobs(f), _set("depth_format", "float32"), "bad_frame", ".depth")


def _outside(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    blob = str(rng.choice(["colour", "depth"]))
    offset = int(rng.choice([4, 1 << 40, 8 * 10**7]))  # misaligned, or past the data
    return _Bad(*_blobs(f), _set(f"{blob}.offset", offset), "bad_frame", f".{blob}")


def _size(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    choice = int(rng.integers(0, 4))
    if choice == 0:
        return _Bad(*_blobs(f), _set("width", int(rng.integers(4097, 100_000))), "image_too_large", ".width")
    if choice == 1:
        return _Bad(*_blobs(f), lambda h: h.update(width=4096, height=4096), "image_too_large", None)
    if choice == 2:
        return _Bad(*_blobs(f), _set("height", int(rng.choice([0, -1]))), "invalid_request", ".height")
    return _Bad(*_blobs(f), _set("width", f.width + 1), "bad_frame", ".colour")  # arrays of another size


def _header_types(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    path, value = [
        ("depth_format", "float64"),
        ("colour_format", "bgr8"),
        ("width", "640"),
        ("camera.intrinsics", [600, 600, 320, 240]),
        ("depth_unit_m", None),
        ("colour", {"offset": -8, "length": 1}),
        ("camera.pose.position", [0.5, 0.0]),
    ][int(rng.integers(0, 7))]
    return _Bad(*_blobs(f), _set(path, value), "invalid_request", None)


def _named_camera(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    choice = int(rng.integers(0, 4))

    def named(name: str, **extra: Any) -> Callable[[dict[str, Any]], None]:
        def change(h: dict[str, Any]) -> None:
            del h["camera"]
            h.update(camera_name=name, **extra)

        return change

    pose = {"position": [0.5, 0.0, 0.6], "orientation": [0.0, 1.0, 0.0, 0.0]}
    if choice == 0:
        return _Bad(*_blobs(f), named("nope"), "unknown_camera", None)
    if choice == 1:
        return _Bad(*_blobs(f), named("wrist"), "missing_link_pose", None)
    if choice == 2:
        zero = {**pose, "orientation": [0.0, 0.0, 0.0, 0.0]}
        return _Bad(*_blobs(f), named("wrist", link_pose=zero), "bad_orientation", ".link_pose.orientation")

    def resized(h: dict[str, Any]) -> None:  # the fixed camera takes 640x480
        named("fixed")(h)
        h.update(width=320)

    return _Bad(*_blobs(f), resized, "bad_frame", None)


def _envelope(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    choice = int(rng.integers(0, 3))
    if choice == 0:
        change = lambda p: b"PNG!" + p[4:]  # noqa: E731
    elif choice == 1:
        change = lambda p: p[:4] + struct.pack("<I", 1 << 31) + p[8:]  # noqa: E731
    else:
        change = lambda p: p[:4] + struct.pack("<I", struct.unpack_from("<I", p, 4)[0] // 2) + p[8:]  # noqa: E731
    return _Bad(*_blobs(f), None, "malformed_json", None, raw=change)


# Adversarial frames that pass the frame checks: the plugin must answer them within its budgets.


def _blocks(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    """Blocks of a few pixels at random cube heights and palette colours over part of the picture
    (the rest table): thousands of would-be cube pieces in every type and layer."""
    side = int(rng.integers(2, 9))
    metres = _metres(f)
    blocks = (f.height // side + 1, f.width // side + 1)
    lift = rng.uniform(0.0, 0.6, blocks).astype(np.float32) * (rng.random(blocks) < rng.uniform(0.3, 0.7))
    depth = metres - np.kron(lift, np.ones((side, side), np.float32))[: f.height, : f.width]
    palette = np.array([c.rgb for c in CELL.palette], np.uint8)
    hues = palette[rng.integers(0, len(palette), blocks)]
    colour = np.where(
        (depth < metres)[..., None],
        np.kron(hues, np.ones((side, side, 1), np.uint8))[: f.height, : f.width],
        f.colour,
    )
    bad = _with_depth(f, np.maximum(depth, np.float32(0.06)), 1.0, code=None)
    bad.colour = colour.astype(np.uint8).tobytes()
    return bad


def _blob(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    """One colour over a large patch one cube above the table: a group as wide as many cubes."""
    metres = _metres(f)
    h0, w0 = int(rng.integers(0, f.height // 2)), int(rng.integers(0, f.width // 2))
    region = (slice(h0, h0 + f.height // 2), slice(w0, w0 + f.width // 2))
    depth, colour = metres.copy(), f.colour.copy()
    depth[region] -= np.float32(rng.uniform(0.01, 0.3))
    colour[region] = CELL.palette[int(rng.integers(0, len(CELL.palette)))].rgb
    bad = _with_depth(f, depth, 1.0, code=None)
    bad.colour = colour.tobytes()
    return bad


def _speckle(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    """Up to 45% of the pixels implausible (too near, too far, negative): under the refusal's
    fraction, so read as no measurement."""
    depth = _metres(f)
    spoiled = rng.random(depth.shape) < rng.uniform(0.05, 0.45)
    depth[spoiled] = rng.choice(np.array([0.001, 1e4, -1.0, np.inf], np.float32), int(spoiled.sum()))
    return _with_depth(f, depth, 1.0, code=None)


def _sparse(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    """A few measured pixels only (as a marker picture): too little for a table."""
    depth = np.zeros(f.depth.shape, np.uint16)
    k = int(rng.integers(1, 200))
    depth.reshape(-1)[rng.integers(0, depth.size, k)] = f.depth.reshape(-1)[rng.integers(0, depth.size, k)]
    return _with_depth(f, depth, f.depth_unit_m, code=None)


def _tiny(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    h, w = int(rng.integers(1, 17)), int(rng.integers(1, 17))
    k = f.camera.intrinsics.model_copy(update={"cx": w / 2, "cy": h / 2, "fx": 10.0 * w, "fy": 10.0 * w})
    frame = RgbdFrame(
        np.ascontiguousarray(f.colour[:h, :w]),
        np.ascontiguousarray(f.depth[:h, :w]),
        f.camera.model_copy(update={"intrinsics": k}),
        f.depth_unit_m,
    )
    return _Bad(*_blobs(frame), frame=frame)


def _camera_anywhere(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    """Plausible intrinsics and any unit pose: whatever the picture then shows."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    fx = float(rng.uniform(0.2, 5.0) * f.width)
    intrinsics = {
        "fx": fx,
        "fy": fx * float(rng.uniform(0.5, 2.0)),
        "cx": float(rng.uniform(0, f.width)),
        "cy": float(rng.uniform(0, f.height)),
    }
    pose = {"position": rng.uniform(-2, 2, 3).tolist(), "orientation": q.tolist()}
    return _Bad(*_blobs(f), _set("camera", {"intrinsics": intrinsics, "pose": pose}))


def _large(rng: np.random.Generator, f: RgbdFrame) -> _Bad:
    """The frame at twice its size (up to MAX_SIDE_DRAWN a side), intrinsics scaled."""
    scale = max(1, min(2, MAX_SIDE_DRAWN // max(f.width, f.height)))
    k = f.camera.intrinsics
    intrinsics = k.model_copy(update={n: getattr(k, n) * scale for n in ("fx", "fy", "cx", "cy")})
    frame = RgbdFrame(
        np.repeat(np.repeat(f.colour, scale, 0), scale, 1),
        np.repeat(np.repeat(f.depth, scale, 0), scale, 1),
        f.camera.model_copy(update={"intrinsics": intrinsics}),
        f.depth_unit_m,
    )
    return _Bad(*_blobs(frame), frame=frame)


FAMILIES: dict[str, Callable[[np.random.Generator, RgbdFrame], _Bad]] = {
    f.__name__.lstrip("_"): f
    for f in (
        _mm_as_m,
        _mm_as_m_uint16,
        _m_as_mm,
        _no_depth,
        _noise_counts,
        _noise_in_range,
        _random_bits,
        _negative_or_infinite,
        _unit_off,
        _focal,
        _principal_point,
        _nan_focal,
        _quaternion,
        _near_unit_quaternion,
        _colour_length,
        _depth_format,
        _outside,
        _size,
        _header_types,
        _named_camera,
        _envelope,
        _blocks,
        _blob,
        _speckle,
        _sparse,
        _tiny,
        _camera_anywhere,
        _large,
    )
}
"""Every family of bad or adversarial frames, by name."""


def bad_case(rng: np.random.Generator, tasks: list[GoodTask], family: str | None = None) -> FrameCase:
    """One bad or adversarial request: of ``family`` (default: one at random), built on a random
    good task's frame, placed where a client would put a frame (perceive, a FrameSet's second view,
    a decide's goal or current)."""
    name = family or str(rng.choice(list(FAMILIES)))
    task = tasks[int(rng.integers(0, len(tasks)))]
    bad = FAMILIES[name](rng, task.current)
    frame = bad.frame or task.current
    where = str(rng.choice(["frame", "frames", "goal", "current"]))
    other = {"frame": None, "frames": task.current, "goal": task.current, "current": task.goal}[where]
    refs, data = _layout([bad.colour, bad.depth, *(_blobs(other) if other is not None else [])])
    header = _header(frame, refs[0], refs[1])
    if bad.header is not None:
        bad.header(header)
    good = _header(other, *refs[2:4]) if other is not None else None
    if where == "frame":
        endpoint, message, field = "perceive", {"frame": header}, "frame"
    elif where == "frames":
        endpoint, message, field = "perceive", {"frames": {"frames": [good, header]}}, "frames.frames.1"
    elif where == "goal":
        endpoint, message, field = "decide", {"goal": header, "current": good}, "goal"
    else:
        endpoint, message, field = "decide", {"goal": good, "current": header}, "current"
    payload = _payload(message, data)
    if bad.raw is not None:
        payload = bad.raw(payload)
    return FrameCase(name, endpoint, payload, code=bad.code, field=bad.field, where=field)


def user_case(task: GoodTask) -> bytes:
    """Issue 21's frame: a perceive of 640x480 float32 depth in millimetres, declared as metres."""
    f = task.current
    return perceive_payload(RgbdFrame(f.colour, _metres(f) * np.float32(1e3), f.camera, depth_unit_m=1.0))


def field_matches(case: FrameCase, field: str | None) -> bool:
    """Whether a refusal's ``field`` names the case's: under the frame's own field (a perceive's
    ``frame`` may be left out, as the protocol's paths of a single frame are) and ending with the
    case's suffix."""
    if case.field is None:
        return True
    if field is None or not f".{field}".endswith(case.field):
        return False
    return field.startswith(case.where) or (
        case.where == "frame" and not field.startswith(("goal", "current"))
    )
