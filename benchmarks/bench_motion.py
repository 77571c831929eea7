"""Planning time and limit use of the Panda pick-and-place planner on random requests.

    python benchmarks/bench_motion.py --plans 200

Each request picks the top cube of a 1-4 cube stack and puts it on a 0-3 cube stack, both at random
places and yaws in the paper's workspace (x in 0.3-0.7 m, y in -0.2-0.2 m, table top at z = 0.2 m),
starting from the ready pose. Timing covers ``plan`` (the ``JointTrajectory`` message included).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from pickgraph.plugins.motion import MotionError, PandaPickAndPlace, check_trajectory
from pickgraph.plugins.motion.kinematics import READY
from pickgraph.proto.motion import MotionRequest

TARGET_MS = 50.0
TABLE_Z = 0.2
CUBE = 0.02


def random_request(rng: np.random.Generator) -> MotionRequest:
    def cube_pose(cubes_below: int) -> dict:
        yaw = rng.uniform(-math.pi, math.pi)
        return {
            "position": (rng.uniform(0.3, 0.7), rng.uniform(-0.2, 0.2), TABLE_Z + CUBE * (cubes_below + 0.5)),
            "orientation": (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)),
        }

    pick = cube_pose(int(rng.integers(0, 4)))
    return MotionRequest(
        pick=pick,
        place=cube_pose(int(rng.integers(0, 4))),
        joint_positions=READY.tolist(),
        gripper_width=0.08,
        obstacles=[(pick["position"][0], pick["position"][1], pick["position"][2] - CUBE)],
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--plans", type=int, default=200, help="number of random pick-and-places (200)")
    parser.add_argument("--rate", type=float, default=250.0, help="trajectory sample rate in Hz (250)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (0)")
    args = parser.parse_args()

    rng = np.random.default_rng(args.seed)
    planner = PandaPickAndPlace(table_z=TABLE_Z, cube_size=CUBE, sample_rate_hz=args.rate)
    planner.plan(random_request(rng))  # warm-up: imports, caches

    times_ms: list[float] = []
    refusals: dict[str, int] = {}
    velocity_ratio = acceleration_ratio = 0.0
    for _ in range(args.plans):
        request = random_request(rng)
        start = time.perf_counter()
        try:
            trajectory = planner.plan(request)
        except MotionError as refusal:
            refusals[refusal.code] = refusals.get(refusal.code, 0) + 1
            continue
        times_ms.append(1e3 * (time.perf_counter() - start))
        report = check_trajectory(trajectory, TABLE_Z)
        velocity_ratio = max(velocity_ratio, report.velocity_ratio)
        acceleration_ratio = max(acceleration_ratio, report.acceleration_ratio)

    if not times_ms:
        print(f"all {args.plans} plans refused: {refusals}")
        return
    p50, p99, worst = np.percentile(times_ms, [50, 99, 100])
    print(f"plans: {len(times_ms)} planned, refused: {refusals or 'none'} (sample rate {args.rate:g} Hz)")
    print(
        f"planning time ms: p50 {p50:.1f}  p99 {p99:.1f}  max {worst:.1f}"
        f"  (p50/target {p50 / TARGET_MS:.2f}, p99/target {p99 / TARGET_MS:.2f}, target {TARGET_MS:g} ms)"
    )
    print(f"max |v|/limit {velocity_ratio:.4f}   max |a|/limit {acceleration_ratio:.4f}")


if __name__ == "__main__":
    main()
