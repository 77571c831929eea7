"""Run one of the paper's experiments: train its models, evaluate them, and write its table and plots.

Experiments (--list shows them): table1, table2, fig4, table3, ablations, and beyond (the
shipped models on harder tasks than the paper's; evaluation only). Each is resumable: a
model or an evaluation is stored under a key spelled out of its configuration (models in --models,
evaluations in OUT/evals) and never made twice, so an interrupted run goes on where it stopped and
fig4 and ablations reuse table1's models. Results go to OUT/NAME/ (OUT/NAME-quick/ with --quick):
results.json, NAME.md (our values beside the paper's) and the plots. OUT is runs/experiments unless
given: the committed results are rewritten only with --out docs/results/experiments. Before it
starts, the command prints an estimate of the time it will take, from a training step it measures
on this machine.

    pickgraph experiment --list
    pickgraph experiment table1 --plan          # what it would train and evaluate, and how long
    pickgraph experiment table1                 # 27 models (wall time: docs/results.md)
    pickgraph experiment fig4 --quick --out /tmp/exp
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

NAMES = ("table1", "table2", "fig4", "table3", "ablations", "beyond")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "name", nargs="?", choices=NAMES, metavar="NAME", help="the experiment: " + ", ".join(NAMES)
    )
    parser.add_argument("--list", action="store_true", help="list the experiments and exit")
    parser.add_argument(
        "--quick", action="store_true", help="tiny sizes (seconds): the same code path, for tests and trials"
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("runs/experiments"),
        help="results directory (default runs/experiments; the committed ones: docs/results/experiments)",
    )
    parser.add_argument(
        "--models",
        type=Path,
        default=Path("runs/experiments"),
        help="where trained models are kept (default runs/experiments)",
    )
    parser.add_argument(
        "--plan", action="store_true", help="print what would run and the estimate, then exit"
    )
    parser.add_argument(
        "--no-train",
        action="store_true",
        help="train nothing: only evaluate models that are already there (the rest stays partial)",
    )
    parser.add_argument(
        "--threads", type=int, default=1, metavar="N", help="torch and BLAS threads (default 1)"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    if args.list:
        from pickgraph.policy.experiments import DESCRIPTIONS

        for name in NAMES:
            print(f"{name:10s} {DESCRIPTIONS[name]}")
        return 0
    if args.name is None:
        print("error: name an experiment (or --list)", file=sys.stderr)
        return 2
    if not 1 <= args.threads <= 1024:
        print(f"error: --threads: give 1 to 1024 threads, not {args.threads}", file=sys.stderr)
        return 2
    if not args.plan:  # what it writes is checked before it trains
        from pickgraph.cmdline.flags import FlagError, writable

        try:
            writable(args.out, "--out", folder=True)
            writable(args.models, "--models", folder=True)
        except FlagError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    from pickgraph.policy.experiments import experiment, output_dir, write_report
    from pickgraph.policy.experiments_runner import Store, estimate, run_plan
    from pickgraph.policy.threads import configure_threads

    configure_threads(args.threads)
    exp = experiment(args.name, quick=args.quick)
    store = Store(args.out, args.models)
    if args.plan:
        print(estimate(exp.models, exp.evals, store, exp.name, train=not args.no_train))
        return 0
    report = run_plan(
        exp.models,
        exp.evals,
        store,
        exp.name,
        threads=args.threads,
        progress=not args.quiet,
        after_each=lambda: write_report(exp, store),
        train=not args.no_train,
    )
    markdown = write_report(exp, store)
    print(
        f"{exp.name}: trained {len(report.trained)} models, ran {len(report.evaluated)} evaluations in "
        f"{report.seconds:.0f} s; wrote {markdown} and {output_dir(args.out, exp) / 'results.json'}"
    )
    print(markdown.read_text())
    return 0
