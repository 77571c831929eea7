"""CPU time of each step of the planner's hot path, per scene, printed (never asserted).

The 16 scenes of ``bench_service.py`` (the 18-object example and 15 Table I draws), each step
timed with ``time.thread_time`` (CPU of this thread only, so that a shared machine's other work
weighs less than in wall time), median of many repeats, divided by 16. Run it on another tree with
``PYTHONPATH`` (see ``benchmarks/check_decisions.py`` for building one) to see what a change bought;
alternate the two trees a few times.

    .venv/bin/python benchmarks/bench_hot_path.py
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

SCENE_FILE = Path(__file__).resolve().parents[1] / "pickgraph" / "examples" / "stacks_18.json"
SCENES = 16


def cpu_us(step: Callable[[], object], repeats: int) -> float:
    """Median CPU time of ``step`` over ``repeats`` (after a warm-up), per scene, in microseconds."""
    for _ in range(20):
        step()
    samples = []
    for _ in range(repeats):
        start = time.thread_time_ns()
        step()
        samples.append(time.thread_time_ns() - start)
    return float(np.median(samples)) / 1e3 / SCENES


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeats", type=int, default=300, help="repeats per step (default %(default)s)")
    args = parser.parse_args()

    import pickgraph.policy.scene as scene_module
    from pickgraph.policy.features import encode
    from pickgraph.policy.guard import GUARD_SEARCH_BUDGET
    from pickgraph.policy.planner import Planner
    from pickgraph.policy.rules import TaskState
    from pickgraph.policy.scenarios import scenario
    from pickgraph.policy.search import Feasibility
    from pickgraph.policy.threads import configure_threads
    from pickgraph.proto import messages as m
    from pickgraph.service.convert import graph_of, scene_of

    configure_threads(1)
    planner = Planner.load()
    table1 = scenario("table1", planner.n_types).points[0]
    rng = np.random.default_rng(0)
    graphs = [m.SceneGraph.model_validate_json(SCENE_FILE.read_bytes())]
    graphs += [graph_of(table1.draw(rng)) for _ in range(SCENES - 1)]
    payloads = [m.DecideRequest(scene=g).model_dump_json().encode() for g in graphs]
    scenes = [scene_of(g) for g in graphs]
    states = [TaskState.of(s) for s in scenes]
    features = [encode(s, st, planner.n_types) for s, st in zip(scenes, states, strict=True)]
    width = features[0].shape[1]
    x = np.zeros((SCENES, max(len(f) for f in features), width), np.float32)
    mask = np.zeros(x.shape[:2], np.float32)
    for k, f in enumerate(features):
        x[k, : len(f)], mask[k, : len(f)] = f, 1.0
    n = args.repeats

    convert = cpu_us(lambda: [scene_of(g) for g in graphs], n)
    figures = {
        "parse the request (pydantic)": cpu_us(
            lambda: [m.DecideRequest.model_validate_json(p) for p in payloads], n
        ),
        "scene_of": convert,
        "Planner.validate": cpu_us(lambda: [planner.validate(scene_of(g)) for g in graphs], n) - convert,
        "TaskState.of (after validate)": cpu_us(
            lambda: [(planner.validate(s := scene_of(g)), TaskState.of(s)) for g in graphs], n
        )
        - cpu_us(lambda: [planner.validate(scene_of(g)) for g in graphs], n),
        "encode": cpu_us(
            lambda: [encode(s, st, planner.n_types) for s, st in zip(scenes, states, strict=True)], n
        ),
        "outlook (the search)": cpu_us(
            lambda: [Feasibility(st.layout, budget=GUARD_SEARCH_BUDGET).outlook(st) for st in states], n
        ),
        "GNN_obj, batch of 16": cpu_us(lambda: planner.object_gnn(x, mask), n),
        "decide_batch of 16 (scene_of excluded)": cpu_us(
            lambda: planner.decide_batch([scene_of(g) for g in graphs]), max(20, n // 2)
        )
        - convert,
    }
    print(f"policy.scene from {scene_module.__file__}; CPU per scene, {SCENES} scenes, median of {n}")
    for name, value in figures.items():
        print(f"   {name:40s} {value:7.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
