"""Roll a new model out to a fleet, one instance at a time, with a canary first; or roll it back.

Each live instance (or each one named with --to, in that order) is sent the model on its own key,
checks it against its card and against the model it serves (types, feature layout), loads it and
swaps it in between two batches, so it never stops answering; its ``info`` must then report the new
model before the next instance is touched. The first instance is the canary: it decides a probe
set of scenes (--probes, default the shipped set) before and after the swap, and the roll-out goes
on only if the new model needs the guard's correction at most --max-worse more often than the old
one; otherwise the canary is rolled back. The first failure stops the roll-out: the instances not
reached keep their model. --rollback sends each instance back to the model it served before.
Instances take models only when started with ``pickgraph serve --accept-models``.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path

from pydantic import TypeAdapter, ValidationError

from pickgraph.clients.commands.common import add_connection_arguments, client_of, instance_name
from pickgraph.cmdline.flags import fraction, wait_seconds
from pickgraph.proto.messages import SceneGraph, model_files

DEFAULT_PROBES = Path(str(files("pickgraph") / "examples" / "probes" / "scenes.json"))
PROBE_FILE = TypeAdapter(list[SceneGraph])
"""A probe file is a JSON array of scene graphs (see pickgraph.service.probes)."""


HELP = "roll a new model out to a fleet, one instance at a time with a canary first; or roll back"
DESCRIPTION = """\
Send a new model to each live instance of a fleet in turn (or to those named with --to,
in that order); each checks it against its card and its current model, swaps it in without
stopping, and must report it before the next is touched. The first instance is a canary:
it decides a set of probe scenes before and after the swap, and the roll-out goes on only
if the new model needs the guard's correction at most --max-worse more often. The first
failure stops the roll-out. Instances take models only when served with --accept-models.

Main options: --model, --rollback (each instance back to its previous model), --to,
--probes, --max-worse, --no-canary, --fleet, --connect.

examples:
  pickgraph rollout --model runs/mine
  pickgraph rollout --rollback
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--model", type=Path, help="the model (stem, .safetensors or .json)")
    what.add_argument("--rollback", action="store_true", help="send each instance back to its previous model")
    parser.add_argument(
        "--to",
        action="append",
        type=instance_name,
        metavar="INSTANCE",
        help="instances to update, in order (default: all live)",
    )
    parser.add_argument(
        "--wait", type=wait_seconds, default=5.0, metavar="S", help="seconds to wait for live instances"
    )
    canary = parser.add_argument_group("canary")
    canary.add_argument(
        "--probes",
        type=Path,
        default=DEFAULT_PROBES,
        help="JSON array of probe scene graphs (default: shipped)",
    )
    canary.add_argument(
        "--max-worse",
        type=fraction,
        default=0.05,
        help="how much more often (fraction of the probes) the new model may need the guard (default 0.05)",
    )
    canary.add_argument("--no-canary", action="store_true", help="skip the probe comparison")
    add_connection_arguments(parser)


STABLE_S = 0.5
"""A new session learns the fleet's liveliness tokens over a moment: the set of live instances
counts once it has not changed for this long."""


def _live_fleet(client, wait: float) -> list[str]:  # client: PickgraphClient
    give_up = time.monotonic() + wait
    live: list[str] = []
    since = time.monotonic()
    while time.monotonic() < give_up:
        now = client.discover()
        if now != live:
            live, since = now, time.monotonic()
        elif live and time.monotonic() - since >= STABLE_S:
            break
        time.sleep(0.1)
    return live


@dataclass(frozen=True)
class ProbeRun:
    """One model's answers to the probe set: (object id, goal id) or the refusal code, per scene;
    and on how many scenes the guard had to correct the network."""

    answers: list[tuple[str, str] | str]
    corrected: int


def _probe(args: argparse.Namespace, instance: str, scenes: list[SceneGraph]) -> ProbeRun:
    """The probe set decided by ``instance`` alone (a client pinned to it: no failover elsewhere)."""
    from pickgraph.clients.client import PickgraphError

    answers: list[tuple[str, str] | str] = []
    corrected = 0
    with client_of(argparse.Namespace(**{**vars(args), "instance": instance})) as pinned:
        for scene in scenes:
            try:
                reply = pinned.decide(scene, guard=True, scores=False)
            except PickgraphError as exc:
                if exc.code in ("timeout", "unavailable", "overloaded", "shutting_down"):
                    raise  # the instance, not the model: the roll-out stops
                answers.append(exc.code)
                continue
            chosen = reply.object.id if reply.object else reply.status
            answers.append((chosen, reply.goal.id if reply.goal else ""))
            corrected += reply.corrected
    return ProbeRun(answers, corrected)


def _canary_verdict(before: ProbeRun, after: ProbeRun, max_worse: float) -> tuple[bool, str]:
    n = len(before.answers)
    same = sum(a == b for a, b in zip(before.answers, after.answers, strict=True))
    newly_refused = sum(
        not isinstance(a, str) and isinstance(b, str)
        for a, b in zip(before.answers, after.answers, strict=True)
    )
    worse = (after.corrected - before.corrected) / n
    text = (
        f"{n} probes: same decision on {same}, guard corrections {before.corrected} -> {after.corrected}, "
        f"newly refused {newly_refused}"
    )
    return worse <= max_worse and newly_refused == 0, text


def _load_probes(path: Path) -> list[SceneGraph]:
    try:
        scenes = PROBE_FILE.validate_json(path.read_bytes())
    except OSError as exc:
        raise ValueError(f"--probes {path}: {exc.strerror or exc}") from None
    except ValidationError as exc:
        raise ValueError(
            f"--probes {path} is not a JSON array of scene graphs: {str(exc).splitlines()[0]}"
        ) from None
    if not scenes:
        raise ValueError(f"--probes {path} holds no scene")
    return scenes


def _check_model(path: Path) -> None:
    """The model's two files exist: a typo is one line before the fleet is asked anything."""
    for part in model_files(path):
        if not part.is_file():
            raise ValueError(
                f"--model {path}: {part} does not exist (a model is NAME.safetensors and NAME.json)"
            )


def run(args: argparse.Namespace) -> int:
    from pickgraph.clients.client import PickgraphError

    try:
        if args.model is not None:
            _check_model(args.model)
        probes = [] if args.rollback or args.no_canary else _load_probes(args.probes)
    except ValueError as exc:
        print(f"pickgraph rollout: {exc}", file=sys.stderr)
        return 2
    with client_of(args) as client:
        targets = args.to or _live_fleet(client, args.wait)
        if not targets:
            nobody = client.nobody(f"no live instance in fleet {args.fleet!r}")
            print(f"pickgraph rollout: error {nobody.code}: {nobody.message}", file=sys.stderr)
            return 1
        for done, name in enumerate(targets):
            try:
                before = _probe(args, name, probes) if probes and done == 0 else None
                reply = client.rollback_model(name) if args.rollback else client.push_model(args.model, name)
                info = client.info(name)
                if info.model_id != reply.model_id:
                    print(f"{name}: reports {info.model_id} after loading {reply.model_id}", file=sys.stderr)
                    return 1
                if before is not None:
                    ok, text = _canary_verdict(before, _probe(args, name, probes), args.max_worse)
                    print(f"canary {name}: {text}", file=sys.stderr if not ok else sys.stdout)
                    if not ok:
                        back = client.rollback_model(name)
                        print(f"canary {name} failed: rolled back to {back.model_id}", file=sys.stderr)
                        print(f"roll-out stopped: 0 of {len(targets)} instances updated", file=sys.stderr)
                        return 1
            except PickgraphError as exc:
                print(f"{name}: error {exc.code}: {exc.message}", file=sys.stderr)
                print(f"roll-out stopped: {done} of {len(targets)} instances updated", file=sys.stderr)
                return 1
            if args.json:
                print(reply.model_dump_json())
            else:
                print(f"{name}: {reply.previous_model_id} -> {reply.model_id} ({reply.load_ms:.0f} ms)")
    if not args.json:
        verb = "rolled back" if args.rollback else "on the new model"
        print(f"roll-out done: {len(targets)} instances {verb}")
    return 0
