"""The roll-out canary's default probe set: scenes on which an old and a new model are compared.

``pickgraph rollout`` asks the canary instance for a decision on every probe scene before and after
its new model is in, and goes on to the rest of the fleet only when the new model needs the guard's
correction no more often than the old one did. The shipped set,
``pickgraph/examples/probes/scenes.json``, was written by

    .venv/bin/python -m pickgraph.service.probes --out pickgraph/examples/probes/scenes.json

Table-I-like tasks (4 types, 6 to 18 objects, stacks) at a random stage of an expert's
demonstration, so that early, middle and late positions of a task are all probed. The file is a
JSON array of scene graphs; ``pickgraph rollout --probes FILE`` takes any such file.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from pydantic import TypeAdapter

from pickgraph.policy.generator import TaskSpec, demonstrate, sample_task
from pickgraph.proto.messages import SceneGraph
from pickgraph.service.convert import graph_of

PROBE_TYPES = 4
"""Types in the probes: every shipped model (5 and 8 types) takes them."""


PROBE_FILE = TypeAdapter(list[SceneGraph])
"""A probe file is a JSON array of scene graphs."""


def make_probes(count: int, seed: int) -> list[SceneGraph]:
    rng = np.random.default_rng(seed)
    spec = TaskSpec(type_slots=5, types=(PROBE_TYPES, PROBE_TYPES), objects=(6, 18), region="train")
    scenes: list[SceneGraph] = []
    while len(scenes) < count:
        task = sample_task(spec, rng)
        steps = demonstrate(task, rng)
        if steps:
            scenes.append(graph_of(steps[int(rng.integers(len(steps)))].scene))
    return scenes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", type=Path, required=True, help="the probe file to write")
    parser.add_argument("--count", type=int, default=48, help="probe scenes (default %(default)s)")
    parser.add_argument("--seed", type=int, default=7, help="seed (default %(default)s)")
    args = parser.parse_args(argv)
    args.out.write_bytes(PROBE_FILE.dump_json(make_probes(args.count, args.seed), indent=None) + b"\n")
    print(f"wrote {args.count} probe scenes to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
