"""Evaluate a model on a named test scenario (the paper's Tables I-III and Fig. 4).

Reports, per point of the scenario and over --runs test tasks: the paper's accuracy with replay
and accuracy end-of-episode (mean ± std; unfeasible states left out as the paper does), and two
stricter numbers the paper's metrics forgive: strict accuracy (a move counts only if valid AND
the task stays completable) and task completion (the share of episodes the policy's own moves
complete), for the raw GNN and with the guard.

The paper's metrics need tasks that direct moves can finish, so they are scored on filtered draws.
Unless ``--filtered``, each point is also drawn as a user sets tasks up (unfiltered: most large
draws need set-asides) and the table adds the guard's task completion on those draws and its
set-asides per task against the optimum (an exact search per task).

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
    parser.add_argument(
        "--filtered",
        action="store_true",
        help="only the paper's filtered draws (tasks direct moves can finish); no unfiltered columns",
    )
    parser.add_argument(
        "--cube-edge", type=float, default=None, help="cube edge of the test tasks in metres (default 0.02)"
    )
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
    from pickgraph.policy.evaluation import PointResult, draw_tasks, evaluate_point, evaluate_unfiltered
    from pickgraph.policy.planner import Planner
    from pickgraph.policy.scenarios import scenario
    from pickgraph.policy.threads import configure_threads

    if args.runs < 1:
        print(f"error: --runs must be at least 1, got {args.runs}", file=sys.stderr)
        return 2
    if args.cube_edge is not None and not 0.005 <= args.cube_edge <= 0.1:
        print(f"error: --cube-edge must be 0.005..0.1 m, got {args.cube_edge}", file=sys.stderr)
        return 2
    if args.plot and all(len(scenario(n, 8).points) == 1 for n in args.scenario):
        print(
            "error: --plot draws a sweep; give a scenario of several points (table2, fig4)", file=sys.stderr
        )
        return 2
    try:
        configure_threads(args.threads)
        planner = Planner.load(args.model)
    except ModelFileError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    report: dict[str, object] = {"model_id": planner.model_id, "runs": args.runs, "seed": args.seed}
    for name in args.scenario:
        sc = scenario(name, planner.n_types, *(() if args.cube_edge is None else (args.cube_edge,)))
        rng = np.random.default_rng(args.seed)
        results: list[PointResult] = []
        for point in tqdm(sc.points, desc=name, unit="point", disable=len(sc.points) == 1):
            if point.needs_types > planner.n_types:
                skipped = f"needs {point.needs_types} types; the model has {planner.n_types}"
                results.append(PointResult.skip(point.label, point.x, skipped))
                continue
            tasks = draw_tasks(point.draw, args.runs, rng, progress=True)
            result = evaluate_point(planner, point.label, point.x, tasks, rng)
            if not args.filtered and point.draw_unfiltered is not None:
                user_tasks = draw_tasks(point.draw_unfiltered, args.runs, rng, progress=True)
                result.unfiltered = evaluate_unfiltered(planner, user_tasks)
            results.append(result)
        print(f"\n{sc.name}: {sc.description} — model {planner.model_id}, {args.runs} runs per point")
        header: tuple[str, ...] = (
            "point", "acc. replay", "acc. end-of-ep.", "strict acc.", "done (raw)", "done (guard)"
        )  # fmt: skip
        if not args.filtered:
            header += ("unfiltered: done (guard)", "set-asides / optimum")
        rows = []
        for r in results:
            if r.skipped:
                rows.append((r.label, "—", "—", "—", "—", r.skipped, *([""] * (len(header) - 6))))
                continue
            row: tuple[str, ...] = (
                r.label,
                _fmt(r.accuracy_replay),
                _fmt(r.accuracy_end_of_episode),
                _fmt(r.strict_accuracy),
                f"{r.completion_raw:.3f}",
                f"{r.completion_guarded:.3f}",
            )
            if not args.filtered:
                u = r.unfiltered
                row += (
                    (
                        f"{u.completion:.3f}",
                        f"{u.set_asides_mean:.2f} / {u.optimum_mean:.2f} ({u.ratio:.3f}x)",
                    )
                    if u
                    else ("—", "—")
                )
            rows.append(row)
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
