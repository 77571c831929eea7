"""A robot's closed loop over many seeds: ``pickgraph demo --robot NAME`` for each seed, in process.

Runs one episode per seed (the demo's default task: 12 cubes of 4 types, the ``sapien`` physics
cell, the robot's preset motion plugin, the shipped model, guard on; ``--rgbd``: the service sees
ray-cast camera pictures instead of scene graphs) and prints one row per episode: how it ended,
goals filled, set-asides, the cubes the cell reports knocked, robot time and wall time; then the
totals (completed, knocked) and each episode that did not complete with its reason. The issue's
target for the xArm 6: 30/30 completed with each path, nothing knocked.

    .venv/bin/python benchmarks/arm_demos.py --robot xarm6 --seeds 0 29
    .venv/bin/python benchmarks/arm_demos.py --robot xarm6 --seeds 0 29 --rgbd
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import get_args

from pickgraph.demo import DemoSettings, SetUpError, play
from pickgraph.episode import RobotName
from pickgraph.policy.planner import Planner
from pickgraph.policy.table import table_of
from pickgraph.policy.threads import configure_threads
from pickgraph.proto.cell import CellDescription


def main(argv: list[str] | None = None) -> int:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("--robot", choices=get_args(RobotName), default="xarm6")
    parser.add_argument(
        "--seeds", nargs=2, type=int, default=(0, 29), metavar=("FIRST", "LAST"), help="seeds, inclusive"
    )
    parser.add_argument("--rgbd", action="store_true", help="the camera path (ray-cast pictures)")
    parser.add_argument("--logs", type=Path, default=None, help="write each episode's steps here")
    args = parser.parse_args(argv)

    configure_threads(1)
    description = CellDescription.default()
    planner = Planner.load(None, table=table_of(description))
    if args.logs:
        args.logs.mkdir(parents=True, exist_ok=True)
    print(f"robot {args.robot}, {'camera (--rgbd)' if args.rgbd else 'scene graph'} path")
    print("seed  ended          goals  set-asides  knocked        robot s  wall s")
    completed, knocked, failed = 0, 0, []
    seeds = range(args.seeds[0], args.seeds[1] + 1)
    for seed in seeds:
        options = DemoSettings(robot=args.robot, seed=seed, rgbd=args.rgbd)
        lines: list[str] = []
        started = time.perf_counter()
        try:
            report = play(options, description, planner, say=lines.append)
        except SetUpError as exc:
            print(f"error: seed {seed}: {exc}", file=sys.stderr)
            return 2
        wall = time.perf_counter() - started
        if args.logs:
            (args.logs / f"{args.robot}-{'rgbd' if args.rgbd else 'graph'}-{seed}.txt").write_text(
                "\n".join(lines) + "\n"
            )
        completed += report.completed
        knocked += len(report.knocked)
        if not report.completed:
            failed.append(f"  seed {seed}: {report.ended}: {report.stopped}")
        print(
            f"{seed:4d}  {report.ended or '-':14s} {report.filled:2d}/{report.goals:<2d}  "
            f"{report.set_asides:10d}  {', '.join(report.knocked) or '-':14s} {report.robot_s:7.1f}  "
            f"{wall:6.1f}",
            flush=True,
        )
    print(f"completed {completed}/{len(seeds)}, cubes knocked {knocked}")
    print("\n".join(failed))
    return 0 if completed == len(seeds) and knocked == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
