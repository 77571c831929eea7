"""The paper's two accuracies, and the two numbers a user of the robot cares about.

Per episode (one test task):

- accuracy with replay: along the expert's trajectory, the share of states where the policy's
  (o*, g*) is a valid move (a highest free object into a lowest free goal of its type);
- accuracy end-of-episode: the policy plays its own moves; at its first invalid move the episode
  stops and every remaining move counts as wrong. States with no valid move (deadlocks reached by
  valid moves) are left out, as in the paper — so a valid move that walks into a deadlock is
  never counted wrong;
- strict accuracy: along the expert's trajectory, a move counts only if it is valid *and* the task
  can still be completed after it;
- task completion: the policy's own moves fill every goal (raw GNN, and with the guard).

The paper's metrics need tasks that direct moves can finish (the expert's demonstrations), so they
are scored on the generator's filtered draws. A user's tasks are not filtered: on unfiltered draws
(``generator.sample_unfiltered_task``) the guard's completion and its set-asides per task are
reported against the optimum (an exact search per task).

The means and standard deviations are over episodes. Decisions are batched across episodes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from pickgraph.policy.generator import demonstrate
from pickgraph.policy.planner import Planner
from pickgraph.policy.rules import TaskState
from pickgraph.policy.scene import Scene
from pickgraph.policy.search import Feasibility


@dataclass
class Summary:
    mean: float
    std: float

    @staticmethod
    def of(values: Sequence[float]) -> Summary:
        a = np.asarray(values, dtype=float)
        return Summary(
            float(a.mean()) if a.size else float("nan"), float(a.std()) if a.size else float("nan")
        )


@dataclass
class UnfilteredResult:
    """Guarded play on unfiltered tasks: completion, and set-asides against the optimum."""

    runs: int
    completion: float
    set_asides_mean: float
    optimum_mean: float
    """Over the tasks whose optimum the exact search found within OPTIMUM_SEARCH_BUDGET."""
    optimum_share: float
    """The share of tasks whose optimum was found."""
    ratio: float
    """Set-asides executed / the optimum, summed over the tasks whose optimum was found."""


@dataclass
class PointResult:
    label: str
    x: float
    runs: int
    accuracy_replay: Summary
    accuracy_end_of_episode: Summary
    strict_accuracy: Summary
    completion_raw: float
    completion_guarded: float
    corrected_share: float
    """Share of the guarded run's decisions that the guard changed."""
    skipped: str | None = None
    unfiltered: UnfilteredResult | None = None
    """The guard on the point's unfiltered draws (tasks that may need set-asides)."""

    @staticmethod
    def skip(label: str, x: float, why: str) -> PointResult:
        """A point the model cannot be scored on (e.g. more types than it knows)."""
        nothing = Summary(float("nan"), float("nan"))
        return PointResult(label, x, 0, nothing, nothing, nothing, float("nan"), float("nan"), 0.0, why)


def move_indices(scene: Scene, object_id: str, goal_id: str) -> tuple[int, int]:
    """A decision's object and goal ids as the scene's object and goal indices."""
    return scene.ids.index(object_id), scene.ids.index(goal_id) - scene.n_objects


def decide_all(planner: Planner, scenes: list[Scene], guard: bool, chunk: int = 512) -> list:
    """The planner's decisions for many scenes, ``chunk`` at a time (bounded batch memory)."""
    out = []
    for start in range(0, len(scenes), chunk):
        out += planner.decide_batch(scenes[start : start + chunk], guard=guard)
    return out


def replay_scores(planner: Planner, tasks: Sequence[Scene], rng: np.random.Generator) -> tuple[list, list]:
    """Per episode: accuracy with replay and strict accuracy, along an expert trajectory."""
    demos = [demonstrate(task, rng) for task in tasks]
    flat = [step for demo in demos for step in demo]
    decisions = iter(decide_all(planner, [s.scene for s in flat], guard=False))
    replay, strict = [], []
    for demo in demos:
        search = Feasibility(demo[0].state.layout)
        valid = good = 0
        for step in demo:
            d = next(decisions)
            obj, goal = move_indices(step.scene, d.object.id, d.goal.id)
            if step.state.is_valid(obj, goal):
                valid += 1
                good += search.completable(step.state.apply(obj, goal))
        replay.append(valid / len(demo))
        strict.append(good / len(demo))
    return replay, strict


@dataclass
class Episodes:
    """The policy's own moves over a set of tasks, per task."""

    accuracy: list[float]
    """End-of-episode accuracy (placements only: the raw GNN never sets aside)."""
    completed: list[bool]
    set_asides: list[int]
    decisions: int
    corrected: int


def play(planner: Planner, tasks: Sequence[Scene], guard: bool) -> Episodes:
    """Play every task with the policy's own decisions (batched across tasks) until it is done, in a
    deadlock, refused, or has made more moves than it could need (three per object)."""
    scenes = list(tasks)
    states = [TaskState.of(s) for s in scenes]
    correct = [0] * len(scenes)
    counted = [0] * len(scenes)
    completed = [False] * len(scenes)
    set_asides = [0] * len(scenes)
    moves_left = [3 * s.n_objects for s in scenes]
    active = list(range(len(scenes)))
    n_decisions = n_corrected = 0
    while active:
        decisions = decide_all(planner, [scenes[k] for k in active], guard)
        still = []
        for k, d in zip(active, decisions, strict=True):
            if d.status == "done":
                completed[k] = True
                continue
            if d.status == "deadlock" or d.refusal is not None or moves_left[k] == 0:
                continue  # the remaining states are unfeasible: left out of the accuracy
            n_decisions += 1
            n_corrected += d.corrected
            moves_left[k] -= 1
            if d.action == "set_aside":
                assert d.target is not None
                set_asides[k] += 1
                scenes[k] = scenes[k].moved(scenes[k].ids.index(d.object.id), *d.target)
                states[k] = TaskState.of(scenes[k])
                still.append(k)
                continue
            obj, goal = move_indices(scenes[k], d.object.id, d.goal.id)
            if states[k].is_valid(obj, goal):
                correct[k] += 1
                counted[k] += 1
                scenes[k], states[k] = scenes[k].move(obj, goal), states[k].apply(obj, goal)
                still.append(k)
            else:
                counted[k] += states[k].filled().count(False)
        active = still
    accuracy = [c / n if n else 1.0 for c, n in zip(correct, counted, strict=True)]
    return Episodes(accuracy, completed, set_asides, n_decisions, n_corrected)


OPTIMUM_SEARCH_BUDGET = 2_000_000
"""States the evaluation's exact search for a task's fewest set-asides may visit."""


def evaluate_unfiltered(planner: Planner, tasks: Sequence[Scene]) -> UnfilteredResult:
    episodes = play(planner, tasks, guard=True)
    optimum: list[int | None] = []
    for task in tasks:
        state = TaskState.of(task)
        outlook = Feasibility(state.layout, budget=OPTIMUM_SEARCH_BUDGET).outlook(state)
        optimum.append(outlook.set_asides if outlook.exact else None)
    known = [
        (done, best) for done, best in zip(episodes.set_asides, optimum, strict=True) if best is not None
    ]
    done_sum, best_sum = sum(d for d, _ in known), sum(b for _, b in known)
    return UnfilteredResult(
        runs=len(tasks),
        completion=float(np.mean(episodes.completed)) if tasks else float("nan"),
        set_asides_mean=float(np.mean(episodes.set_asides)) if tasks else float("nan"),
        optimum_mean=best_sum / len(known) if known else float("nan"),
        optimum_share=len(known) / len(tasks) if tasks else float("nan"),
        ratio=done_sum / best_sum if best_sum else (1.0 if known else float("nan")),
    )


def evaluate_point(
    planner: Planner, label: str, x: float, tasks: Sequence[Scene], rng: np.random.Generator
) -> PointResult:
    replay, strict = replay_scores(planner, tasks, rng)
    raw = play(planner, tasks, guard=False)
    guarded = play(planner, tasks, guard=True)
    return PointResult(
        label=label,
        x=x,
        runs=len(tasks),
        accuracy_replay=Summary.of(replay),
        accuracy_end_of_episode=Summary.of(raw.accuracy),
        strict_accuracy=Summary.of(strict),
        completion_raw=float(np.mean(raw.completed)),
        completion_guarded=float(np.mean(guarded.completed)),
        corrected_share=guarded.corrected / guarded.decisions if guarded.decisions else 0.0,
    )


def draw_tasks(draw, runs: int, rng: np.random.Generator, progress: bool = False) -> list[Scene]:  # type: ignore[no-untyped-def]
    return [draw(rng) for _ in tqdm(range(runs), desc="drawing tasks", leave=False, disable=not progress)]
