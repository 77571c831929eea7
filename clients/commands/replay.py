"""Ask the planner again every decision of a recorded episode, and report any that differ.

FILE is an episode bag (rosbag2, MCAP) written by `pickgraph demo --record FILE` (or any
EpisodeRecorder): each decision is asked again with its recorded request, and the answer compared
with the recorded one by what the cell would do: status, action, the object picked, the goal
filled, the target pose (to 0.1 mm) and whether the guard corrected the network. Scores are not
compared; a model other than the recorded one is named in the report.

Exit codes: 0 every decision is the same, 1 some differ (or the fleet refused or could not be
reached), 2 FILE is not an episode bag.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pickgraph.clients.commands.common import add_connection_arguments, client_of

HELP = "ask the planner again every decision of a recorded episode; report any that differ"
DESCRIPTION = """\
Read an episode bag (rosbag2, MCAP) written by pickgraph demo --record, ask the planner
again each decision with its recorded request, and compare the answers by what the cell
would do: status, action, the cube picked, the goal filled, the target pose (to 0.1 mm)
and whether the guard corrected the network. Scores are not compared; a model other than
the recorded one is named in the report.

Main options: FILE, --json, --fleet, --instance, --connect.

Exit status: 0 every decision is the same, 1 some differ (or the fleet refused or could
not be reached), 2 FILE is not an episode bag.

example:
  pickgraph replay runs/episode
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from pickgraph.clients.ros2.interfaces import DEFAULT_DISTRO, DISTROS

    parser.add_argument("file", type=Path, metavar="FILE", help="the episode bag (a rosbag2 folder)")
    parser.add_argument(
        "--distro",
        choices=sorted(DISTROS),
        default=DEFAULT_DISTRO,
        help="ROS 2 types of the bag (default %(default)s)",
    )
    add_connection_arguments(parser)


def _move(key: tuple) -> str:
    status, action, obj, goal, target, corrected = key
    if status != "ok":
        return status
    where = f"into {goal}" if goal else f"aside at {target[:3] if target else '?'}"
    return f"{action}: {obj} {where}{' (corrected)' if corrected else ''}"


def run(args: argparse.Namespace) -> int:
    from pickgraph.clients.client import PickgraphError
    from pickgraph.clients.ros2.convert import decide_kwargs, decision_key
    from pickgraph.clients.ros2.recording import RecordingError, recorded_decisions

    try:
        recorded = list(recorded_decisions(args.file, distro=args.distro))
    except (RecordingError, OSError) as exc:
        print(f"pickgraph replay: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # rosbags' reader errors: a folder that is not a readable bag
        print(f"pickgraph replay: {args.file}: not a readable bag: {exc}", file=sys.stderr)
        return 2
    if not recorded:
        print(f"pickgraph replay: {args.file} holds no decisions", file=sys.stderr)
        return 2
    report = []
    try:
        with client_of(args) as client:
            for step in recorded:
                again = client.decide(**decide_kwargs(step.request))
                was, now = decision_key(step.reply), decision_key(again)
                report.append(
                    {
                        "step": step.step,
                        "seconds": round(step.seconds, 6),
                        "same": was == now,
                        "recorded": _move(was),
                        "replayed": _move(now),
                        "recorded_model": step.reply.model_id,
                        "replayed_model": again.model_id,
                    }
                )
    except PickgraphError as exc:
        print(f"pickgraph replay: error {exc.code}: {exc.message}", file=sys.stderr)
        return 1
    differ = [r for r in report if not r["same"]]
    if args.json:
        print(json.dumps({"decisions": len(report), "differ": len(differ), "steps": report}, indent=2))
    else:
        for r in report:
            models = (
                ""
                if r["recorded_model"] == r["replayed_model"]
                else (f" [recorded with {r['recorded_model']}, replayed with {r['replayed_model']}]")
            )
            if r["same"]:
                verdict = f"same: {r['recorded']}"
            else:
                verdict = f"DIFFERS: recorded {r['recorded']}, now {r['replayed']}"
            print(f"step {r['step']} at {r['seconds']:.3f} s: {verdict}{models}")
        print(f"{len(report)} decisions replayed, {len(differ)} differ")
    return 1 if differ else 0
