"""Run the main job: one pick-and-place task in closed loop through the decision service.

Starts a planner service (the shipped model, guard on) on a loopback port, with zenoh's multicast
scouting off; opens a client; lays out a task in a robot cell (the ``sapien`` physics cell by default,
any ``pickgraph.sim`` plugin by name); shows the service the goal configuration once; then, until
every goal is filled, asks the service which cube to pick and where to put it — into a goal, or
set aside on a free spot of the table when no direct move can finish the task — plans the
pick-and-place with the ``panda`` motion plugin, and executes it in the cell, which reports what
it carried where. Each step is printed; the end compares the cell with the goal configuration.
Tasks are drawn as a user sets them up (object stacks, goal stacks and types independent: three
in four 12-cube tasks need set-asides); ``--filtered`` draws only tasks direct moves can finish.

With ``--rgbd`` the client sees the cell only through the cameras of its cell description (ray-cast
by ``pickgraph.plugins.sim.camera``): the service's ``hsv`` perception plugin reads the picture of the
goal configuration once (``perceive``), and each step's decision is asked with the current picture.
When the fixed camera's picture cannot be right (a cube cut by its border, or fewer cubes of a type
than the goals need: a cube hidden behind a stack), the loop looks again with the wrist camera from
poses around the stacks (``pickgraph.looking``), says what it did, and asks with the fused scene.
"""

from __future__ import annotations

import argparse
import dataclasses
import socket
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator
from pydantic_core import PydanticCustomError

from pickgraph.proto.flags import add_flag, flag_error, values
from pickgraph.proto.messages import AvoidMove, DecideReply, SceneGraph

MAX_DEMO_OBJECTS = 40
"""Cubes a demo task may have: the workspace holds 40 in stacks of up to 4, 5 cm apart."""
MAX_REFUSALS_PER_STEP = 8
"""Motions refused in one step before the demo gives up (each refused move is avoided next)."""


class DemoSettings(BaseModel):
    """Everything ``pickgraph demo`` is run with: the one definition of each flag's default and help."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    objects: int = Field(
        12, ge=1, le=MAX_DEMO_OBJECTS, description=f"cubes in the task, 1..{MAX_DEMO_OBJECTS}"
    )
    types: int = Field(4, ge=1, description="cube types (colours) in the task, 1..--objects")
    seed: int = Field(0, description="seed of the task layout")
    filtered: bool = Field(
        False,
        description="draw only tasks that direct moves can finish (the paper's generator); "
        "default: unfiltered",
    )
    cell: str = Field(
        "sapien",
        description="robot cell: a pickgraph.sim plugin (sapien: physics; kinematic moves cubes exactly)",
    )
    cell_file: Path | None = Field(
        None,
        description="the cell description (JSON or TOML; see proto/cell.py): cube edge, table, palette, "
        "cameras; default: the world of proto/world.py",
    )
    motion: str = Field("panda", description="motion backend: a pickgraph.motion plugin")
    model: Path | None = Field(None, description="model path (default: the shipped model)")
    guard: bool = Field(True, description="execute the raw GNN's decisions (the guard off)")
    rgbd: bool = Field(
        False,
        description="show the service pictures, not scene graphs: RGB-D frames of the cell's cameras "
        "(ray-cast), read by the service's hsv perception plugin; when the fixed camera's view cannot be "
        "right, the loop looks again with the wrist camera",
    )
    fault: Literal["knock", "drop"] | None = Field(
        None,
        description="sapien cell: knock a stack over (knock) or drop the carried cube on its way (drop) at "
        "step --fault-step, seeded by --seed; the loop looks again and goes on",
    )
    fault_step: int = Field(3, description="the step --fault happens at")

    @field_validator("types")
    @classmethod
    def _one_cube_per_type_at_least(cls, types: int, info: ValidationInfo) -> int:
        objects = info.data.get("objects")  # absent: --objects itself was refused
        if objects is not None and types > objects:
            raise PydanticCustomError(
                "too_many_types",
                "must be 1..{objects} (the cubes), got {types}",
                {"objects": objects, "types": types},
            )
        return types


_FLAGS = {
    "--objects": "objects", "--types": "types", "--seed": "seed", "--filtered": "filtered", "--cell": "cell",
    "--cell-file": "cell_file", "--motion": "motion", "--model": "model", "--no-guard": "guard",
    "--rgbd": "rgbd", "--fault": "fault", "--fault-step": "fault_step",
}  # fmt: skip
"""Flag -> DemoSettings field: defaults and help come from the field."""
_METAVARS = {"cell": "NAME", "cell_file": "FILE", "motion": "NAME", "model": "PATH"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    for flag, field in _FLAGS.items():
        extra = {"metavar": _METAVARS[field]} if field in _METAVARS else {}
        add_flag(parser, flag, DemoSettings, field, negate=field == "guard", **extra)


def settings_of(args: argparse.Namespace) -> DemoSettings:
    """The parsed flags as settings; ValidationError names the field (see :func:`flag_error`)."""
    return DemoSettings(**values(args, DemoSettings))


@dataclasses.dataclass
class HeldBack:
    """Cubes taken out of their goals to clear the way for a refused move (the guard sets placed
    cubes aside when a refusal names one, or one under them), and the refusals that made it: until
    another placement is made, every move of a held cube is avoided — else the guard would put it
    straight back, into its goal or another of its type, where it was in the way — and the refusals
    stand, so that the next decision goes on clearing the way. Cubes are found again by where they
    are (a camera's ids are its own from one picture to the next)."""

    spots: list[tuple[float, float, float]] = dataclasses.field(default_factory=list)
    """Where each held cube was set aside."""
    refusals: list[tuple[AvoidMove, tuple[float, ...], tuple[float, ...] | None]] = dataclasses.field(
        default_factory=list
    )
    """Each refusal that led to a hold, with where its object and its blocker were."""

    def hold(
        self, reply: DecideReply, shown: SceneGraph, cubes: SceneGraph, refused: list[AvoidMove], edge: float
    ) -> None:
        """After a set-aside: hold the cube back if it came out of a goal, with the step's refusals
        (``refused``, of the ``cubes`` as they were)."""
        assert reply.object is not None and reply.target is not None
        here = np.asarray(reply.object.position)
        if not any(np.linalg.norm(np.asarray(goal.position) - here) < edge / 2 for goal in shown.entities):
            return
        self.spots.append(reply.target.position)
        where = {e.id: e.position for e in cubes.entities}
        known = {(m.goal, m.stage, m.target, position) for m, position, _ in self.refusals}
        for move in refused:  # those of earlier holds come back through ``avoid``: kept once
            if move.blocker is not None and move.object in where:
                position = where[move.object]
                if (move.goal, move.stage, move.target, position) not in known:
                    self.refusals.append((move, position, where.get(move.blocker)))

    def avoid(self, cubes: SceneGraph, edge: float) -> list[AvoidMove]:
        def at(spot: tuple[float, ...] | None) -> str | None:
            near = [
                e.id
                for e in cubes.entities
                if e.kind == "object"
                and spot is not None
                and np.linalg.norm(np.subtract(e.position, spot)) < edge / 2
            ]
            return near[0] if near else None

        out = []
        for spot in self.spots:
            if (cube := at(spot)) is not None:
                reason = "held back: it was taken out of a goal to clear the way for another move"
                out.append(AvoidMove(object=cube, stage="pick", reason=reason))
        for move, position, blocker in self.refusals:  # while its cube and its blocker stay put
            cube, in_way = at(position), at(blocker)
            if cube is not None and (blocker is None or in_way is not None):
                out.append(move.model_copy(update={"object": cube, "blocker": in_way}))
        return out

    def release(self) -> None:
        self.spots.clear()
        self.refusals.clear()


def _report(sight) -> None:  # type: ignore[no-untyped-def]
    """Say what looking again did, and what is still in doubt."""
    for line in sight.result.looks:
        print(f"  looked again: {line}")
    for doubt in sight.result.doubts:
        print(f"  still in doubt: {doubt}")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run(args: argparse.Namespace) -> int:
    try:
        options = settings_of(args)
    except ValidationError as exc:
        print(f"error: {flag_error(exc, {field: flag for flag, field in _FLAGS.items()})}", file=sys.stderr)
        return 2
    import numpy as np

    from pickgraph.clients.client import PickgraphClient, PickgraphError
    from pickgraph.looking import CellCameras, infer_placed
    from pickgraph.plugins import registry
    from pickgraph.plugins.perception.hsv import HsvDepthPerception
    from pickgraph.policy.generator import TaskSpec, sample_task, sample_unfiltered_task
    from pickgraph.policy.planner import Planner
    from pickgraph.policy.table import table_of
    from pickgraph.policy.threads import configure_threads
    from pickgraph.proto.cell import CellDescription, CellError, load_cell
    from pickgraph.proto.frames import RgbdFrame
    from pickgraph.proto.messages import AvoidMove, Pose
    from pickgraph.proto.motion import MotionRequest
    from pickgraph.service.convert import graph_of
    from pickgraph.service.server import PlannerService
    from pickgraph.service.settings import ServiceSettings

    try:
        description = load_cell(options.cell_file) if options.cell_file else CellDescription.default()
    except CellError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    configure_threads(1)
    planner = Planner.load(options.model, table=table_of(description))
    context = {"cell": description, "n_types": planner.n_types}  # for plugin factories that take them
    if options.types > planner.n_types:
        print(
            f"error: the model knows {planner.n_types} types, the task asks for {options.types}",
            file=sys.stderr,
        )
        return 2
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    spec = TaskSpec(
        type_slots=planner.n_types,
        types=(options.types,) * 2,
        objects=(options.objects,) * 2,
        region="anywhere",
        edge=description.cube_edge_m,
        table_z=description.table_z_m,
        max_stack=description.max_stack_cubes,  # no stack taller than the arm reaches
    )
    draw = sample_task if options.filtered else sample_unfiltered_task
    try:
        task = draw(spec, np.random.default_rng(options.seed))
    except ValueError as exc:  # e.g. more cubes than the cell's stacks can hold
        print(f"error: {exc} (the cell's max_stack_m is {description.max_stack_m} m)", file=sys.stderr)
        return 2
    graph = graph_of(task)
    try:
        cell = registry.load(
            "sim", options.cell, context, **({"fault_seed": options.seed} if options.fault else {})
        )
        motion = registry.load("motion", options.motion, context)
    except registry.PluginError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    settings = ServiceSettings(listen=(endpoint,), instance="demo")
    perception = registry.load("perception", "hsv", context) if options.rgbd else None
    eyes = (
        CellCameras(description, HsvDepthPerception(cell=description, n_types=planner.n_types))
        if options.rgbd
        else None
    )
    print(
        f"service on {endpoint} with model {planner.model_id}; "
        f"cell {options.cell!r}, motion {options.motion!r}"
    )
    decide_ms, plan_ms, robot_s = [], [], 0.0
    with (
        PlannerService(planner, settings, perception, "hsv" if options.rgbd else None, description) as _,
        PickgraphClient(connect=[endpoint], timeout=10.0) as client,
    ):
        cell.reset(graph)
        goal = cell.goal_configuration()  # the one-shot picture of the goal configuration
        # With cameras, the client memorises the goal configuration as the service reads it, once.
        shown = goal
        if eyes:
            sight = eyes.see(goal)
            _report(sight)
            shown = sight.result.scene.graph() if sight.looked_again else client.perceive(sight.frame).scene
        expected = Counter(e.type for e in shown.entities)  # each goal needs one cube of its type
        print(
            f"task: {options.objects} cubes of {options.types} types, {len(goal.entities)} goals shown once"
        )
        set_asides, outlook = 0, None
        placed: list[tuple[int, tuple[float, float, float]]] = []  # where cubes were put, by type
        held_back = HeldBack()
        # A plan sets each cube aside at most once; clearing the way for refused motions takes more.
        for step in range(1, 3 * options.objects + 2):
            if options.fault and step == options.fault_step:
                moved = cell.knock() if options.fault == "knock" else cell.drop_next()  # type: ignore[attr-defined]
                print(f"  fault: {options.fault}" + (f" ({', '.join(moved)} moved)" if moved else ""))
            current: SceneGraph | RgbdFrame = cell.observe()
            around = current  # the cubes the motion keeps clear of: as the cameras see them, with --rgbd
            if eyes:  # the client knows the cubes only from the pictures
                sight = eyes.see(current, expected)
                _report(sight)
                around = sight.result.scene.graph()
                implied = infer_placed(around, expected, placed, description.cube_edge_m)
                for cube in implied:
                    print(f"  inferred: a type-{cube.type} cube at {cube.position} (put there, unseen)")
                around = around.model_copy(update={"entities": [*around.entities, *implied]})
                current = around if sight.looked_again or implied else sight.frame
            avoid = held_back.avoid(around, description.cube_edge_m)  # and the moves refused at this step
            refusals = 0
            while True:
                t0 = time.perf_counter()
                try:
                    reply = client.decide(
                        goal=shown, current=current, guard=options.guard, scores=False, avoid=avoid,
                        build_order="low_first",  # the hand cannot reach down between taller stacks
                    )  # fmt: skip
                except PickgraphError as error:  # e.g. a camera that cannot see a cube behind a stack
                    hint = " (after looking again: see the doubts above)" if eyes else ""
                    print(f"  service refused the step: {error.code}: {error.message}{hint}")
                    return 1
                decide_ms.append((time.perf_counter() - t0) * 1e3)
                if outlook is None and reply.outlook is not None:
                    outlook = reply.outlook
                    needed = "none" if outlook.direct else f"{outlook.set_asides}"
                    exact = "" if outlook.exact else f" (bounded search: at least {outlook.lower_bound})"
                    print(f"  outlook: completable {outlook.completable}, set-asides needed: {needed}{exact}")
                if reply.status != "ok":
                    break
                assert reply.object is not None and reply.target is not None
                where = reply.goal.id if reply.goal is not None else "the table (set aside)"
                picked = Pose(position=reply.object.position, orientation=reply.object.orientation)
                put = Pose(position=reply.target.position, orientation=reply.target.orientation)
                request = MotionRequest.among(picked, put, cell.joint_positions, around)
                t0 = time.perf_counter()
                try:
                    trajectory = motion.plan(request)
                    break
                except Exception as exc:  # a refusal carries a code: ask the service for another move
                    code = getattr(exc, "code", type(exc).__name__)
                    print(f"  motion refused {reply.object.id} -> {where}: {code}: {exc}")
                    refusals += 1
                    if refusals > MAX_REFUSALS_PER_STEP:
                        return 1
                    # A refused set-aside rules out its spot; a refused placement, the move.
                    goal_id = reply.goal.id if reply.goal is not None else None
                    spot = reply.target.position if goal_id is None else None
                    why = f"{code}: {exc}"[:500]
                    blocker = getattr(exc, "entity", None)  # the cube in the way, if the refusal names one
                    stage = "pick" if getattr(exc, "stage", None) == "pick" else "place"
                    refused = AvoidMove(
                        object=reply.object.id, goal=goal_id, target=spot, blocker=blocker, stage=stage,
                        reason=why,
                    )  # fmt: skip
                    avoid.append(refused)
            if reply.status != "ok":
                print(f"  service: {reply.status}{': ' + reply.correction if reply.correction else ''}")
                break
            plan_ms.append((time.perf_counter() - t0) * 1e3)
            done = cell.execute(trajectory)
            if reply.action == "place":
                placed.append((reply.object.type, reply.target.position))
                held_back.release()
            else:
                held_back.hold(reply, shown, around, avoid, description.cube_edge_m)
            robot_s += done.duration_s
            set_asides += reply.action == "set_aside"
            note = f"  [{'why' if reply.action == 'set_aside' else 'corrected'}: {reply.correction}]"
            print(
                f"  {step:2d}. {reply.object.id} (type {reply.object.type}) -> {where}: "
                f"decide {decide_ms[-1]:.1f} ms, plan {plan_ms[-1]:.0f} ms, robot {done.duration_s:.1f} s"
                f"{'  ' + done.message if done.message else ''}{note if reply.corrected else ''}"
            )
        final = cell.observe()
    cell.close()
    cubes = [(np.array(e.position), e.type) for e in final.entities]
    filled = sum(
        any(
            t == g.type and np.linalg.norm(p - np.array(g.position)) < description.cube_edge_m / 2
            for p, t in cubes
        )
        for g in goal.entities
    )
    planned = f" of {outlook.set_asides} planned" if outlook is not None else ""
    print(
        f"goal configuration reached: {filled}/{len(goal.entities)} goals filled by a cube of their type; "
        f"{set_asides} set-aside{'' if set_asides == 1 else 's'} executed{planned}; "
        f"decide p50 {np.median(decide_ms):.1f} ms (client round trip), motion planning p50 "
        f"{np.median(plan_ms) if plan_ms else float('nan'):.0f} ms, robot time {robot_s:.1f} s"
    )
    return 0 if filled == len(goal.entities) else 1
