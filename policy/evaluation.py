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

The means and standard deviations are over episodes. Decisions are batched across episodes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from pickgraph.policy.generator import demonstrate
from pickgraph.policy.planner import Planner
from pickgraph.policy.scene import Feasibility, Scene, TaskState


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

    @staticmethod
    def skip(label: str, x: float, why: str) -> PointResult:
        """A point the model cannot be scored on (e.g. more types than it knows)."""
        nothing = Summary(float("nan"), float("nan"))
        return PointResult(label, x, 0, nothing, nothing, nothing, float("nan"), float("nan"), 0.0, why)


def _indices(scene: Scene, object_id: str, goal_id: str) -> tuple[int, int]:
    return scene.ids.index(object_id), scene.ids.index(goal_id) - scene.n_objects


def _decide_all(planner: Planner, scenes: list[Scene], guard: bool, chunk: int = 512) -> list:
    out = []
    for start in range(0, len(scenes), chunk):
        out += planner.decide_batch(scenes[start : start + chunk], guard=guard)
    return out


def replay_scores(planner: Planner, tasks: Sequence[Scene], rng: np.random.Generator) -> tuple[list, list]:
    """Per episode: accuracy with replay and strict accuracy, along an expert trajectory."""
    demos = [demonstrate(task, rng) for task in tasks]
    flat = [step for demo in demos for step in demo]
    decisions = iter(_decide_all(planner, [s.scene for s in flat], guard=False))
    replay, strict = [], []
    for demo in demos:
        search = Feasibility(demo[0].state.layout)
        valid = good = 0
        for step in demo:
            d = next(decisions)
            obj, goal = _indices(step.scene, d.object.id, d.goal.id)
            if step.state.is_valid(obj, goal):
                valid += 1
                good += search.completable(step.state.apply(obj, goal))
        replay.append(valid / len(demo))
        strict.append(good / len(demo))
    return replay, strict


def play(planner: Planner, tasks: Sequence[Scene], guard: bool) -> tuple[list[float], list[bool], int, int]:
    """The policy's own moves. Returns per-episode end-of-episode accuracy, completion flags, and
    the counts of decisions and of corrected decisions."""
    scenes = list(tasks)
    states = [TaskState.of(s) for s in scenes]
    correct = [0] * len(scenes)
    counted = [0] * len(scenes)
    completed = [False] * len(scenes)
    active = list(range(len(scenes)))
    n_decisions = n_corrected = 0
    while active:
        decisions = _decide_all(planner, [scenes[k] for k in active], guard)
        still = []
        for k, d in zip(active, decisions, strict=True):
            if d.status == "done":
                completed[k] = True
                continue
            if d.status == "deadlock":
                continue  # the remaining states are unfeasible: left out
            n_decisions += 1
            n_corrected += d.corrected
            obj, goal = _indices(scenes[k], d.object.id, d.goal.id)
            if states[k].is_valid(obj, goal):
                correct[k] += 1
                counted[k] += 1
                scenes[k], states[k] = scenes[k].move(obj, goal), states[k].apply(obj, goal)
                still.append(k)
            else:
                counted[k] += bin(states[k].remaining).count("1")
        active = still
    accuracy = [c / n if n else 1.0 for c, n in zip(correct, counted, strict=True)]
    return accuracy, completed, n_decisions, n_corrected


def evaluate_point(
    planner: Planner, label: str, x: float, tasks: Sequence[Scene], rng: np.random.Generator
) -> PointResult:
    replay, strict = replay_scores(planner, tasks, rng)
    eoe, completed_raw, _, _ = play(planner, tasks, guard=False)
    _, completed_guarded, n_dec, n_corr = play(planner, tasks, guard=True)
    return PointResult(
        label=label,
        x=x,
        runs=len(tasks),
        accuracy_replay=Summary.of(replay),
        accuracy_end_of_episode=Summary.of(eoe),
        strict_accuracy=Summary.of(strict),
        completion_raw=float(np.mean(completed_raw)),
        completion_guarded=float(np.mean(completed_guarded)),
        corrected_share=n_corr / n_dec if n_dec else 0.0,
    )


def draw_tasks(draw, runs: int, rng: np.random.Generator, progress: bool = False) -> list[Scene]:  # type: ignore[no-untyped-def]
    return [draw(rng) for _ in tqdm(range(runs), desc="drawing tasks", leave=False, disable=not progress)]
