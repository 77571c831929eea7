"""Evaluate a model on a named test scenario (the paper's Tables I-III and Fig. 4).

Reports, per point of the scenario and over --runs test tasks: the paper's accuracy with replay
and accuracy end-of-episode (mean ± std; unfeasible states left out as the paper does), and two
stricter numbers the paper's metrics forgive: strict accuracy (a move counts only if valid AND
the task stays completable) and task completion (the share of episodes the policy's own moves
complete), for the raw GNN and with the guard.

Scenarios: table1, table2, fig4, pyramid6, stack3x3, stack40.

    pickgraph eval --scenario table1 --runs 300
    pickgraph eval --scenario fig4 --runs 300 --plot fig4.png --json fig4.json
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

SCENARIO_NAMES = ("table1", "table2", "fig4", "pyramid6", "stack3x3", "stack40")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", type=Path, default=None, help="model path (default: the shipped model)")
    parser.add_argument(
        "--scenario",
        choices=SCENARIO_NAMES,
        required=True,
        action="append",
        help="test scenario; repeat for several",
    )
    parser.add_argument("--runs", type=int, default=300, help="test tasks per point (default 300)")
    parser.add_argument("--seed", type=int, default=12345, help="seed of the test tasks")
    parser.add_argument("--json", type=Path, default=None, help="also write the results as JSON here")
    parser.add_argument("--plot", type=Path, default=None, help="write a Fig.-4-style PNG of a sweep")
    parser.add_argument("--threads", type=int, default=1, help="torch and BLAS threads (default 1)")
    parser.add_argument("--record", action="store_true", help="store the results in the model's card")


def _fmt(s) -> str:  # type: ignore[no-untyped-def]
    return f"{s.mean:.3f} ± {s.std:.3f}"


def run(args: argparse.Namespace) -> int:
    import numpy as np
    from tqdm import tqdm

    from pickgraph.policy.checkpoint import ModelFileError
    from pickgraph.policy.evaluation import PointResult, draw_tasks, evaluate_point
    from pickgraph.policy.planner import Planner
    from pickgraph.policy.scenarios import scenario

    try:
        planner = Planner.load(args.model, threads=args.threads)
    except ModelFileError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    report: dict[str, object] = {"model_id": planner.model_id, "runs": args.runs, "seed": args.seed}
    for name in args.scenario:
        sc = scenario(name, planner.n_types)
        rng = np.random.default_rng(args.seed)
        results: list[PointResult] = []
        for point in tqdm(sc.points, desc=name, unit="point", disable=len(sc.points) == 1):
            if point.needs_types > planner.n_types:
                skipped = f"needs {point.needs_types} types; the model has {planner.n_types}"
                results.append(PointResult.skip(point.label, point.x, skipped))
                continue
            tasks = draw_tasks(point.draw, args.runs, rng, progress=True)
            results.append(evaluate_point(planner, point.label, point.x, tasks, rng))
        print(f"\n{sc.name}: {sc.description} — model {planner.model_id}, {args.runs} runs per point")
        header = ("point", "acc. replay", "acc. end-of-ep.", "strict acc.", "done (raw)", "done (guard)")
        rows = [
            (r.label, "—", "—", "—", "—", r.skipped or "")
            if r.skipped
            else (
                r.label,
                _fmt(r.accuracy_replay),
                _fmt(r.accuracy_end_of_episode),
                _fmt(r.strict_accuracy),
                f"{r.completion_raw:.3f}",
                f"{r.completion_guarded:.3f}",
            )
            for r in results
        ]
        widths = [max(len(str(row[i])) for row in (header, *rows)) for i in range(len(header))]
        for row in (header, *rows):
            print("  ".join(str(c).ljust(w) for c, w in zip(row, widths, strict=True)))
        report[name] = {
            "description": sc.description,
            "sweep": sc.sweep,
            "points": [asdict(r) for r in results],
        }
        if args.record:
            from pickgraph.policy.checkpoint import record_metrics

            entry = {"runs": args.runs, "seed": args.seed, "points": [asdict(r) for r in results]}
            print(f"recorded in {record_metrics(args.model, name, entry)}")
        if args.plot and len(sc.points) > 1:
            from pickgraph.policy.plots import plot_sweep

            path = args.plot if len(args.scenario) == 1 else args.plot.with_stem(f"{args.plot.stem}-{name}")
            plot_sweep(
                [r for r in results if not r.skipped],
                sc.sweep,
                f"{sc.description} ({planner.model_id})",
                path,
            )
            print(f"wrote {path}")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0
