"""Decision time with the task's outlook (the fewest set-asides), in-process, on 18-cube tasks.

Prints p50 / p99 of ``Planner.decide`` (guard on: the outlook, the guard's checks, both GNNs) over
the paper's filtered Table I tasks and over unfiltered draws (most need set-asides), the largest
number of states the search visited, and the ratio of the filtered p50 to ``--baseline-ms`` (the
guarded decision before set-asides existed: 0.62 ms p50 in docs/results/bench_policy.txt; rerun the
old commit's planner on the same machine for a fair ratio, as docs/results.md does).

    .venv/bin/python benchmarks/bench_outlook.py --tasks 200
    .venv/bin/python benchmarks/bench_outlook.py --census   # what unfiltered tasks need
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pickgraph.policy.generator import TaskSpec, sample_task, sample_unfiltered_task
from pickgraph.policy.guard import GUARD_SEARCH_BUDGET
from pickgraph.policy.planner import Planner
from pickgraph.policy.rules import TaskState
from pickgraph.policy.search import Feasibility
from pickgraph.policy.threads import configure_threads


def _times(planner: Planner, scenes: list, repeats: int) -> tuple[np.ndarray, int]:
    out, most = [], 0
    for scene in scenes:
        for _ in range(repeats):
            t0 = time.perf_counter()
            decision = planner.decide(scene)
            out.append(time.perf_counter() - t0)
        if decision.outlook is not None:
            most = max(most, decision.outlook.visited)
    return np.array(out) * 1e3, most


def census(draws: int) -> None:
    """Per task size: the share of unfiltered draws direct moves finish, the fewest set-asides the
    draws need, and what the exact search costs (no budget)."""
    print(f"unfiltered draws ({draws} each, seed 0): direct share, set-asides mean / max, search ms, states")
    for n, types in ((6, 2), (12, 4), (18, 4), (18, 8)):
        spec = TaskSpec(type_slots=8, types=(types, types), objects=(n, n), region="anywhere")
        rng = np.random.default_rng(0)
        needed, ms, states = [], [], []
        for _ in range(draws):
            state = TaskState.of(sample_unfiltered_task(spec, rng))
            t0 = time.perf_counter()
            outlook = Feasibility(state.layout).outlook(state)
            ms.append((time.perf_counter() - t0) * 1e3)
            needed.append(outlook.set_asides)
            states.append(outlook.visited)
        k = np.array(needed)
        print(
            f"  {n:2d} cubes, {types} types: direct {np.mean(k == 0):.2f}, "
            f"set-asides {k.mean():.2f} / {k.max()}, ms p50 {np.median(ms):.2f} max {max(ms):.1f}, "
            f"states max {max(states)}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--tasks", type=int, default=200, help="18-cube tasks of each kind (default 200)")
    parser.add_argument("--repeats", type=int, default=3, help="decisions timed per task (default 3)")
    parser.add_argument("--baseline-ms", type=float, default=0.62, help="the guarded decision's p50 before")
    parser.add_argument(
        "--census", type=int, nargs="?", const=200, default=None, help="what unfiltered draws need"
    )
    args = parser.parse_args()
    configure_threads(1)
    if args.census:
        census(args.census)
        return
    planner = Planner.load()
    rng = np.random.default_rng(7)
    spec = TaskSpec(type_slots=planner.n_types, types=(4, 4), objects=(18, 18), region="anywhere")
    filtered = [sample_task(spec, rng) for _ in range(args.tasks)]
    unfiltered = [sample_unfiltered_task(spec, rng) for _ in range(args.tasks)]
    _times(planner, filtered[:5], 1)  # warm-up
    print(
        f"18 cubes, 4 types, guard on, {args.tasks} tasks x {args.repeats}; "
        f"budget {GUARD_SEARCH_BUDGET} states"
    )
    for name, scenes in (("filtered (Table I)", filtered), ("unfiltered", unfiltered)):
        ms, most = _times(planner, scenes, args.repeats)
        print(
            f"  {name:20s} p50 {np.median(ms):.3f} ms  p99 {np.percentile(ms, 99):.3f} ms"
            f"  max {ms.max():.1f} ms  most states {most}"
        )
        if name.startswith("filtered"):
            ratio = np.median(ms) / args.baseline_ms
            print(
                f"  ratio to the decision before set-asides ({args.baseline_ms} ms): {ratio:.2f}"
                " (target <= 2)"
            )


if __name__ == "__main__":
    main()
