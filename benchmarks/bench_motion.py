"""The Panda pick-and-place planner: its timings side by side, planning time, limit use,
clearance and robot time.

    python benchmarks/bench_motion.py                     # all three parts, as ./dev bench runs it
    python benchmarks/bench_motion.py --plans 200 --crowded 1000 --tasks 4

1. Timings side by side (``--plans`` random requests): the top cube of a 1-4 cube stack to a 0-3
   cube stack at random places and yaws in the paper's workspace (x 0.3-0.7 m, y -0.2-0.2 m,
   table top z = 0.2 m), from the ready pose, other stacks around as the demo's tasks have them.
   Each request is planned (a) with the shipped timing (``timing="toppra"``: TOPP-RA through the
   via points, jerk bounded by averaging the time law) and (b) with the double-S
   (``timing="double_s"``: every segment from rest to rest), both sampled at 1 kHz; (c) is the
   time-optimal lower bound of (a)'s own joint paths under the velocity and acceleration limits
   alone (toppra, no jerk limit, no margin, a 1000-interval grid; the same waits). Per timing:
   robot time per pick-and-place (motion and waits) against the 2.3 s target, the worst use of
   the velocity, acceleration and jerk limits on the 1 kHz samples (for (c), its constant
   accelerations sampled at 1 kHz, the jerk as their differences: unbounded in principle) and
   planning time, p50 against the 50 ms target; then each segment's mean time in each, (c) being
   the time the bound law of the segment's motion spends in it.
2. Keeping clear (``--crowded`` requests): neighbouring stacks (up to 4 high) 5-8 cm from the pick
   and the place; each plan is checked independently against Franka's capsules (exact
   capsule-box distances, not the planner's sphere cover, on the 250 Hz samples with the motion
   between them allowed for, and again at 1 kHz on a finer grid where that check says no): a plan
   that comes closer than 1 cm to a
   cube other than the picked one (its supports: closer than 1 mm) counts as a collision. Each
   request should be planned clear or refused with ``no_clearance``.
3. Robot time (``--tasks`` demo tasks, 12 cubes of 4 types, seeds 0..): the closed loop of the demo
   in-process (the shipped model with its guard deciding, the ``panda`` plugin planning, the
   ``sapien`` physics cell executing) — mean robot time per pick-and-place against 3.0 s, goals
   filled, and the cubes knocked.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests.clearance_check

from pickgraph.plugins.motion import MotionError, PandaPickAndPlace, check_trajectory
from pickgraph.plugins.motion.kinematics import LIMITS, READY
from pickgraph.plugins.motion.timing import TimedPath, time_optimal_bound
from pickgraph.plugins.motion.trajectory import SampledTrajectory
from pickgraph.proto.geometry import yaw_quaternion
from pickgraph.proto.messages import Pose
from pickgraph.proto.motion import MotionRequest
from tests.clearance_check import crowded_request, settled_clearance

TARGET_MS = 50.0
TARGET_ROBOT_S = 3.0
TARGET_PICK_AND_PLACE_S = 2.3
TABLE_Z = 0.2
CUBE = 0.02
SEGMENTS = ("pre_grasp", "descend", "close", "lift", "transfer", "descend_place", "open", "retreat")
WAITS = ("close", "open")


def random_request(rng: np.random.Generator) -> MotionRequest:
    def stack(cubes: int, x: float, y: float) -> list[tuple[float, float, float]]:
        return [(x, y, TABLE_Z + CUBE * (level + 0.5)) for level in range(cubes)]

    pick_at = (rng.uniform(0.3, 0.7), rng.uniform(-0.2, 0.2))
    place_at = (rng.uniform(0.3, 0.7), rng.uniform(-0.2, 0.2))
    pick_stack = stack(int(rng.integers(1, 5)), *pick_at)
    place_stack = stack(int(rng.integers(0, 4)), *place_at)
    obstacles = pick_stack + place_stack
    for _ in range(int(rng.integers(0, 4))):
        obstacles += stack(int(rng.integers(1, 4)), rng.uniform(0.3, 0.7), rng.uniform(-0.2, 0.2))
    top = place_stack[-1][2] + CUBE if place_stack else TABLE_Z + CUBE / 2
    return MotionRequest(
        pick={"position": pick_stack[-1], "orientation": yaw_quaternion(rng.uniform(-math.pi, math.pi))},
        place={"position": (*place_at, top), "orientation": yaw_quaternion(rng.uniform(-math.pi, math.pi))},
        joint_positions=READY.tolist(),
        gripper_width=0.08,
        obstacles=obstacles,
    )


@dataclass
class _Tally:
    """One timing's figures over the requests that every timing planned."""

    robot_s: list[float] = field(default_factory=list)
    waits_s: list[float] = field(default_factory=list)
    plan_ms: list[float] = field(default_factory=list)
    ratios: np.ndarray = field(default_factory=lambda: np.zeros(3))
    segments: dict[str, list[float]] = field(default_factory=lambda: {name: [] for name in SEGMENTS})

    def add(self, robot: float, waits: float, plan_ms: float, ratios: tuple[float, ...], spans: dict) -> None:
        self.robot_s.append(robot)
        self.waits_s.append(waits)
        self.plan_ms.append(plan_ms)
        self.ratios = np.maximum(self.ratios, ratios)
        for name in SEGMENTS:
            self.segments[name].append(spans.get(name, math.nan))


def _spans(samples: SampledTrajectory) -> dict[str, float]:
    return {segment.name: segment.t_end - segment.t_start for segment in samples.segments}


def _bound(samples: SampledTrajectory) -> tuple[float, float, float, tuple[float, float, float], dict]:
    """(c) for a TOPP-RA plan: robot time, waits, the bound's own planning time (ms), its limit
    use at 1 kHz and its segment times."""
    start = time.perf_counter()
    robot = waits = 0.0
    spans = {name: duration for name, duration in _spans(samples).items() if name in WAITS}
    ratios = np.zeros(3)
    for piece in samples.pieces:
        if not isinstance(piece, TimedPath):
            robot += piece.duration
            waits += piece.duration if piece.name in WAITS else 0.0
            if piece.name not in WAITS:  # the wait for the fingers to open, before a motion
                spans[piece.name] = spans.get(piece.name, 0.0) + piece.duration
            continue
        law = time_optimal_bound(piece.path, LIMITS)
        robot += law.duration
        begin = 0.0
        for name, end, _ in piece.path.marks:
            t_end = float(np.interp(end, law.s, law.t))
            spans[name] = spans.get(name, 0.0) + t_end - begin
            begin = t_end
        t = np.append(np.arange(0.0, law.duration, 1e-3), law.duration)
        _, _, s, sd, sdd = law.evaluate(t)
        velocity = piece.path(s, 1) * sd[:, None]
        acceleration = piece.path(s, 2) * (sd**2)[:, None] + piece.path(s, 1) * sdd[:, None]
        jerk = np.diff(acceleration, axis=0) / np.diff(t)[:, None]
        ratios = np.maximum(
            ratios,
            [
                np.max(np.abs(velocity) / LIMITS.velocity),
                np.max(np.abs(acceleration) / LIMITS.acceleration),
                np.max(np.abs(jerk) / LIMITS.jerk),
            ],
        )
    use = (float(ratios[0]), float(ratios[1]), float(ratios[2]))
    return robot, waits, 1e3 * (time.perf_counter() - start), use, spans


def timings(args: argparse.Namespace) -> None:
    rng = np.random.default_rng(args.seed)
    options = {"table_z": TABLE_Z, "cube_size": CUBE, "sample_rate_hz": 1000.0}
    if args.gripper_time is not None:
        options["gripper_time"] = args.gripper_time
    planners = {
        "(a) toppra (shipped)": PandaPickAndPlace(timing="toppra", **options),
        "(b) double-S": PandaPickAndPlace(timing="double_s", **options),
    }
    for planner in planners.values():
        planner.plan(random_request(rng))  # warm-up: imports, caches
    tallies = {name: _Tally() for name in [*planners, "(c) time-optimal bound of (a)'s paths"]}
    refusals: dict[str, int] = {}
    all_ok = True
    unbounded = 0
    for _ in tqdm(range(args.plans), desc="timings", unit="request", leave=False):
        request = random_request(rng)
        planned = {}
        try:
            for name, planner in planners.items():
                start = time.perf_counter()
                samples = planner.plan_samples(request)
                planned[name] = (samples, 1e3 * (time.perf_counter() - start))
        except MotionError as refusal:
            refusals[refusal.code] = refusals.get(refusal.code, 0) + 1
            continue
        for name, (samples, plan_ms) in planned.items():
            report = check_trajectory(samples.to_message(), TABLE_Z)
            all_ok &= report.ok
            spans = _spans(samples)
            waits = sum(spans.get(wait, 0.0) for wait in WAITS)
            ratios = (report.velocity_ratio, report.acceleration_ratio, report.jerk_ratio)
            tallies[name].add(float(samples.times[-1]), waits, plan_ms, ratios, spans)
        try:
            robot, waits, bound_ms, ratios, spans = _bound(planned["(a) toppra (shipped)"][0])
        except RuntimeError:  # toppra's solver failed on every grid of the bound
            unbounded += 1
            robot, waits, bound_ms, ratios, spans = math.nan, math.nan, math.nan, (0.0, 0.0, 0.0), {}
        tallies["(c) time-optimal bound of (a)'s paths"].add(robot, waits, bound_ms, ratios, spans)
    count = len(tallies["(b) double-S"].robot_s)
    print(
        f"timings: {args.plans} random requests from the ready pose, {count} planned by both, refused: "
        f"{refusals or 'none'}; trajectories sampled at 1 kHz"
        + (f"; gripper_time {args.gripper_time:g} s" if args.gripper_time is not None else "")
    )
    print(
        f"{'timing':40s} {'robot s':>8s} {'motion s':>9s} {'waits s':>8s} {'max s':>6s}"
        f" {'|v|/lim':>8s} {'|a|/lim':>8s} {'|j|/lim':>8s} {'plan p50 ms':>12s} {'p99 ms':>7s}"
    )
    for name, tally in tallies.items():
        robot, waits = float(np.nanmean(tally.robot_s)), float(np.nanmean(tally.waits_s))
        p50, p99 = np.nanpercentile(tally.plan_ms, [50, 99])
        v, a, j = tally.ratios
        jerk = f"{j:8.2f}" if j < 100 else f"{j:8.0f}"
        print(
            f"{name:40s} {robot:8.3f} {robot - waits:9.3f} {waits:8.3f} {np.nanmax(tally.robot_s):6.2f}"
            f" {v:8.4f} {a:8.4f} {jerk} {p50:12.1f} {p99:7.1f}"
        )
    if unbounded:
        print(f"(c) left out for {unbounded} requests: toppra's solver failed on every grid of the bound")
    shipped = float(np.mean(tallies["(a) toppra (shipped)"].robot_s))
    print(
        f"shipped robot time per pick-and-place {shipped:.3f} s"
        f" against the target {TARGET_PICK_AND_PLACE_S:g} s"
        f" ({'met' if shipped <= TARGET_PICK_AND_PLACE_S else 'not met'}); every limit met on every"
        f" 1 kHz sample of (a) and (b): {'yes' if all_ok else 'NO'}"
    )
    print("planning time of (c): the bound's own TOPP-RA runs, given (a)'s paths")
    bound = tallies["(c) time-optimal bound of (a)'s paths"]
    print(f"{'segment, mean s':16s} {'(a)':>7s} {'(b)':>7s} {'(c)':>7s} {'(a)/(c)':>8s} {'(b)/(c)':>8s}")
    for segment in SEGMENTS:
        a = float(np.nanmean(tallies["(a) toppra (shipped)"].segments[segment]))
        b = float(np.nanmean(tallies["(b) double-S"].segments[segment]))
        c = float(np.nanmean(bound.segments[segment]))
        print(f"{segment:16s} {a:7.3f} {b:7.3f} {c:7.3f} {a / c:8.2f} {b / c:8.2f}")


def keeping_clear(args: argparse.Namespace) -> None:
    rng = np.random.default_rng(args.seed + 1)
    planner = PandaPickAndPlace(table_z=TABLE_Z, cube_size=CUBE)
    outcomes = {"planned clear": 0, "refused no_clearance": 0, "refused otherwise": 0, "collided": 0}
    tightest = math.inf
    for _ in tqdm(range(args.crowded), desc="crowded", unit="plan", leave=False):
        request = crowded_request(rng)
        try:
            margin = settled_clearance(request, planner)
        except MotionError as refusal:
            outcomes["refused no_clearance" if refusal.code == "no_clearance" else "refused otherwise"] += 1
            continue
        tightest = min(tightest, margin)
        outcomes["collided" if margin < 0.0 else "planned clear"] += 1
    print(f"crowded requests: {args.crowded}: " + ", ".join(f"{k} {v}" for k, v in outcomes.items()))
    print(f"  tightest margin of a planned motion over its requirement: {1e3 * tightest:.2f} mm")


def robot_time(args: argparse.Namespace) -> None:
    from pickgraph.plugins import registry
    from pickgraph.policy.generator import TaskSpec, sample_unfiltered_task
    from pickgraph.policy.planner import Planner
    from pickgraph.proto.cell import CellDescription
    from pickgraph.service.convert import graph_of, scene_of_goal

    policy = Planner.load(None)
    motion = registry.load("motion", "panda")
    per_pick: list[float] = []
    plan_ms: list[float] = []
    knocked: list[str] = []
    filled_total = goals_total = refused = 0
    for seed in tqdm(range(args.tasks), desc="demo tasks", unit="task", leave=False):
        spec = TaskSpec(
            type_slots=policy.n_types, types=(4, 4), objects=(12, 12), region="anywhere",
            max_stack=CellDescription.default().max_stack_cubes,
        )  # fmt: skip
        graph = graph_of(sample_unfiltered_task(spec, np.random.default_rng(seed)))
        cell = registry.load("sim", "sapien")
        cell.reset(graph)
        goal = cell.goal_configuration()
        for _ in range(30):
            current = cell.observe()
            decision = policy.decide(scene_of_goal(goal, current))
            if decision.status != "ok" or decision.object is None or decision.target is None:
                break
            position, orientation = decision.target
            picked = Pose(position=decision.object.position, orientation=decision.object.orientation)
            put = Pose(position=position, orientation=orientation)
            request = MotionRequest.among(picked, put, cell.joint_positions, current)
            start = time.perf_counter()
            try:
                trajectory = motion.plan(request)
            except MotionError as refusal:
                print(f"  task {seed}: {decision.object.id} refused: {refusal}")
                refused += 1
                break
            plan_ms.append(1e3 * (time.perf_counter() - start))
            report = cell.execute(trajectory)
            per_pick.append(report.duration_s)
            knocked += [f"task {seed}: {cube} (moving {decision.object.id})" for cube in report.knocked]
        final = cell.observe()
        cell.close()
        for g in goal.entities:
            goals_total += 1
            filled_total += any(
                e.type == g.type and np.linalg.norm(np.subtract(e.position, g.position)) < CUBE / 2
                for e in final.entities
            )
    mean = float(np.mean(per_pick))
    print(
        f"demo tasks: {args.tasks} x 12 cubes of 4 types in the sapien cell: {len(per_pick)} "
        f"pick-and-places, goals filled {filled_total}/{goals_total}, motions refused {refused}"
    )
    print(
        f"robot time per pick-and-place s: mean {mean:.2f}  max {np.max(per_pick):.2f}"
        f"  (mean/target {mean / TARGET_ROBOT_S:.2f}, target {TARGET_ROBOT_S:g} s)"
    )
    loop_p50 = float(np.median(plan_ms))
    print(f"planning time in the loop ms: p50 {loop_p50:.1f} (p50/target {loop_p50 / TARGET_MS:.2f})")
    print(f"cubes knocked: {len(knocked)}" + "".join(f"\n  {k}" for k in knocked))


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--plans", type=int, default=200, help="random requests planned with each timing (200)"
    )
    parser.add_argument(
        "--gripper-time",
        type=float,
        default=None,
        help="a fixed gripper_time, s (default: the Franka Hand's modelled waits)",
    )
    parser.add_argument(
        "--crowded", type=int, default=1000, help="crowded requests checked for clearance (1000)"
    )
    parser.add_argument("--tasks", type=int, default=4, help="demo tasks run in the sapien cell (4)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (0)")
    args = parser.parse_args()
    if args.plans:
        timings(args)
    if args.crowded:
        keeping_clear(args)
    if args.tasks:
        robot_time(args)


if __name__ == "__main__":
    main()
