"""Between the wire messages (pickgraph.proto) and the policy's task model (pickgraph.policy)."""

from __future__ import annotations

import numpy as np

from pickgraph.policy.planner import Decision
from pickgraph.policy.scene import Entity, Scene
from pickgraph.proto.messages import ChosenEntity, DecideReply, EntityMsg, SceneGraph

GOAL_ID_PREFIX = "goal/"
"""Ids of goals taken from a goal configuration, so that they never collide with the objects' ids."""


def _scene(objects: list[EntityMsg], goals: list[EntityMsg], goal_prefix: str = "") -> Scene:
    nodes = objects + goals
    return Scene.from_arrays(
        ids=[e.id for e in objects] + [goal_prefix + e.id for e in goals],
        n_objects=len(objects),
        types=np.array([e.type for e in nodes], dtype=np.int64),
        positions=np.array([e.position for e in nodes], dtype=float),
        orientations=np.array([e.orientation for e in nodes], dtype=float),
    )


def scene_of(graph: SceneGraph) -> Scene:
    """A scene graph holding both objects and goals."""
    entities = graph.entities
    return _scene([e for e in entities if e.kind == "object"], [e for e in entities if e.kind == "goal"])


def graph_of(scene: Scene) -> SceneGraph:
    """The wire form of a scene: its objects and goals as one scene graph."""
    return SceneGraph(
        entities=[
            EntityMsg(id=e.id, kind=e.kind, type=e.type, position=e.position, orientation=e.orientation)
            for e in scene.entities
        ]
    )


def scene_of_goal(goal: SceneGraph, current: SceneGraph) -> Scene:
    """The goal configuration's cubes become goals, the current cubes objects (whatever their kind)."""
    return _scene(list(current.entities), list(goal.entities), GOAL_ID_PREFIX)


def _chosen(entity: Entity | None) -> ChosenEntity | None:
    if entity is None:
        return None
    return ChosenEntity(
        id=entity.id, type=entity.type, position=entity.position, orientation=entity.orientation
    )


def reply_of(
    decision: Decision, *, model_id: str, instance: str, scores: bool, **fields: object
) -> DecideReply:
    return DecideReply(
        status=decision.status,
        object=_chosen(decision.object),
        goal=_chosen(decision.goal),
        object_scores=dict(decision.object_scores) if scores else {},
        goal_scores=dict(decision.goal_scores) if scores else {},
        corrected=decision.corrected,
        correction=decision.correction,
        model_id=model_id,
        instance=instance,
        **fields,  # type: ignore[arg-type]
    )
