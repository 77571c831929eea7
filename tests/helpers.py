"""Hand-built scenes for the tests: stacks given bottom up as lists of types."""

from __future__ import annotations

from importlib.metadata import EntryPoint, entry_points
from pathlib import Path

import pytest

from pickgraph.plugins import registry
from pickgraph.policy.scene import Entity, Scene
from pickgraph.proto.messages import EntityMsg, SceneGraph
from pickgraph.proto.motion import MotionRequest
from pickgraph.proto.world import CUBE_EDGE_M, TABLE_Z_M

Z0 = TABLE_Z_M + CUBE_EDGE_M / 2
"""Centre height of a cube lying on the table."""


def column(kind: str, types: list[int], x: float, y: float, first: int = 0) -> list[Entity]:
    return [
        Entity(f"{kind[0]}{first + level}", kind, t, (x, y, TABLE_Z_M + CUBE_EDGE_M * (level + 0.5)))  # type: ignore[arg-type]
        for level, t in enumerate(types)
    ]


def stacks(object_stacks: list[list[int]], goal_stacks: list[list[int]]) -> Scene:
    """Object stacks at y = -0.1, goal stacks at y = +0.1, 0.06 m apart along x."""
    objects: list[Entity] = []
    for k, types in enumerate(object_stacks):
        objects += column("object", types, 0.35 + 0.06 * k, -0.1, len(objects))
    goals: list[Entity] = []
    for k, types in enumerate(goal_stacks):
        goals += column("goal", types, 0.35 + 0.06 * k, 0.1, len(goals))
    return Scene(tuple(objects), tuple(goals))


class ScriptedPolicy:
    """A planner stand-in whose moves are chosen by ``choose(state, scene) -> (object, goal)``."""

    def __init__(self, choose):  # type: ignore[no-untyped-def]
        self.choose = choose

    def decide_batch(self, scenes, guard=None):  # type: ignore[no-untyped-def]
        from pickgraph.policy.planner import Decision
        from pickgraph.policy.rules import TaskState

        out = []
        for scene in scenes:
            state = TaskState.of(scene)
            if state.done or state.deadlocked:
                out.append(Decision("done" if state.done else "deadlock", None, None, {}, {}))
                continue
            obj, goal = self.choose(state, scene)
            out.append(Decision("ok", scene.objects[obj], scene.goals[goal], {}, {}))
        return out


def cell_with(name: str, entities: list[EntityMsg]):  # type: ignore[no-untyped-def]
    """The ``pickgraph.sim`` plugin ``name``, reset to a task of ``entities``."""
    cell = registry.load("sim", name)
    cell.reset(SceneGraph(entities=entities))
    return cell


def pick_and_place(cell, pick, place) -> MotionRequest:  # type: ignore[no-untyped-def]
    """A motion request from the cell's current arm and cubes: the cube at ``pick`` to ``place``."""
    return MotionRequest(
        pick={"position": pick},
        place={"position": place},
        joint_positions=cell.joint_positions,
        gripper_width=0.08,
        obstacles=[e.position for e in cell.observe().entities],
    )


TEMPLATE_PLUGINS = {
    "pickgraph.motion": {"gantry": "pickgraph_example_plugins.gantry:GantryPickAndPlace"},
    "pickgraph.sim": {"gantry": "pickgraph_example_plugins.gantry_cell:GantryCell"},
    "pickgraph.perception": {"blobs": "pickgraph_example_plugins.blobs:BlobPerception"},
}
"""The template distribution's entry points (examples/plugins/pyproject.toml)."""


def install_template(monkeypatch: pytest.MonkeyPatch) -> None:
    """The template distribution's plugins as if installed, beside the real ones."""
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "examples" / "plugins"))

    def with_template(group: str) -> list[EntryPoint]:
        ours = [EntryPoint(name, value, group) for name, value in TEMPLATE_PLUGINS.get(group, {}).items()]
        return [*entry_points(group=group), *ours]

    monkeypatch.setattr(registry, "entry_points", with_template)
