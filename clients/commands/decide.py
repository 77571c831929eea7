"""Ask the planner which object to pick and in which goal to place it.

Give a scene graph with objects and goals (--scene FILE), or the one-shot form: the goal
configuration (--goal FILE, or --goal-colour/--goal-depth/--goal-camera) and the current cubes
(--current FILE, or --colour/--depth/--camera). Frames are decoded here and sent raw.

Exit codes: 0 a decision (or every goal filled, or no move can finish the task), 1 the fleet
refused or could not be reached, 2 an input to fix: a file that cannot be used, or a scene with no
goals (``no_goals``: a goal configuration given as --scene, most likely).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pickgraph.clients.commands.common import add_connection_arguments, client_of, pose_text, run_request

HELP = "ask the planner which cube to pick and in which goal to place it"
DESCRIPTION = """\
Ask the planner service which cube to pick and where to place it. Give a scene graph with
objects and goals (--scene FILE), or the goal configuration (--goal FILE, or
--goal-colour/--goal-depth/--goal-camera) and the current cubes (--current FILE, or
--colour/--depth/--camera): pictures are read here and sent to the service's perception.

Main options: --guard/--no-guard, --json (the reply for scripts), --fleet, --instance,
--connect and --mode client (where the service is), --timeout.

Exit status: 0 a decision (or every goal filled, or no move can finish the task), 1 the
fleet refused or could not be reached, 2 an input to fix (a file that cannot be used, or a
scene with no goals).

examples:
  pickgraph decide --scene scene.json
  pickgraph decide --goal goal.json --colour c.png --depth d.png --camera camera.json
"""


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
    graph: Path | None,
    colour: Path | None,
    depth: Path | None,
    camera: Path | None,
    flags: tuple[str, str, str, str],
):
    """A graph, a frame (colour, depth, camera) or None; an InputError names the flag (``flags``:
    the graph's, the colour's, the depth's, the camera's) of the file it cannot use."""
    from pickgraph.clients.inputs import InputError, load_frame, load_scene

    graph_flag, *frame_flags = flags
    if graph is not None:
        return load_scene(graph, graph_flag)
    if colour is None and depth is None and camera is None:
        return None
    if colour is None or depth is None or camera is None:
        raise InputError(
            f"a frame needs a colour image, a depth image and a camera file: {', '.join(frame_flags)}"
        )
    return load_frame(colour, depth, camera, (flags[1], flags[2], flags[3]))


def _no_goals(args: argparse.Namespace, scene, goal) -> str | None:  # -> the no_goals line, or None
    """What the service answers ``no_goals`` to, said before anything is sent: a --scene without
    goals, or a --goal file without cubes (frames are counted by the service's perception)."""
    from pickgraph.proto.messages import SceneGraph

    if scene is not None:
        goals = sum(e.kind == "goal" for e in scene.entities)
        if goals == 0:
            objects = len(scene.entities)
            return (
                f"no_goals: --scene {args.scene} has {objects} object{'' if objects == 1 else 's'} and "
                "no goals: was a goal configuration given as --scene? Give it as --goal FILE and the "
                "cubes to move as --current FILE"
            )
    if isinstance(goal, SceneGraph) and not goal.entities:
        return f"no_goals: --goal {args.goal} has no cubes: the goal configuration is the cubes where they go"
    return None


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
        scene = _source(args.scene, None, None, None, ("--scene", "", "", ""))
        goal = _source(
            args.goal, args.goal_colour, args.goal_depth, args.goal_camera,
            ("--goal", "--goal-colour", "--goal-depth", "--goal-camera"),
        )  # fmt: skip
        current = _source(
            args.current, args.colour, args.depth, args.camera,
            ("--current", "--colour", "--depth", "--camera"),
        )  # fmt: skip
        scene_only = scene is not None and goal is None and current is None
        if not scene_only and (scene is not None or goal is None or current is None):
            raise InputError("give --scene, or a goal (--goal or a goal frame) and the current cubes")
        if (nothing_to_do := _no_goals(args, scene, goal)) is not None:
            raise InputError(nothing_to_do)  # the service would answer no_goals: nothing to ask it
        with client_of(args) as client:
            return client.decide(scene, goal=goal, current=current, guard=args.guard)

    return run_request(args, call, _describe, refused=_refused)


def _refused(reply) -> str | None:
    """A reply that is the user's input to fix: ``no_goals`` (one line, and exit code 2)."""
    if reply.status == "no_goals":
        return (
            "no_goals: the service found no goal in what was sent (the goal configuration's pictures "
            "show no cubes, or a goal configuration was sent as the scene)"
        )
    return None
