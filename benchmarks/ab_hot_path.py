"""A/B of ``bench_hot_path.py`` over source trees, interleaved: the trees' runs alternate, so that a
shared machine's load falls on each alike; printed per step, each tree's median over its runs and
the range.

    .venv/bin/python benchmarks/ab_hot_path.py /tmp/refpkg now --runs 4 --repeats 100

A tree is a prepared package tree (see ``benchmarks/check_decisions.py``) or ``now``, the working tree.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

HOT_PATH = Path(__file__).resolve().parent / "bench_hot_path.py"
LINE = re.compile(r"^\s{3}(.+?)\s+(-?\d+\.\d) us$")


def run(tree: str, repeats: int) -> dict[str, float]:
    env = dict(os.environ) if tree == "now" else {**os.environ, "PYTHONPATH": tree}
    out = subprocess.run(
        [sys.executable, str(HOT_PATH), "--repeats", str(repeats)],
        env=env,
        cwd="/" if tree != "now" else None,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return {m.group(1): float(m.group(2)) for line in out.splitlines() if (m := LINE.match(line))}


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("trees", nargs="+", help="prepared source trees, or 'now' for the working tree")
    parser.add_argument("--runs", type=int, default=4, help="runs per tree (default %(default)s)")
    parser.add_argument("--repeats", type=int, default=100, help="bench_hot_path's --repeats")
    args = parser.parse_args()
    got: dict[str, list[dict[str, float]]] = {tree: [] for tree in args.trees}
    for _ in range(args.runs):
        for tree in args.trees:
            got[tree].append(run(tree, args.repeats))
    steps = list(got[args.trees[0]][0])
    print(f"CPU per scene (us), median [min-max] of {args.runs} interleaved runs of bench_hot_path.py")
    print(f"   {'step':40s} " + " ".join(f"{tree[-14:]:>24s}" for tree in args.trees))
    for step in steps:
        cells = []
        for tree in args.trees:
            values = [r[step] for r in got[tree]]
            cells.append(f"{np.median(values):7.1f} [{min(values):6.1f}-{max(values):6.1f}]")
        print(f"   {step:40s} " + " ".join(f"{c:>24s}" for c in cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
