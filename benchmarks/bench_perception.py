"""How well the ``hsv`` perception plugin reads scenes back from ray-cast RGB-D frames.

    python benchmarks/bench_perception.py --scenes 100

Each scene is a generated task (``--objects``, 4 types, 1-4 stacks, stacks at least ``--spacing`` m
apart); its objects and, separately, its goals are drawn by the ``RayCastCamera`` of the cells
(640x480 unless ``--size``, the default camera, colour noise 2 counts, depth noise 0.5 mm) and
read back. A seen cube matches a true one of its type within 5 mm (greedily, nearest first). Printed: recall
(true cubes found), precision (seen cubes that are true), position and yaw errors of the matches,
and the time per frame. Figures only; nothing passes or fails.
"""

from __future__ import annotations

import argparse
import math
import time
import tracemalloc

import numpy as np

from pickgraph.plugins.perception.hsv import HsvDepthPerception
from pickgraph.plugins.sim.camera import RayCastCamera, default_camera
from pickgraph.policy.generator import TaskSpec, sample_task
from pickgraph.proto.geometry import quaternion_to_matrix, wrap_quarter_turn
from pickgraph.proto.messages import EntityMsg, SceneGraph
from pickgraph.service.convert import graph_of

MATCH_M = 0.005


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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scenes", type=int, default=100)
    parser.add_argument("--objects", type=int, default=12, help="objects per task (default %(default)s)")
    parser.add_argument("--spacing", type=float, default=0.05, help="least distance between stacks (m)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--size", default="640x480", help="frame WIDTHxHEIGHT (default %(default)s)")
    args = parser.parse_args(argv)

    rng = np.random.default_rng(args.seed)
    spec = TaskSpec(
        type_slots=5, types=(4, 4), objects=(args.objects,) * 2, region="anywhere", stack_spacing=args.spacing
    )
    width, height = (int(n) for n in args.size.lower().split("x"))
    camera = RayCastCamera(
        default_camera(width, height), width, height, colour_noise=2.0, depth_noise_m=0.0005
    )
    perception = HsvDepthPerception(types=5)
    true_count = seen_count = 0
    errors_mm: list[float] = []
    yaw_errors_deg: list[float] = []
    times: list[float] = []
    peak_mb = 0.0
    for _ in range(args.scenes):
        graph = graph_of(sample_task(spec, rng))
        for kind in ("object", "goal"):
            truth = [e for e in graph.entities if e.kind == kind]
            frame = camera.render(SceneGraph(entities=truth), rng)
            tracemalloc.start()
            start = time.perf_counter()
            seen = perception.perceive(frame).entities
            times.append(time.perf_counter() - start)
            peak_mb = max(peak_mb, tracemalloc.get_traced_memory()[1] / 2**20)
            tracemalloc.stop()
            pairs = match(truth, seen)
            true_count += len(truth)
            seen_count += len(seen)
            errors_mm += [1e3 * float(np.linalg.norm(np.subtract(t.position, s.position))) for t, s in pairs]
            yaw_errors_deg += [abs(math.degrees(wrap_quarter_turn(_yaw(t) - _yaw(s)))) for t, s in pairs]
    found = len(errors_mm)
    print(f"{args.scenes} tasks of {args.objects} objects, 4 types, stacks >= {args.spacing} m apart:")
    print(f"{true_count} true cubes in {2 * args.scenes} frames (objects and goals apart), {seen_count} seen")
    print(f"recall {found / true_count:.3f}   precision {found / max(seen_count, 1):.3f}")
    p50, p95, worst = np.percentile(errors_mm, [50, 95, 100])
    print(f"position error of matches: p50 {p50:.2f} mm  p95 {p95:.2f} mm  max {worst:.2f} mm")
    p50, p95 = np.percentile(yaw_errors_deg, [50, 95])
    print(f"yaw error (modulo 90 deg): p50 {p50:.2f} deg  p95 {p95:.2f} deg")
    per_frame_ms = np.median(times) * 1e3
    print(f"perceive per {width}x{height} frame: p50 {per_frame_ms:.0f} ms, peak memory {peak_mb:.0f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
