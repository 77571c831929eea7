"""How far a rule without search gets: raw task completion of hand-written move rules.

The raw GNN must finish a task without the guard's search, so its completion is bounded by what a
rule that sees only the current state (and a move or two ahead) can do. This prints, per scenario,
the share of tasks finished by:

- ``random``: a random valid move;
- ``mobility``: the valid move that leaves the most valid moves (the ``mobility`` demonstrator's
  preference, without its good-move filter);
- ``mobility2``: the valid move whose best next move leaves the most valid moves;
- ``object-only``/``goal-only``: mobility for one of the two choices, the other at random.

    .venv/bin/python benchmarks/move_heuristics.py                 # Table I's task, 300 tasks
    .venv/bin/python benchmarks/move_heuristics.py --scenario drawn18 --scenario table2:5
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np

from pickgraph.policy.rules import TaskState
from pickgraph.policy.scene import Scene

Move = tuple[int, int]
Rule = Callable[[TaskState, np.random.Generator], Move]


def _left(state: TaskState, move: Move) -> int:
    return len(state.apply(*move).moves())


def _best(moves: list[Move], score: Callable[[Move], float], rng: np.random.Generator) -> Move:
    scores = [score(m) + 1e-3 * rng.random() for m in moves]  # ties at random
    return moves[int(np.argmax(scores))]


def random_move(state: TaskState, rng: np.random.Generator) -> Move:
    moves = state.moves()
    return moves[int(rng.integers(len(moves)))]


def mobility(state: TaskState, rng: np.random.Generator) -> Move:
    return _best(state.moves(), lambda m: _left(state, m), rng)


def mobility2(state: TaskState, rng: np.random.Generator) -> Move:
    def best_next(move: Move) -> float:
        after = state.apply(*move)
        if after.done:
            return float("inf")
        return max((_left(after, m) for m in after.moves()), default=-1)

    return _best(state.moves(), best_next, rng)


def random_move_of(state: TaskState, obj: int, rng: np.random.Generator) -> Move:
    moves = [m for m in state.moves() if m[0] == obj]
    return moves[int(rng.integers(len(moves)))]


def object_only(state: TaskState, rng: np.random.Generator) -> Move:
    obj = mobility(state, rng)[0]
    return random_move_of(state, obj, rng)


def goal_only(state: TaskState, rng: np.random.Generator) -> Move:
    obj = random_move(state, rng)[0]
    return _best([m for m in state.moves() if m[0] == obj], lambda m: _left(state, m), rng)


RULES: dict[str, Rule] = {
    "random": random_move,
    "mobility": mobility,
    "mobility2": mobility2,
    "object-only": object_only,
    "goal-only": goal_only,
}


def completion(rule: Rule, tasks: list[Scene], seed: int) -> float:
    rng = np.random.default_rng(seed)
    done = 0
    for task in tasks:
        state = TaskState.of(task)
        while not state.done and state.moves():
            state = state.apply(*rule(state, rng))
        done += state.done
    return done / len(tasks)


def main() -> None:
    from pickgraph.policy.scenarios import scenario

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scenario", action="append", help="NAME or NAME:POINT (default table1; repeatable)")
    parser.add_argument("--runs", type=int, default=300, help="tasks per scenario (default 300)")
    parser.add_argument("--seed", type=int, default=1234)
    args = parser.parse_args()
    for spec in args.scenario or ["table1"]:
        name, _, point = spec.partition(":")
        chosen = scenario(name, 8).points[int(point or 0)]
        rng = np.random.default_rng(args.seed)
        tasks = [chosen.draw(rng) for _ in range(args.runs)]
        figures = ", ".join(f"{rule} {completion(fn, tasks, args.seed):.3f}" for rule, fn in RULES.items())
        print(f"{spec} ({chosen.label}, {args.runs} tasks): {figures}")


if __name__ == "__main__":
    main()
