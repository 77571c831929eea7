"""Turn one RGB-D frame into a scene graph with the service's perception plugin.

This is how a client memorises a goal configuration: perceive it once (--json > goal.json), then
send it as --goal with every decide.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pickgraph.clients.commands.common import add_connection_arguments, client_of, pose_text, run_request

HELP = "turn one RGB-D frame into a scene graph with the service's perception plugin"
DESCRIPTION = """\
Send one RGB-D frame (colour image, depth image, camera JSON) to the planner service and
print the scene graph its perception plugin reads from it. This is how a client memorises
a goal configuration: perceive it once with --json and give the file as decide --goal.

Main options: --colour, --depth, --camera (the frame), --json (with --scene-only: the scene
graph alone), --fleet, --instance, --connect, --timeout.

example:
  pickgraph perceive --colour goal.png --depth goal_depth.png --camera camera.json \\
      --json --scene-only > goal.json
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--colour", type=Path, required=True, help="colour image")
    parser.add_argument("--depth", type=Path, required=True, help="depth image (16-bit PNG or NPY)")
    parser.add_argument("--camera", type=Path, required=True, help="camera JSON")
    parser.add_argument("--scene-only", action="store_true", help="with --json: print only the scene graph")
    add_connection_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from pickgraph.clients.inputs import load_frame

    def call():
        frame = load_frame(args.colour, args.depth, args.camera)
        with client_of(args) as client:
            reply = client.perceive(frame)
        return reply.scene if args.scene_only else reply

    def describe(reply) -> str:
        scene = reply.scene if hasattr(reply, "scene") else reply
        lines = [f"{len(scene.entities)} cubes"]
        lines += [f"  {e.id}: {e.kind} type {e.type} at {pose_text(e.position)}" for e in scene.entities]
        return "\n".join(lines)

    return run_request(args, call, describe)
