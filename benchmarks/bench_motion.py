"""The Panda pick-and-place planner: planning time, limit use, clearance and robot time.

    python benchmarks/bench_motion.py                     # all three parts, as ./dev bench runs it
    python benchmarks/bench_motion.py --plans 200 --crowded 1000 --tasks 4

1. Planning time (``--plans`` random requests): the top cube of a 1-4 cube stack to a 0-3 cube
   stack at random places and yaws in the paper's workspace (x 0.3-0.7 m, y -0.2-0.2 m, table top
   z = 0.2 m), from the ready pose, other stacks around as the demo's tasks have them; ``plan``
   timed with the ``JointTrajectory`` message; p50 against the 50 ms target, and the worst use of
   the velocity, acceleration and jerk limits.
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
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests.clearance_check

from pickgraph.plugins.motion import MotionError, PandaPickAndPlace, check_trajectory
from pickgraph.plugins.motion.kinematics import READY
from pickgraph.proto.geometry import yaw_quaternion
from pickgraph.proto.messages import Pose
from pickgraph.proto.motion import MotionRequest
from tests.clearance_check import crowded_request, settled_clearance

TARGET_MS = 50.0
TARGET_ROBOT_S = 3.0
TABLE_Z = 0.2
CUBE = 0.02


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


def planning(args: argparse.Namespace) -> None:
    rng = np.random.default_rng(args.seed)
    planner = PandaPickAndPlace(table_z=TABLE_Z, cube_size=CUBE, sample_rate_hz=args.rate)
    planner.plan(random_request(rng))  # warm-up: imports, caches
    times_ms: list[float] = []
    cpu_ms: list[float] = []
    refusals: dict[str, int] = {}
    ratios = np.zeros(3)
    durations = []
    for _ in tqdm(range(args.plans), desc="planning", unit="plan", leave=False):
        request = random_request(rng)
        start, start_cpu = time.perf_counter(), time.process_time()
        try:
            trajectory = planner.plan(request)
        except MotionError as refusal:
            refusals[refusal.code] = refusals.get(refusal.code, 0) + 1
            continue
        times_ms.append(1e3 * (time.perf_counter() - start))
        cpu_ms.append(1e3 * (time.process_time() - start_cpu))
        report = check_trajectory(trajectory, TABLE_Z)
        ratios = np.maximum(ratios, [report.velocity_ratio, report.acceleration_ratio, report.jerk_ratio])
        durations.append(trajectory.duration)
    if not times_ms:
        print(f"all {args.plans} plans refused: {refusals}")
        return
    p50, p99, worst = np.percentile(times_ms, [50, 99, 100])
    print(f"plans: {len(times_ms)} planned, refused: {refusals or 'none'} (sample rate {args.rate:g} Hz)")
    print(
        f"planning time ms: p50 {p50:.1f}  p99 {p99:.1f}  max {worst:.1f}"
        f"  (p50/target {p50 / TARGET_MS:.2f}, p99/target {p99 / TARGET_MS:.2f}, target {TARGET_MS:g} ms)"
    )
    cpu_p50 = float(np.median(cpu_ms))
    print(
        f"planning CPU time ms (this process, less sensitive to a loaded machine): p50 {cpu_p50:.1f}"
        f"  (p50/target {cpu_p50 / TARGET_MS:.2f})"
    )
    print(f"max |v|/limit {ratios[0]:.4f}   max |a|/limit {ratios[1]:.4f}   max |j|/limit {ratios[2]:.4f}")
    print(f"trajectory duration s: mean {np.mean(durations):.2f}  max {np.max(durations):.2f}")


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
    parser.add_argument("--plans", type=int, default=200, help="random requests timed (200)")
    parser.add_argument(
        "--crowded", type=int, default=1000, help="crowded requests checked for clearance (1000)"
    )
    parser.add_argument("--tasks", type=int, default=4, help="demo tasks run in the sapien cell (4)")
    parser.add_argument("--rate", type=float, default=250.0, help="trajectory sample rate in Hz (250)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (0)")
    args = parser.parse_args()
    if args.plans:
        planning(args)
    if args.crowded:
        keeping_clear(args)
    if args.tasks:
        robot_time(args)


if __name__ == "__main__":
    main()
