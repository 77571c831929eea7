"""Ask the planner which object to pick and in which goal to place it.

Give a scene graph with objects and goals (--scene FILE), or the one-shot form: the goal
configuration (--goal FILE, or --goal-colour/--goal-depth/--goal-camera) and the current cubes
(--current FILE, or --colour/--depth/--camera). Frames are decoded here and sent raw.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pickgraph.clients.commands.common import add_connection_arguments, client_of, pose_text, run_request


def add_arguments(parser: argparse.ArgumentParser) -> None:
    inputs = parser.add_argument_group("inputs")
    inputs.add_argument("--scene", type=Path, help="scene graph JSON with objects and goals")
    inputs.add_argument("--goal", type=Path, help="scene graph JSON of the goal configuration")
    inputs.add_argument("--goal-colour", type=Path, help="colour image of the goal configuration")
    inputs.add_argument(
        "--goal-depth", type=Path, help="depth image (16-bit PNG or NPY) of the goal configuration"
    )
    inputs.add_argument("--goal-camera", type=Path, help="camera JSON of the goal frame")
    inputs.add_argument("--current", type=Path, help="scene graph JSON of the cubes to move")
    inputs.add_argument("--colour", type=Path, help="colour image of the cubes to move")
    inputs.add_argument("--depth", type=Path, help="depth image (16-bit PNG or NPY) of the cubes to move")
    inputs.add_argument("--camera", type=Path, help="camera JSON of that frame")
    guard = parser.add_mutually_exclusive_group()
    guard.add_argument("--guard", dest="guard", action="store_true", default=None, help="correct rule breaks")
    guard.add_argument("--no-guard", dest="guard", action="store_false", help="the network's raw choice")
    add_connection_arguments(parser)


def _source(
    args: argparse.Namespace, graph: Path | None, colour: Path | None, depth: Path | None, camera: Path | None
):
    from pickgraph.clients.inputs import InputError, load_frame, load_scene

    if graph is not None:
        return load_scene(graph)
    if colour is None and depth is None and camera is None:
        return None
    if colour is None or depth is None or camera is None:
        raise InputError("a frame needs a colour image, a depth image and a camera file")
    return load_frame(colour, depth, camera)


def _describe(reply) -> str:
    timing = f"{reply.timings_ms.total:.2f} ms on {reply.instance} (model {reply.model_id})"
    outlook = reply.outlook
    needs = ""
    if outlook is not None:
        bound = "" if outlook.exact else f" (bounded search: at least {outlook.lower_bound})"
        needs = (
            "direct moves finish the task"
            if outlook.direct
            else f"{outlook.set_asides} set-aside{'' if outlook.set_asides == 1 else 's'}{bound}"
        )
    if reply.status != "ok":
        meaning = "every goal is filled" if reply.status == "done" else "no move can finish the task"
        return f"{reply.status}: {meaning}{'; ' + reply.correction if reply.correction else ''}; {timing}"
    lines = [f"pick  {reply.object.id} (type {reply.object.type}) at {pose_text(reply.object.position)}"]
    if reply.goal is not None:
        lines.append(f"place {reply.goal.id} (type {reply.goal.type}) at {pose_text(reply.goal.position)}")
    else:
        lines.append(f"set it aside on the table at {pose_text(reply.target.position)}")
    if reply.corrected:
        lines.append(f"{'why' if reply.goal is None else 'corrected by the guard'}: {reply.correction}")
    if needs:
        lines.append(f"outlook: {needs}")
    lines.append(timing)
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from pickgraph.clients.inputs import InputError

    def call():
        scene = _source(args, args.scene, None, None, None)
        goal = _source(args, args.goal, args.goal_colour, args.goal_depth, args.goal_camera)
        current = _source(args, args.current, args.colour, args.depth, args.camera)
        scene_only = scene is not None and goal is None and current is None
        if not scene_only and (scene is not None or goal is None or current is None):
            raise InputError("give --scene, or a goal (--goal or a goal frame) and the current cubes")
        with client_of(args) as client:
            return client.decide(scene, goal=goal, current=current, guard=args.guard)

    return run_request(args, call, _describe)
