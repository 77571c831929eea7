"""Every subcommand, given what a user gets wrong: a short error naming the flag, never a traceback.

Each invocation is a new ``python -m pickgraph`` process, run from an empty directory (so that a
command that would write a default output writes nothing into the checkout), many at once. The
subcommands come from the CLI's parser: one without cases here (a new one) still runs once with an
unknown flag, and in-process every typed flag of every subcommand is given a value its type or
choices refuse. None of these cases trains, evaluates or opens sapien: each must be refused before
any of that starts.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

from pickgraph.cli import COMMANDS, build_parser
from pickgraph.clients.commands.common import instance_name
from pickgraph.cmdline import flags
from tests.helpers import EXAMPLES, REPO

RGBD = EXAMPLES / "rgbd"
MODEL = str(REPO / "pickgraph" / "models" / "default")
SCENE = str(EXAMPLES / "stacks_18.json")
GOAL_CONFIGURATION = str(EXAMPLES / "goal_configuration_4.json")
NOWHERE = "/proc/nope"  # nothing can be created under /proc, not even by root


@dataclass(frozen=True)
class Bad:
    """One invocation and the words its error must hold (the flag's CLI name first)."""

    args: tuple[str, ...]
    words: tuple[str, ...]
    code: int = 2

    @property
    def command(self) -> str:
        return self.args[0]


def _files(root: Path) -> dict[str, str]:
    """The broken inputs the cases point at."""
    folder = root / "folder"
    folder.mkdir()
    notes = root / "notes.txt"
    notes.write_text("pick the red one")
    truncated = root / "truncated.json"
    truncated.write_text('{"entities": [')
    empty_scene = root / "empty.json"
    empty_scene.write_text(json.dumps({"entities": []}))
    not_a_scene = root / "list.json"
    not_a_scene.write_text("[1, 2, 3]")
    return {
        "missing": str(root / "missing.json"),
        "folder": str(folder),
        "notes": str(notes),
        "truncated": str(truncated),
        "empty_scene": str(empty_scene),
        "not_a_scene": str(not_a_scene),
        "under_a_file": str(notes / "scene.json"),  # unreadable even by root: a file is no folder
    }


# fmt: off
def _cases(f: dict[str, str]) -> list[Bad]:
    frame = ("--colour", str(RGBD / "goal_colour.png"), "--depth", str(RGBD / "goal_depth.png"))
    camera = ("--camera", str(RGBD / "camera.json"))
    nobody = ("--connect", "tcp/127.0.0.1:9", "--timeout", "0.2")  # never reached: inputs fail first
    train = ("train", "--out", "m", "--quiet")
    table1 = ("eval", "--scenario", "table1", "--runs", "1")
    calibrate = ("calibrate", *frame, *camera, "--cubes", GOAL_CONFIGURATION, "--out", "cell.json")
    return [
        # decide: files, a goal configuration as --scene, endpoints, timeouts, names
        Bad(("decide", "--scene", f["missing"], *nobody), ("--scene", "missing.json", "No such file")),
        Bad(("decide", "--scene", f["folder"], *nobody), ("--scene", "Is a directory")),
        Bad(("decide", "--scene", f["under_a_file"], *nobody), ("--scene", "Not a directory")),
        Bad(("decide", "--scene", f["notes"], *nobody), ("--scene", "is not JSON")),
        Bad(("decide", "--scene", f["not_a_scene"], *nobody), ("--scene", "is not a scene graph")),
        Bad(("decide", "--scene", GOAL_CONFIGURATION, *nobody), ("no_goals", "--scene", "4 objects")),
        Bad(("decide", "--goal", f["empty_scene"], "--current", SCENE, *nobody), ("no_goals", "--goal")),
        Bad(("decide", "--scene", SCENE, "--connect", "127.0.0.1:7447"), ("--connect", "tcp/127.0.0.1:7447")),
        Bad(("decide", "--scene", SCENE, "--connect", "tcp/127.0.0.1:74470"), ("--connect", "port 74470")),
        Bad(("decide", "--scene", SCENE, "--timeout", "0"), ("--timeout", "above 0")),
        Bad(("decide", "--scene", SCENE, "--timeout", "nan"), ("--timeout", "finite")),
        Bad(("decide", "--scene", SCENE, "--timeout", "1e9"), ("--timeout", "at most")),
        Bad(("decide", "--scene", SCENE, "--fleet", "a/b"), ("--fleet", "'a/b'")),
        Bad(("decide", "--scene", SCENE, "--zenoh-config", f["missing"]), ("--zenoh-config", "no such file")),
        Bad(("decide", "--scene", SCENE, "--zenoh-config", f["notes"]), ("--zenoh-config", "zenoh refuses")),
        Bad(("decide", "--goal-colour", f["missing"], "--goal-depth", f["missing"], "--goal-camera",
             f["missing"], "--current", SCENE, *nobody), ("--goal-colour", "no such file")),
        # perceive
        Bad(("perceive", "--colour", f["missing"], "--depth", f["missing"], *camera, *nobody), ("--colour",)),
        Bad(("perceive", "--colour", f["notes"], "--depth", f["notes"], *camera, *nobody), ("--colour",)),
        Bad(("perceive", *frame, "--camera", f["truncated"], *nobody), ("--camera", "not a camera file")),
        Bad(("perceive", *frame, "--camera", f["folder"], *nobody), ("--camera", "Is a directory")),
        # info
        Bad(("info", "--connect", "ftp/127.0.0.1:21"), ("--connect", "unknown protocol 'ftp'")),
        Bad(("info", "--instance", "a*"), ("--instance", "'a*'")),
        Bad(("info", "--all", "--timeout", "-0.5"), ("--timeout",)),
        Bad(("info", "--zenoh-config", f["folder"]), ("--zenoh-config", "is a directory")),
        # rollout
        Bad(("rollout", "--model", f["missing"], *nobody), ("--model", "does not exist")),
        Bad(("rollout", "--model", MODEL, "--probes", f["notes"], *nobody), ("--probes", "not a JSON array")),
        Bad(("rollout", "--model", MODEL, "--probes", f["missing"], *nobody), ("--probes", "No such file")),
        Bad(("rollout", "--model", MODEL, "--max-worse", "2"), ("--max-worse", "fraction")),
        Bad(("rollout", "--model", MODEL, "--wait", "nan"), ("--wait", "finite")),
        Bad(("rollout", "--rollback", "--to", "a/b"), ("--to", "'a/b'")),
        # serve: endpoints, numbers, files, plugins, security
        Bad(("serve", "--listen", "127.0.0.1:7447"), ("--listen", "write tcp/127.0.0.1:7447")),
        Bad(("serve", "--connect", "tcp/127.0.0.1:0"), ("--connect", "port 0")),
        Bad(("serve", "--max-batch", "0"), ("--max-batch", "greater than or equal to 1")),
        Bad(("serve", "--batch-wait-ms", "nan"), ("--batch-wait-ms",)),
        Bad(("serve", "--metrics-port", "70000"), ("--metrics-port", "65535")),
        Bad(("serve", "--threads", "-1"), ("--threads",)),
        Bad(("serve", "--accept-models", "--listen", "tcp/0.0.0.0:7447"), ("--init-security", "--insecure")),
        Bad(("serve", "--model", f["missing"], "--listen", "tcp/127.0.0.1:0"), ("--model", "does not exist")),
        Bad(("serve", "--perception", "nosuch", "--listen", "tcp/127.0.0.1:0"), ("--perception", "nosuch")),
        Bad(("serve", "--init-security", NOWHERE), ("--init-security", NOWHERE)),
        Bad(("serve", "--init-security", "sec", "--router-endpoint", "tls/h:99999"), ("--router-endpoint",)),
        # router
        Bad(("router", "--listen", "localhost:7447"), ("--listen", "tcp/localhost:7447")),
        Bad(("router", "--lease-ms", "-5"), ("--lease-ms", "greater than 0")),
        Bad(("router", "--zenoh-config", f["missing"]), ("--zenoh-config", "no such file")),
        # train: every mistake before the first epoch
        Bad(("train", "--out", NOWHERE, "--epochs", "1", "--quiet"), ("--out", NOWHERE, "cannot write")),
        Bad((*train, "--epochs", "0"), ("--epochs", "greater than or equal to 1")),
        Bad((*train, "--init", f["missing"]), ("--init", "does not exist")),
        # eval: every mistake before the first task
        Bad(("eval", "--scenario", "nosuch"), ("--scenario", "invalid choice")),
        Bad((*table1[:3], "--runs", "10000000000"), ("--runs", "less than or equal to")),
        Bad((*table1, "--cube-edge", "nan"), ("--cube-edge",)),
        Bad((*table1, "--model", f["missing"]), ("--model", "does not exist")),
        Bad((*table1, "--json", f"{NOWHERE}/table1.json"), ("--json", NOWHERE)),
        Bad((*table1, "--json", f["folder"]), ("--json", "is a directory")),
        Bad((*table1, "--record"), ("--record", "--model")),
        Bad(("eval", "--scenario", "fig4", "--runs", "1", "--plot", f"{NOWHERE}.png"), ("--plot", NOWHERE)),
        # experiment, average
        Bad(("experiment", "nosuch"), ("NAME", "invalid choice")),
        Bad(("experiment", "table3", "--quick", "--out", NOWHERE), ("--out", NOWHERE)),
        Bad(("experiment", "table3", "--quick", "--threads", "0"), ("--threads",)),
        Bad(("average", "--out", NOWHERE, MODEL, MODEL), ("--out", NOWHERE)),
        # demo, hardware: refused before the cell (sapien) is built
        Bad(("demo", "--objects", "0"), ("--objects", "greater than or equal to 1")),
        Bad(("demo", "--cell", "nosuch", "--objects", "3", "--types", "2"), ("nosuch",)),
        Bad(("hardware", "--episodes", "0"), ("--episodes", "greater than or equal to 1")),
        Bad(("hardware", "--cube-edge", "-0.01"), ("--cube-edge", "greater than 0")),
        Bad(("hardware", "--min-objects", "9", "--max-objects", "4"), ("--min-objects", "--max-objects")),
        Bad(("hardware", "--out", NOWHERE, "--episodes", "1"), ("--out", NOWHERE)),
        # calibrate
        Bad(("calibrate", "--colour", f["missing"], *calibrate[3:]), ("--colour", "no such file")),
        Bad(("calibrate", *calibrate[1:5], "--camera", f["notes"], *calibrate[7:]), ("--camera", "file")),
        Bad(("calibrate", *calibrate[1:3], "--depth", f["folder"], *calibrate[5:]), ("--depth", "directory")),
        # plugin
        Bad(("plugin", "check", "camera", "hsv"), ("KIND", "invalid choice")),
        Bad(("plugin", "check", "motion", "nosuch"), ("nosuch",)),
    ]
# fmt: on


def _run(args: tuple[str, ...], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "pickgraph", *args], capture_output=True, text=True, timeout=120, cwd=cwd
    )


def _problem(case: Bad, done: subprocess.CompletedProcess) -> str | None:
    """What is wrong with how ``case`` was refused, or None."""
    said = done.stderr.strip()
    if done.returncode != case.code:
        return f"exit code {done.returncode}, expected {case.code}"
    if "Traceback" in done.stderr:
        return "a traceback"
    if len(said.splitlines()) != 1:
        return f"{len(said.splitlines())} lines on stderr"
    missing = [word for word in case.words if word not in said]
    return f"does not say {missing}" if missing else None


def _unknown_flag(command: str, parser: argparse.ArgumentParser) -> Bad:
    """``command --no-such-flag``: argparse names it, or first the flags the command requires."""
    own = _subcommands_of(parser)[command]
    return Bad((command, "--no-such-flag"), ("required",) if _needs_something(own) else ("--no-such-flag",))


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def test_every_bad_invocation_is_one_line_naming_the_flag(tmp_path):
    files = _files(tmp_path)
    work = tmp_path / "cwd"  # where default outputs would land
    work.mkdir()
    cases = _cases(files)
    assert len(cases) >= 40
    # A subcommand without cases of its own (a new one) still runs once, with an unknown flag.
    parsers = _subcommands()
    covered = {case.command for case in cases}
    cases += [_unknown_flag(name, build_parser(name)) for name in sorted(set(parsers) - covered)]
    started = time.monotonic()
    with ThreadPoolExecutor(max_workers=max(2, os.cpu_count() or 2)) as pool:
        results = list(pool.map(lambda case: _run(case.args, work), cases))
    took = time.monotonic() - started
    wrong = [
        f"pickgraph {' '.join(case.args)}: {problem}\n    {done.stderr.strip()[-400:]}"
        for case, done in zip(cases, results, strict=True)
        if (problem := _problem(case, done)) is not None
    ]
    assert not wrong, f"{len(wrong)} of {len(cases)} refused wrongly:\n" + "\n".join(wrong)
    assert all(not done.stdout for done in results), "an error also printed a result"
    written = sorted(str(p.relative_to(work)) for p in work.rglob("*") if p.is_file())
    assert not written, f"refused commands wrote {written}"
    print(f"{len(cases)} bad invocations in {took:.1f} s")


# A value each argparse type refuses; an option of another type (Path, str) takes any text.
_REFUSED_BY_TYPE = {
    int: "1.5",
    float: "abc",
    flags.finite: "nan",
    flags.seconds: "0",
    flags.wait_seconds: "-1",
    flags.fraction: "nan",
    flags.listen_endpoint: "127.0.0.1:7447",
    flags.connect_endpoint: "tcp/127.0.0.1:99999",
    instance_name: "a/b",
}


def _typed_options(parser: argparse.ArgumentParser) -> list[tuple[str, str]]:
    """(flag, a value it refuses) for each option that has a type or choices to refuse it."""
    out = []
    for action in parser._actions:
        if not action.option_strings or action.nargs == 0:
            continue
        if action.choices is not None:
            out.append((action.option_strings[0], "no-such-choice"))
        elif action.type in _REFUSED_BY_TYPE:
            out.append((action.option_strings[0], _REFUSED_BY_TYPE[action.type]))  # type: ignore[index]
    return out


def _needs_something(parser: argparse.ArgumentParser) -> bool:
    """Whether the subcommand refuses to run without some flag (then that is its first complaint)."""
    groups = parser._mutually_exclusive_groups
    return any(a.required for a in parser._actions) or any(g.required for g in groups)


def _parse_error(parser: argparse.ArgumentParser, argv: list[str]) -> str:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), pytest.raises(SystemExit) as exited:
        parser.parse_args(argv)
    said = err.getvalue().strip()
    assert exited.value.code == 2, argv
    assert len(said.splitlines()) == 1 and "Traceback" not in said, said
    return said


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_typed_flag_refuses_a_bad_value_on_one_line(command):
    """In-process (argparse only, no command runs), for any subcommand the parser has: an unknown
    flag, and each flag with a type or choices given a value they refuse."""
    parser = build_parser(command)
    own = _subcommands_of(parser)[command]
    unknown = _parse_error(parser, [command, "--no-such-flag"])
    assert all(word in unknown for word in _unknown_flag(command, parser).words), unknown
    for flag, value in _typed_options(own):
        said = _parse_error(parser, [command, f"{flag}={value}"])
        assert flag in said, said


def _subcommands_of(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)
