"""How well and how fast the ``hsv`` perception plugin reads scenes back from ray-cast RGB-D frames.

    python benchmarks/bench_perception.py --scenes 100                  # accuracy and time per frame
    python benchmarks/bench_perception.py --scenes 30 --light 3000,0.4  # under a warm, dim light
    python benchmarks/bench_perception.py --scenes 30 --decision        # frame(s) to a decision

Each scene is a generated task (``--objects``, ``--types`` types, 1-4 stacks, stacks at least
``--spacing`` m apart); its objects and, separately, its goals are drawn by the ``RayCastCamera``
with the default cell's fixed camera (640x480 unless ``--size``, colour noise 2 counts, depth noise
0.5 mm), recoloured by ``--light KELVIN,BRIGHTNESS`` if given, and read back. A seen cube matches a
true one of its type within 5 mm (greedily, nearest first). Printed: recall (true cubes found),
precision (seen cubes that are true), cubes left out as cut by the border, frames read whole,
position and yaw errors of the matches, and the time per frame (timed apart from the memory
measurement: tracemalloc slows numpy's small allocations several-fold).

``--decision``: the goal configuration is read once (as a client memorises it); then, timed, one
frame of the current cubes is read and the shipped model decides (in-process: perception +
planner, no transport), and the same with three views of the instant fused (the fixed camera and
two wrist views). Printed with their ratios to the targets (30 ms and 100 ms p50), as wall time
and as the CPU time of the one thread doing the work (torch and opencv on one thread): on a
machine shared with other work the wall time is the CPU time plus waiting. Figures only; nothing
passes or fails.
"""

from __future__ import annotations

import argparse
import math
import time
import tracemalloc

import numpy as np

from pickgraph.plugins.perception.fusion import perceive_views
from pickgraph.plugins.perception.hsv import HsvDepthPerception
from pickgraph.plugins.sim.camera import RayCastCamera, under_light
from pickgraph.policy.generator import TaskSpec, sample_task
from pickgraph.proto.cell import CellDescription, look_at, matrix_pose, pose_matrix
from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.geometry import quaternion_to_matrix, wrap_quarter_turn
from pickgraph.proto.messages import EntityMsg, Pose, SceneGraph
from pickgraph.service.convert import graph_of, scene_of_goal

MATCH_M = 0.005
DECISION_TARGET_MS = 30.0
FUSED_TARGET_MS = 100.0


def _yaw(entity: EntityMsg) -> float:
    rotation = quaternion_to_matrix(entity.orientation)
    return math.atan2(rotation[1, 0], rotation[0, 0])


def match(truth: list[EntityMsg], seen: list[EntityMsg]) -> list[tuple[EntityMsg, EntityMsg]]:
    pairs = sorted(
        (float(np.linalg.norm(np.subtract(t.position, s.position))), i, j)
        for i, t in enumerate(truth)
        for j, s in enumerate(seen)
        if t.type == s.type
    )
    used_t, used_s, out = set(), set(), []
    for distance, i, j in pairs:
        if distance <= MATCH_M and i not in used_t and j not in used_s:
            used_t.add(i)
            used_s.add(j)
            out.append((truth[i], seen[j]))
    return out


def _wrist_link_pose(cell: CellDescription, position: tuple[float, float, float]) -> Pose:
    """The hand pose from which the wrist camera at ``position`` looks at the workspace's centre."""
    spec = cell.camera("wrist")
    assert spec.mount_pose is not None
    camera = pose_matrix(look_at(position, (0.5, 0.0, cell.table_z_m)))
    return matrix_pose(camera @ np.linalg.inv(pose_matrix(spec.mount_pose)))


def _frames(args: argparse.Namespace, cell: CellDescription):
    """(truth, frame) pairs: each task's goals, then its objects."""
    rng = np.random.default_rng(args.seed)
    spec = TaskSpec(
        type_slots=5,
        types=(args.types,) * 2,
        objects=(args.objects,) * 2,
        region="anywhere",
        stack_spacing=args.spacing,
    )
    width, height = (int(n) for n in args.size.lower().split("x"))
    fixed = cell.camera("fixed").model_copy(update={"width": width, "height": height})
    scale = width / cell.camera("fixed").width
    k = fixed.intrinsics
    fixed = fixed.model_copy(
        update={
            "intrinsics": k.model_copy(
                update={"fx": k.fx * scale, "fy": k.fy * scale, "cx": k.cx * scale, "cy": k.cy * scale}
            )
        }
    )
    camera = RayCastCamera(
        fixed.camera_info(), width, height, colour_noise=2.0, depth_noise_m=0.0005, cell=cell
    )
    for _ in range(args.scenes):
        graph = graph_of(sample_task(spec, rng))
        for kind in ("goal", "object"):
            truth = [e for e in graph.entities if e.kind == kind]
            frame = camera.render(SceneGraph(entities=truth), rng)
            if args.light:
                kelvin, brightness = (float(v) for v in args.light.split(","))
                frame = under_light(frame, kelvin, brightness)
            yield truth, frame


def accuracy(args: argparse.Namespace) -> None:
    cell = CellDescription.default()
    perception = HsvDepthPerception(cell=cell, n_types=5)
    true_count = seen_count = cut_count = whole = frames = 0
    errors_mm: list[float] = []
    yaw_errors_deg: list[float] = []
    times: list[float] = []
    cpu: list[float] = []
    peak_mb = 0.0
    for truth, frame in _frames(args, cell):
        start, start_cpu = time.perf_counter(), time.thread_time()
        reading = perception.read(frame)
        times.append(time.perf_counter() - start)
        cpu.append(time.thread_time() - start_cpu)
        if frames < 4:
            tracemalloc.start()
            perception.read(frame)
            peak_mb = max(peak_mb, tracemalloc.get_traced_memory()[1] / 2**20)
            tracemalloc.stop()
        seen = reading.graph().entities
        pairs = match(truth, seen)
        frames += 1
        true_count += len(truth)
        seen_count += len(seen)
        cut_count += len(reading.cut)
        whole += len(pairs) == len(truth) == len(seen)
        errors_mm += [1e3 * float(np.linalg.norm(np.subtract(t.position, s.position))) for t, s in pairs]
        yaw_errors_deg += [abs(math.degrees(wrap_quarter_turn(_yaw(t) - _yaw(s)))) for t, s in pairs]
    found = len(errors_mm)
    light = f", light {args.light} (kelvin, brightness)" if args.light else ""
    tasks = f"{args.scenes} tasks of {args.objects} objects, {args.types} types"
    print(f"{tasks}, stacks >= {args.spacing} m apart{light}:")
    counts = f"{true_count} true cubes in {frames} frames (objects and goals apart), {seen_count} seen"
    print(f"{counts}, {cut_count} cut")
    recall, precision = found / true_count, found / max(seen_count, 1)
    print(f"recall {recall:.3f}   precision {precision:.3f}   frames whole {whole}/{frames}")
    if errors_mm:
        p50, p95, worst = np.percentile(errors_mm, [50, 95, 100])
        print(f"position error of matches: p50 {p50:.2f} mm  p95 {p95:.2f} mm  max {worst:.2f} mm")
        p50, p95 = np.percentile(yaw_errors_deg, [50, 95])
        print(f"yaw error (modulo 90 deg): p50 {p50:.2f} deg  p95 {p95:.2f} deg")
    wall, on_cpu = np.median(times) * 1e3, np.median(cpu) * 1e3
    timing = f"p50 {wall:.1f} ms wall, {on_cpu:.1f} ms CPU"
    print(f"perceive per {args.size} frame: {timing}; peak memory {peak_mb:.0f} MB")


def decision(args: argparse.Namespace) -> None:
    import cv2

    from pickgraph.policy.planner import Planner
    from pickgraph.policy.threads import configure_threads

    configure_threads(1)  # one thread for torch and opencv: CPU time is then the work's own
    cv2.setNumThreads(1)
    cell = CellDescription.default()
    perception = HsvDepthPerception(cell=cell, n_types=5)
    planner = Planner.load()
    wrist_poses = [_wrist_link_pose(cell, (0.5, 0.3, 0.75)), _wrist_link_pose(cell, (0.85, 0.0, 0.75))]
    one_ms: list[tuple[float, float]] = []
    fused_ms: list[tuple[float, float]] = []
    refused = 0
    goal: SceneGraph | None = None
    for truth, frame in _frames(args, cell):
        if goal is None:  # the goal configuration, memorised once per task
            goal = perception.perceive(frame)
            continue
        scene = SceneGraph(entities=truth)
        wrist_frames: list[tuple[str, RgbdFrame]] = [
            (
                f"wrist{k}",
                RayCastCamera.of(cell, "wrist", pose, colour_noise=2.0, depth_noise_m=0.0005).render(scene),
            )
            for k, pose in enumerate(wrist_poses)
        ]
        for views, times in (([("fixed", frame)], one_ms), ([("fixed", frame), *wrist_frames], fused_ms)):
            start, start_cpu = time.perf_counter(), time.thread_time()
            try:
                current = (
                    perception.perceive(frame)
                    if len(views) == 1
                    else perceive_views(perception, views).graph()
                )
                planner.decide(scene_of_goal(goal, current, cell.cube_edge_m))
            except ValueError:  # the scene could not be decided on (e.g. a count mismatch)
                refused += 1
            times.append((time.perf_counter() - start, time.thread_time() - start_cpu))
        goal = None
    print(
        f"{len(one_ms)} decisions on tasks of {args.objects} objects ({refused} refused by the scene checks)"
    )
    for what, measured, target in (
        ("one frame", one_ms, DECISION_TARGET_MS),
        ("three fused views", fused_ms, FUSED_TARGET_MS),
    ):
        wall, on_cpu = (float(np.median(column)) * 1e3 for column in zip(*measured, strict=True))
        print(
            f"{what} to a decision: p50 {wall:.1f} ms wall ({wall / target:.2f}x the {target:.0f} ms "
            f"target), {on_cpu:.1f} ms CPU ({on_cpu / target:.2f}x)"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scenes", type=int, default=100)
    parser.add_argument("--objects", type=int, default=12, help="objects per task (default %(default)s)")
    parser.add_argument(
        "--types", type=int, default=4, help="types per task, at most 5 (default %(default)s)"
    )
    parser.add_argument("--spacing", type=float, default=0.05, help="least distance between stacks (m)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--size", default="640x480", help="frame WIDTHxHEIGHT (default %(default)s)")
    parser.add_argument("--light", default=None, help="KELVIN,BRIGHTNESS of the light (default: white, 1)")
    parser.add_argument(
        "--decision", action="store_true", help="time frames to decisions (perception + planner)"
    )
    args = parser.parse_args(argv)
    decision(args) if args.decision else accuracy(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
