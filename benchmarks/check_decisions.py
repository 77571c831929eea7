r"""Same decisions from two source trees: the check behind every speed-up of the planner's hot path.

``--make`` records scenes from the working tree: filtered tasks (``generator.sample_task``) and
unfiltered ones (``sample_unfiltered_task``, which need set-asides), at 4-18 cubes and a few at 70
(past the 62 objects of one int64 bitmask), each followed through its closed loop (the planner's own
decisions applied) so that mid-task states are in; every third state also with one cube nudged by up
to an edge, so that the physical checks refuse some (the refusal's code and entity are compared).
``--decide`` runs the planner of whichever tree is first on ``PYTHONPATH`` over them, guard on and
off, and writes every decision in full (status, action, object, goal, target, correction, outlook
with its visited states, refusal, and the exact bits of every score). ``--compare`` says whether
two such files agree, decision by decision.

The reference is the working tree with the changed files as they were (other files may be changing
too, and must be the same on both sides):

    .venv/bin/python benchmarks/check_decisions.py --make /tmp/scenes.json
    mkdir -p /tmp/ref /tmp/refpkg/pickgraph && cp -r pickgraph/* /tmp/refpkg/pickgraph/
    for d in policy proto service clients plugins; do
        cp -r $d /tmp/ref/ && ln -s /tmp/ref/$d /tmp/refpkg/pickgraph/$d
    done
    git show HEAD:policy/scene.py > /tmp/ref/policy/scene.py      # each file the change touched
    (cd / && PYTHONPATH=/tmp/refpkg /work/main/.venv/bin/python /work/main/benchmarks/check_decisions.py \
        --decide /tmp/scenes.json --out /tmp/before.json)
    .venv/bin/python benchmarks/check_decisions.py --decide /tmp/scenes.json --out /tmp/after.json
    .venv/bin/python benchmarks/check_decisions.py --compare /tmp/before.json /tmp/after.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np


def make(path: Path, tasks: int, seed: int) -> int:
    from pickgraph.policy.generator import TaskSpec, sample_task, sample_unfiltered_task
    from pickgraph.policy.planner import Planner
    from pickgraph.policy.scene import Scene
    from pickgraph.service.convert import graph_of

    planner = Planner.load()
    rng = np.random.default_rng(seed)
    spec = TaskSpec(type_slots=planner.n_types, types=(1, min(4, planner.n_types)), region="anywhere")
    recorded: list[dict[str, Any]] = []
    for k in range(tasks):
        n = 70 if k % 20 == 19 else int(rng.integers(4, 19))
        unfiltered = k % 2 == 1
        draw = sample_unfiltered_task if unfiltered else sample_task
        scene = draw(spec, rng, n)
        for step in range(n + 4 if n < 30 else 3):  # the loop's states; a few only at 70 cubes
            recorded.append({"unfiltered": unfiltered, "graph": graph_of(scene).model_dump(mode="json")})
            if step % 3 == 0:  # and one cube nudged by up to an edge: floating, interpenetrating, or fine
                node = int(rng.integers(len(scene)))
                nudged = scene.positions.copy()
                nudged[node] += rng.uniform(-1, 1, 3) * scene.edge
                moved = Scene.from_arrays(
                    scene.ids, scene.n_objects, scene.types, nudged, scene.orientations, scene.edge
                )
                recorded.append({"unfiltered": unfiltered, "graph": graph_of(moved).model_dump(mode="json")})
            decision = planner.decide(scene)
            if decision.status != "ok" or decision.refusal is not None or decision.object is None:
                break
            obj = scene.ids.index(decision.object.id)
            assert decision.target is not None
            scene = scene.moved(obj, *decision.target)
    path.write_text(json.dumps(recorded))
    print(f"{len(recorded)} scenes from {tasks} tasks ({sum(r['unfiltered'] for r in recorded)} unfiltered)")
    return 0


def decide(scenes_path: Path, out: Path) -> int:
    from pickgraph.policy.geometry import SceneError
    from pickgraph.policy.planner import Planner
    from pickgraph.proto.messages import SceneGraph
    from pickgraph.service.convert import scene_of

    planner = Planner.load()
    recorded = json.loads(scenes_path.read_text())
    results: list[Any] = []
    took = 0.0
    for guard in (True, False):
        for item in recorded:
            scene = scene_of(SceneGraph.model_validate(item["graph"]))
            start = time.perf_counter()
            try:
                d = planner.decide(scene, guard=guard)
            except SceneError as error:
                results.append({"error": [error.code, error.entity]})
                continue
            finally:
                took += time.perf_counter() - start
            results.append(
                {
                    "status": d.status,
                    "action": d.action,
                    "object": d.object and d.object.id,
                    "goal": d.goal and d.goal.id,
                    "target": d.target,
                    "corrected": d.corrected,
                    "correction": d.correction,
                    "outlook": d.outlook and dataclasses.asdict(d.outlook),
                    "refusal": d.refusal and [d.refusal.code, d.refusal.entity],
                    "object_scores": [float(v).hex() for v in d.object_scores.values()],
                    "goal_scores": [float(v).hex() for v in d.goal_scores.values()],
                }
            )  # fmt: skip
    out.write_text(json.dumps(results))
    import pickgraph.policy.scene as scene_module

    print(f"{len(results)} decisions by {scene_module.__file__} in {took:.2f} s")
    return 0


def compare(before: Path, after: Path) -> int:
    a, b = json.loads(before.read_text()), json.loads(after.read_text())
    if len(a) != len(b):
        print(f"different counts: {len(a)} and {len(b)}")
        return 1
    differ = [k for k, (x, y) in enumerate(zip(a, b, strict=True)) if x != y]
    kinds: dict[str, int] = {}
    for x in a:
        kind = "refused" if "error" in x else f"{x['status']}/{x['action']}"
        kinds[kind] = kinds.get(kind, 0) + 1
    print(f"{len(a)} decisions ({', '.join(f'{k} {v}' for k, v in sorted(kinds.items()))}): ", end="")
    if differ:
        print(f"{len(differ)} differ, first at {differ[0]}:\n  {a[differ[0]]}\n  {b[differ[0]]}")
        return 1
    print("all identical")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    action = parser.add_mutually_exclusive_group(required=True)
    action.add_argument("--make", type=Path, metavar="SCENES", help="record scenes to this file")
    action.add_argument("--decide", type=Path, metavar="SCENES", help="decide the recorded scenes")
    action.add_argument("--compare", type=Path, nargs=2, metavar=("BEFORE", "AFTER"))
    parser.add_argument("--out", type=Path, help="with --decide: where the decisions go")
    parser.add_argument("--tasks", type=int, default=60, help="with --make: tasks (default %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="with --make: the draw's seed")
    args = parser.parse_args()
    if args.make:
        return make(args.make, args.tasks, args.seed)
    if args.decide:
        if args.out is None:
            parser.error("--decide needs --out")
        return decide(args.decide, args.out)
    return compare(*args.compare)


if __name__ == "__main__":
    sys.exit(main())
