"""Which of the two GNNs errs: the raw cascade's invalid decisions along expert trajectories, by kind.

A decision is invalid when GNN_obj's object cannot be placed (not a highest free object, or no
open goal of its type), or when GNN_goal's goal is not open, or of another type. A valid decision
is bad when the task can no longer be finished after it: GNN_obj's object had no good move, or it
had one and GNN_goal chose another goal. This prints the count of each kind, so a fine-tune can aim
at the network that errs; with ``--horizon``, also how near each bad move's deadlock is (the most
valid moves that can still be made after it), and how many valid and good moves its state had.

    .venv/bin/python benchmarks/decision_errors.py --model pickgraph/models/types8 --scenario table2:5
    .venv/bin/python benchmarks/decision_errors.py --scenario drawn40
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np

from pickgraph.policy.rules import TaskState


def moves_left(state: TaskState) -> int:
    """The most valid moves that can be made from ``state`` one after another (a depth-first search,
    memoised on the state's bitmasks); for a state that cannot be finished, how far off its
    deadlock is."""
    memo: dict[tuple[int, int], int] = {}

    def longest(s: TaskState) -> int:
        key = (s.remaining, s.occupied)
        if key not in memo:
            memo[key] = max((1 + longest(s.apply(o, g)) for o, g in s.moves()), default=0)
        return memo[key]

    return longest(state)


def main() -> None:
    from pickgraph.policy.evaluation import decide_all, move_indices
    from pickgraph.policy.generator import demonstrate
    from pickgraph.policy.planner import Planner
    from pickgraph.policy.scenarios import scenario
    from pickgraph.policy.training_data import good_moves_of

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--model", default=None, help="model path (default: the shipped default)")
    parser.add_argument("--scenario", default="table1", help="NAME or NAME:POINT (default table1)")
    parser.add_argument("--runs", type=int, default=300, help="test tasks (default 300)")
    parser.add_argument("--seed", type=int, default=99)
    parser.add_argument(
        "--horizon", action="store_true", help="also how many valid moves each bad move leaves before stuck"
    )
    args = parser.parse_args()
    planner = Planner.load(args.model, guard=False)
    name, _, point = args.scenario.partition(":")
    chosen = scenario(name, planner.n_types).points[int(point or 0)]
    rng = np.random.default_rng(args.seed)
    steps = [s for _ in range(args.runs) for s in demonstrate(chosen.draw(rng), rng)]
    decisions = decide_all(planner, [s.scene for s in steps], guard=False)
    kinds: Counter[str] = Counter()
    horizons: Counter[int] = Counter()
    options: Counter[tuple[int, int]] = Counter()
    for step, d, good in zip(steps, decisions, good_moves_of(steps), strict=True):
        obj, goal = move_indices(step.scene, d.object.id, d.goal.id)
        if step.state.is_valid(obj, goal):
            if (obj, goal) in good:
                continue
            if args.horizon:
                horizons[moves_left(step.state.apply(obj, goal))] += 1
                options[(len(step.state.moves()), len(good))] += 1
            if any(o == obj for o, _ in good):
                kinds["GNN_goal: valid, into a deadlock (the object had a good goal)"] += 1
            else:
                kinds["GNN_obj: valid, into a deadlock (the object had no good move)"] += 1
            continue
        placeable, _ = step.state.reachability()  # a highest free object with an open goal of its type
        if not placeable[obj]:
            kinds["GNN_obj: an object that cannot be placed"] += 1
        elif goal not in step.state.open_goals():
            kinds["GNN_goal: a goal that is not open"] += 1
        else:
            kinds["GNN_goal: an open goal of another type"] += 1
    print(
        f"model {planner.model_id}, {args.scenario} ({chosen.label}): {len(steps)} decisions, "
        f"{sum(kinds.values())} invalid or bad"
    )
    for kind, count in kinds.most_common():
        print(f"  {count:5d}  {kind}")
    if args.horizon:
        print("valid moves left after a bad move (moves: bad moves):")
        print("  " + ", ".join(f"{h}: {n}" for h, n in sorted(horizons.items())))
        print("valid and good moves where a bad one was made ((valid, good): bad moves):")
        print("  " + ", ".join(f"{k}: {n}" for k, n in sorted(options.items())))


if __name__ == "__main__":
    main()
