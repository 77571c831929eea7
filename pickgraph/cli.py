"""The ``pickgraph`` command: a thin dispatcher; each subcommand lives beside the code it drives."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# name -> module that defines ``add_arguments(parser)`` and ``run(args) -> int``.
COMMANDS = {
    "train": "pickgraph.policy.commands.train",
    "eval": "pickgraph.policy.commands.evaluate",
    "demo": "pickgraph.demo",
    "serve": "pickgraph.service.commands.serve",
    "decide": "pickgraph.clients.commands.decide",
    "perceive": "pickgraph.clients.commands.perceive",
    "info": "pickgraph.clients.commands.info",
    "rollout": "pickgraph.clients.commands.rollout",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pickgraph",
        description="Task planning for robot pick-and-place: a two-GNN policy that says which cube "
        "to pick and in which goal to place it.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(module_name)
        doc = (module.__doc__ or "").strip()
        sub_parser = sub.add_parser(
            name,
            help=doc.splitlines()[0] if doc else None,
            description=doc,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.add_arguments(sub_parser)
        sub_parser.set_defaults(_module=module)
    return parser


def _version() -> str:
    from pickgraph import __version__

    return __version__


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._module.run(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
