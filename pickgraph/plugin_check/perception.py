"""The checks of a perception plugin: ray-cast and example frames whose cubes are known."""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pickgraph.plugin_check.report import Failed, Rows
from pickgraph.plugin_check.scenes import Layout, physical, xyz
from pickgraph.plugins import registry
from pickgraph.plugins.sim.camera import RayCastCamera
from pickgraph.proto.cell import CellDescription, look_at
from pickgraph.proto.frames import RgbdFrame, check_scene_frame
from pickgraph.proto.messages import CameraInfo, EntityMsg, SceneGraph
from pickgraph.proto.plugins import FusesViews

SEEN_TOL_EDGES = 0.25
"""A perceived cube within a quarter edge (5 mm with 2 cm cubes) of a true cube of its type."""
PERCEIVE_LIMIT_S = 3.0
"""The contract asks for an answer within a second on a 640x480 frame; this leaves room for a loaded
machine."""


@dataclass(frozen=True)
class _Sight:
    label: str
    frame: RgbdFrame
    truth: list[EntityMsg]


def _perception_scene(layout: Layout) -> list[EntityMsg]:
    """Two stacks of two (one of a single type) and a cube alone, apart enough to be seen whole."""
    cube = layout.cube
    return [
        cube("a0", "object", 0, -0.8, -1.0),
        cube("a1", "object", 1, -0.8, -1.0, 1),
        cube("b", "object", 2, 0.8, -0.5),
        cube("c0", "object", 1, 0.0, 1.2),
        cube("c1", "object", 1, 0.0, 1.2, 1),
    ]


def _cameras(cell: CellDescription) -> tuple[RayCastCamera, RayCastCamera]:
    """The ray casters of the cell's fixed camera (or one in front) and of its mirror image across
    the workspace, with a little noise: what ``demo --rgbd`` shows a perception plugin."""
    noise = {"colour_noise": 2.0, "depth_noise_m": 0.0005}
    fixed = cell.fixed_cameras()
    layout = Layout(cell, 1)
    x, y = layout.centre
    target = (x, y, cell.table_z_m + 0.1)
    if fixed:
        front = RayCastCamera.of(cell, fixed[0].name, **noise)
    else:
        from pickgraph.proto.cell import default_fixed_camera

        spec = default_fixed_camera()
        info = CameraInfo(
            intrinsics=spec.intrinsics, pose=look_at((x, y - 0.45, cell.table_z_m + 0.85), target)
        )
        front = RayCastCamera(info, spec.width, spec.height, cell=cell, **noise)
    px, py, pz = front.camera.pose.position
    mirrored = CameraInfo(intrinsics=front.camera.intrinsics, pose=look_at((px, 2 * y - py, pz), target))
    back = RayCastCamera(mirrored, front.width, front.height, cell=cell, **noise)
    return front, back


def _sights(cell: CellDescription, n_types: int) -> list[_Sight]:
    """The frames a perception plugin is checked on, with what they show."""
    front, _ = _cameras(cell)
    truth = _perception_scene(Layout(cell, n_types))
    sights = [_Sight("ray-cast, 5 cubes", front.render(SceneGraph(entities=truth)), truth)]
    if cell == CellDescription.default() and n_types >= 3:  # the shipped pictures show types 0 and 2
        from pickgraph.clients.inputs import load_frame

        examples = Path(__file__).resolve().parent.parent / "examples"  # pickgraph/examples
        for name, scene in (("goal", "goal_configuration_4.json"), ("current", "current_4.json")):
            rgbd = examples / "rgbd"
            frame = load_frame(rgbd / f"{name}_colour.png", rgbd / f"{name}_depth.png", rgbd / "camera.json")
            shown = SceneGraph.model_validate_json((examples / scene).read_bytes()).entities
            sights.append(_Sight(f"example {name}", frame, shown))
    return sights


def _perceive(plugin: Any, frame: RgbdFrame, timings: list[float]) -> tuple[SceneGraph, str]:
    start = time.perf_counter()
    graph = plugin.perceive(check_scene_frame(frame))
    timings.append(time.perf_counter() - start)
    if not isinstance(graph, SceneGraph):
        raise Failed(f"perceive() returned {type(graph).__name__}, not SceneGraph")
    goals = [e.id for e in graph.entities if e.kind != "object"]
    if goals:
        raise Failed(f"entities {goals} are not of kind object (the service decides which become goals)")
    ids = [e.id for e in graph.entities]
    if len(set(ids)) != len(ids):
        raise Failed(f"two entities share an id: {sorted(ids)}")
    return graph, f"{len(ids)} cubes in {1e3 * timings[-1]:.0f} ms"


def _seen_as_true(seen: Sequence[EntityMsg], truth: Sequence[EntityMsg], edge: float) -> tuple[None, str]:
    """Every cube seen is a true cube of its type, within SEEN_TOL_EDGES; every true cube is seen once."""
    tol = SEEN_TOL_EDGES * edge

    def gap(a: EntityMsg, b: EntityMsg) -> float:
        return float(np.linalg.norm(np.subtract(a.position, b.position)))

    worst = 0.0
    for s in seen:
        same = [gap(s, t) for t in truth if t.type == s.type]
        nearest = min(same, default=math.inf)
        if nearest > tol:
            far = f"{1e3 * nearest:.1f} mm away" if same else "none"
            raise Failed(
                f"{s.id} (type {s.type} at {xyz(s.position)}) is no true cube: nearest of its type {far}"
            )
        worst = max(worst, nearest)
    for t in truth:
        count = sum(s.type == t.type and gap(s, t) <= tol for s in seen)
        if count != 1:
            how = "not seen" if count == 0 else f"seen {count} times"
            raise Failed(f"the type-{t.type} cube at {xyz(t.position)} is {how} (within {1e3 * tol:.0f} mm)")
    return None, f"{len(truth)} of {len(truth)} cubes, each once, within {1e3 * worst:.1f} mm"


def _empty_table(plugin: Any, frame: RgbdFrame) -> tuple[None, str]:
    try:
        graph = plugin.perceive(check_scene_frame(frame))
    except registry.PluginError:
        raise
    except (ValueError, RuntimeError) as exc:  # a refusal: the service answers perception_failed
        return None, f"refused: {type(exc).__name__}: {exc}"
    if graph.entities:
        raise Failed(f"saw {len(graph.entities)} cubes on an empty table")
    return None, "an empty scene graph"


def _fused(
    plugin: Any, front: RgbdFrame, back: RgbdFrame, truth: list[EntityMsg], edge: float
) -> tuple[None, str]:
    views = [("front", check_scene_frame(front)), ("back", check_scene_frame(back))]
    answer = plugin.perceive_views(views)
    if not (isinstance(answer, tuple) and len(answer) == 2):
        raise Failed(f"perceive_views() returned {type(answer).__name__}, not (SceneGraph, dict)")
    graph, seen_in = answer
    if not isinstance(graph, SceneGraph) or not isinstance(seen_in, dict):
        raise Failed(f"perceive_views() returned ({type(graph).__name__}, {type(seen_in).__name__})")
    _seen_as_true(graph.entities, truth, edge)
    ids, names = {e.id for e in graph.entities}, {name for name, _ in views}
    strangers = sorted(set(seen_in) - ids)
    if strangers:
        raise Failed(f"views named for ids not in the graph: {strangers}")
    unknown = sorted({v for seen in seen_in.values() for v in seen} - names)
    if unknown:
        raise Failed(f"views {unknown} were not given (given: front, back)")
    return None, f"{len(ids)} cubes from two views, each once"


def check_perception(rows: Rows, plugin: Any, cell: CellDescription, n_types: int) -> None:
    timings: list[float] = []
    sights = _sights(cell, n_types)
    for sight in sights:
        graph = rows.check(
            f"perceive ({sight.label})", functools.partial(_perceive, plugin, sight.frame, timings)
        )
        if graph is None:
            continue
        seen = graph.entities
        rows.check(
            f"  every cube seen once, where it is ({sight.label})",
            functools.partial(_seen_as_true, seen, sight.truth, cell.cube_edge_m),
        )
        rows.check(f"  a physical scene ({sight.label})", functools.partial(physical, graph, cell))
    front, back = _cameras(cell)
    rows.check(
        "empty table: no cubes, or a refusal",
        functools.partial(_empty_table, plugin, front.render(SceneGraph(entities=[]))),
    )

    def timely() -> tuple[None, str]:
        if not timings:
            raise Failed("no frame was perceived")
        slowest = max(timings)
        if slowest > PERCEIVE_LIMIT_S:
            raise Failed(f"the slowest frame took {slowest:.1f} s (the contract: a second at 640x480)")
        return None, f"slowest {1e3 * slowest:.0f} ms"

    rows.check(f"answers within {PERCEIVE_LIMIT_S:.0f} s", timely)
    if isinstance(plugin, FusesViews):
        truth = sights[0].truth
        scene = SceneGraph(entities=truth)
        rows.check(
            "FusesViews: two views of one scene",
            functools.partial(
                _fused, plugin, front.render(scene), back.render(scene), truth, cell.cube_edge_m
            ),
        )
    else:
        rows.add("FusesViews", "SKIP", "not offered (optional: perceive_views)")
