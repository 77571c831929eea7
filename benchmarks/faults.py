"""Faults the cell survives: ``pickgraph demo --fault knock`` and ``--fault drop`` over many seeds.

Runs one closed-loop episode per fault and seed (the demo's default task: 12 cubes of 4 types, the
``sapien`` physics cell, the ``panda`` motion plugin, the shipped model, guard on) and prints one
row per episode: how it ended, goals filled, the cubes kept in the task while outside the
workspace ("beside ws"), the cubes the loop left out (and why); then the totals: completed, ended
``needs_help`` (by the named cube's reason: unreachable, tilted, off the table, or blocked: every
pick refused for the cubes around it) and other
failures with their causes. The issue's target: every episode completes or ends ``needs_help``
naming a cube the arm cannot pick. With ``--logs DIR`` each episode's printed steps go to
DIR/FAULT-SEED.txt.

    .venv/bin/python benchmarks/faults.py                        # knock and drop, seeds 0..29
    .venv/bin/python benchmarks/faults.py --faults knock --seeds 62 62
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

from pickgraph.demo import DemoSettings, EpisodeReport, SetUpError, play
from pickgraph.policy.planner import Planner
from pickgraph.policy.table import table_of
from pickgraph.policy.threads import configure_threads
from pickgraph.proto.cell import CellDescription


def _row(fault: str, seed: int, report: EpisodeReport, seconds: float) -> str:
    out = ", ".join(f"{c.id} {c.code}" for c in report.left_out) or "-"
    beside = ", ".join(report.beside_workspace) or "-"
    why = "" if report.completed else f"  {report.stopped}"
    return (
        f"{fault:5s} {seed:4d}  {report.ended or '-':14s} {report.filled:2d}/{report.goals:<2d}  "
        f"{beside:12s} {out:24s} {seconds:5.1f}{why}"
    )


def _kind(report: EpisodeReport) -> str:
    """completed, needs_help (with the left-out reasons), or the code and cause of another end."""
    if report.completed:
        return "completed"
    if report.ended == "needs_help":
        return f"needs_help ({', '.join(sorted({c.code for c in report.help}))})"
    return f"{report.ended}: {(report.stopped or '')[:90]}"


def main(argv: list[str] | None = None) -> int:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("--faults", nargs="+", choices=("knock", "drop"), default=["knock", "drop"])
    parser.add_argument(
        "--seeds", nargs=2, type=int, default=(0, 29), metavar=("FIRST", "LAST"), help="seeds, inclusive"
    )
    parser.add_argument("--cell", default="sapien", help="a pickgraph.sim plugin with knock and drop_next")
    parser.add_argument("--fault-step", type=int, default=DemoSettings.model_fields["fault_step"].default)
    parser.add_argument("--logs", type=Path, default=None, help="write each episode's steps here")
    args = parser.parse_args(argv)

    configure_threads(1)
    description = CellDescription.default()
    planner = Planner.load(None, table=table_of(description))
    if args.logs:
        args.logs.mkdir(parents=True, exist_ok=True)
    print("fault  seed  ended          goals  beside ws    left out                     s")
    kinds: Counter[str] = Counter()
    started = time.perf_counter()
    for fault in args.faults:
        for seed in range(args.seeds[0], args.seeds[1] + 1):
            options = DemoSettings(seed=seed, cell=args.cell, fault=fault, fault_step=args.fault_step)
            lines: list[str] = []
            t0 = time.perf_counter()
            try:
                report = play(options, description, planner, say=lines.append)
            except SetUpError as exc:
                print(f"error: {fault} seed {seed}: {exc}", file=sys.stderr)
                return 2
            if args.logs:
                (args.logs / f"{fault}-{seed}.txt").write_text("\n".join(lines) + "\n")
            print(_row(fault, seed, report, time.perf_counter() - t0), flush=True)
            kinds[_kind(report)] += 1
    total = sum(kinds.values())
    print(f"\n{total} episodes, {time.perf_counter() - started:.0f} s:")
    for kind, count in kinds.most_common():
        print(f"  {count:3d}  {kind}")
    command = " ".join(["benchmarks/faults.py", *(argv if argv is not None else sys.argv[1:])])
    print(f"({command.strip()})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
