"""Run one of the paper's experiments: train its models, evaluate them, and write its table and plots.

The experiments (described at the end of --help, and by --list) are table1, table2, fig4,
table3, ablations, and beyond (the shipped models on harder tasks than the paper's; evaluation
only). A run can be stopped and started again: each trained model (in --models) and each
evaluation (in OUT/evals) is kept under a name spelled out of its configuration and never made
twice, so a second run goes on where the first stopped, and fig4 and ablations reuse table1's
models. Results go to OUT/NAME/ (OUT/NAME-quick/ with --quick): results.json, NAME.md (our values
beside the paper's) and the plots. OUT is runs/experiments unless given: the committed results
are rewritten only with --out docs/results/experiments. Before it starts, the command prints how
long it expects to take, from a training step it times on this machine (--plan prints only that).

    pickgraph experiment --list
    pickgraph experiment table1 --plan          # what it would train and evaluate, and how long
    pickgraph experiment table1                 # 27 models (wall time: docs/results.md)
    pickgraph experiment fig4 --quick --out /tmp/exp
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

DESCRIPTIONS = {
    "table1": "27 models: demonstrations {20, 300, 1000} x layers {2, 4, 8} x max objects {4, 8, 12}",
    "table2": "12 models: 600 and 1000 demonstrations x N = 3..8 types",
    "fig4": "Table I's three 8-layer, 1000-demonstration models against 4..40 objects",
    "table3": "one model of 20 single-type tasks on 6-pyramid, 3x3 stacks, 40-block stacking",
    "ablations": "no reachability, GNN_obj alone, GNN_goal alone, GAT against SAGE",
    "beyond": "the shipped models against targets beyond the paper and on harder task distributions",
}
"""What --list says of each experiment (here, not beside the definitions: the parser is built
without importing torch); the names are those of ``configuration.EXPERIMENTS``."""
NAMES = tuple(DESCRIPTIONS)


HELP = "run one of the paper's experiments: train its models, evaluate them, write its table"
DESCRIPTION = """\
Run one of the paper's experiments end to end: train the models it needs, evaluate them,
and write results.json, NAME.md (our values beside the paper's) and the plots to OUT/NAME/.
A run is resumable: each model and evaluation is kept under a key made of its
configuration and never made twice, so an interrupted run goes on where it stopped. Before
it starts, it prints an estimate of the time it will take on this machine.

Main options: NAME (--list shows them), --plan (what it would do, and how long), --quick
(tiny sizes, seconds), --out (default runs/experiments), --models (where models are kept),
--no-train (evaluate only the models already there).

examples:
  pickgraph experiment --list
  pickgraph experiment table1 --plan
  pickgraph experiment fig4 --quick --out /tmp/exp
"""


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
    parser.epilog = "experiments:\n" + "\n".join(
        f"  {name:10s} {description}" for name, description in DESCRIPTIONS.items()
    )


def run(args: argparse.Namespace) -> int:
    if args.list:
        for name, description in DESCRIPTIONS.items():
            print(f"{name:10s} {description}")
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
    from pickgraph.experiments.configuration import experiment, output_dir
    from pickgraph.experiments.report import write_report
    from pickgraph.experiments.runner import estimate, run_plan
    from pickgraph.experiments.store import Store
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
