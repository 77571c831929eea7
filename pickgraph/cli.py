"""The ``pickgraph`` command: a thin dispatcher; each subcommand lives beside the code it drives.

A command module defines ``HELP`` (its line in ``pickgraph --help``), ``DESCRIPTION`` (its
``--help`` text, written for its user: what it does, its main options, an example),
``add_arguments(parser)`` and ``run(args) -> int``; its docstring is for its readers."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from typing import NoReturn

# name -> the command's module.
COMMANDS = {
    "train": "pickgraph.policy.commands.train",
    "eval": "pickgraph.policy.commands.evaluate",
    "experiment": "pickgraph.experiments.command",
    "average": "pickgraph.policy.commands.average",
    "demo": "pickgraph.demo",
    "serve": "pickgraph.service.commands.serve",
    "router": "pickgraph.service.commands.router",
    "decide": "pickgraph.clients.commands.decide",
    "perceive": "pickgraph.clients.commands.perceive",
    "info": "pickgraph.clients.commands.info",
    "rollout": "pickgraph.clients.commands.rollout",
    "calibrate": "pickgraph.calibrate",
    "hardware": "pickgraph.hardware",
    "plugin": "pickgraph.plugin_check.command",
    "ros2": "pickgraph.clients.commands.ros2",
    "replay": "pickgraph.clients.commands.replay",
}


class _Parser(argparse.ArgumentParser):
    """argparse with its mistakes on one line: the usage of a command with thirty flags hides the
    one line that says what was wrong (``--help`` prints it)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """Every subcommand, with the arguments of ``command`` only when one is named (the others'
    add_arguments may import heavy libraries: the train flags read their defaults from torch-side
    configs, and a client command should not wait seconds for torch)."""
    parser = _Parser(
        prog="pickgraph",
        description="Task planning for robot pick-and-place: a two-GNN policy that says which cube "
        "to pick and in which goal to place it.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(module_name)
        sub_parser = sub.add_parser(
            name,
            help=module.HELP,
            description=module.DESCRIPTION,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        if command is None or name == command:
            module.add_arguments(sub_parser)
        sub_parser.set_defaults(_module=module)
    return parser


def _version() -> str:
    from pickgraph import __version__

    return __version__


def main(argv: Sequence[str] | None = None) -> int:
    given = list(sys.argv[1:] if argv is None else argv)
    command = next((word for word in given if not word.startswith("-")), None)
    args = build_parser(command if command in COMMANDS else None).parse_args(given)
    from pickgraph.clients.inputs import InputError
    from pickgraph.cmdline.flags import FlagError
    from pickgraph.proto.errors import ProtocolError

    try:
        return int(args._module.run(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    # What a command did not report itself: a refusal or an unreachable fleet, a file it cannot use.
    except ProtocolError as exc:
        print(f"pickgraph {args.command}: error {exc.code}: {exc.message}", file=sys.stderr)
        return 1
    except (InputError, FlagError) as exc:
        print(f"pickgraph {args.command}: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a path the user gave that cannot be read or written: never a traceback
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"pickgraph {args.command}: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        # A model file or cell file that does not load, raised where the command did not expect it.
        if not _is_input_error(exc):
            raise
        print(f"pickgraph {args.command}: {exc}", file=sys.stderr)
        return 2


def _is_input_error(exc: BaseException) -> bool:
    """A model or cell file that cannot be used: the errors of modules that are loaded already
    (importing the checkpoint module here would load torch for every client command)."""
    kinds = [
        getattr(sys.modules.get(module), name, None)
        for module, name in (
            ("pickgraph.policy.checkpoint", "ModelFileError"),
            ("pickgraph.proto.cell", "CellError"),
            ("pickgraph.plugins.registry", "PluginError"),
        )
    ]
    return any(isinstance(exc, kind) for kind in kinds if isinstance(kind, type))
