"""Between the wire messages (pickgraph.proto) and the policy's task model (pickgraph.policy)."""

from __future__ import annotations

from pickgraph.policy.planner import Decision
from pickgraph.policy.scene import Entity, Kind, Scene
from pickgraph.proto.messages import ChosenEntity, DecideReply, EntityMsg, SceneGraph

GOAL_ID_PREFIX = "goal/"
"""Ids of goals taken from a goal configuration, so that they never collide with the objects' ids."""


def _entity(msg: EntityMsg, kind: Kind | None = None, prefix: str = "") -> Entity:
    return Entity(
        id=prefix + msg.id,
        kind=kind or msg.kind,
        type=msg.type,
        position=msg.position,
        orientation=msg.orientation,
    )


def scene_of(graph: SceneGraph) -> Scene:
    """A scene graph holding both objects and goals."""
    return Scene.of([_entity(e) for e in graph.entities])


def scene_of_goal(goal: SceneGraph, current: SceneGraph) -> Scene:
    """The goal configuration's cubes become goals, the current cubes objects (whatever their kind)."""
    return Scene(
        objects=tuple(_entity(e, "object") for e in current.entities),
        goals=tuple(_entity(e, "goal", GOAL_ID_PREFIX) for e in goal.entities),
    )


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
        object_scores=decision.object_scores if scores else {},
        goal_scores=decision.goal_scores if scores else {},
        corrected=decision.corrected,
        correction=decision.correction,
        model_id=model_id,
        instance=instance,
        **fields,  # type: ignore[arg-type]
    )
