"""Between the wire messages (pickgraph.proto) and the policy's task model (pickgraph.policy)."""

from __future__ import annotations

from collections.abc import Mapping
from itertools import chain

import numpy as np

from pickgraph.policy.guard import Avoid
from pickgraph.policy.planner import Decision, Scores
from pickgraph.policy.scene import Entity, Scene
from pickgraph.proto.messages import (
    GOAL_ID_PREFIX,
    ChosenEntity,
    DecideOptions,
    DecideReply,
    DecideRequest,
    EntityMsg,
    Outlook,
    SceneGraph,
    TargetPose,
)
from pickgraph.proto.world import CUBE_EDGE_M


def _scene(objects: list[EntityMsg], goals: list[EntityMsg], edge: float, goal_prefix: str = "") -> Scene:
    nodes = objects + goals
    n = len(nodes)
    # Flat iterators into np.fromiter: 4.5 us for 36 poses where np.array of the tuples takes 7.
    return Scene.from_arrays(
        ids=[e.id for e in objects] + [goal_prefix + e.id for e in goals],
        n_objects=len(objects),
        types=np.fromiter([e.type for e in nodes], np.int64, n),
        positions=np.fromiter(chain.from_iterable([e.position for e in nodes]), float, 3 * n).reshape(n, 3),
        orientations=np.fromiter(chain.from_iterable([e.orientation for e in nodes]), float, 4 * n).reshape(
            n, 4
        ),
        edge=edge,
    )


def scene_of(graph: SceneGraph, edge: float = CUBE_EDGE_M) -> Scene:
    """A scene graph holding both objects and goals; ``edge`` (the cell's) unless the graph has one."""
    entities = graph.entities
    objects = [e for e in entities if e.kind == "object"]
    return _scene(objects, [e for e in entities if e.kind == "goal"], graph.cube_edge_m or edge)


def graph_of(scene: Scene) -> SceneGraph:
    """The wire form of a scene: its objects and goals as one scene graph."""
    return SceneGraph(
        entities=[
            EntityMsg(id=e.id, kind=e.kind, type=e.type, position=e.position, orientation=e.orientation)
            for e in scene.entities
        ],
        cube_edge_m=None if scene.edge == CUBE_EDGE_M else scene.edge,
    )


def scene_of_goal(goal: SceneGraph, current: SceneGraph, edge: float = CUBE_EDGE_M) -> Scene:
    """The goal configuration's cubes become goals, the current cubes objects (whatever their kind)."""
    edge = current.cube_edge_m or goal.cube_edge_m or edge
    return _scene(list(current.entities), list(goal.entities), edge, GOAL_ID_PREFIX)


def inferred_ids(request: DecideRequest) -> frozenset[str]:
    """The ids (as the scene names them) of the cubes a request flags inferred, not seen."""
    sources = [(request.scene, ""), (request.goal, GOAL_ID_PREFIX), (request.current, "")]
    return frozenset(
        prefix + e.id
        for source, prefix in sources
        if isinstance(source, SceneGraph)
        for e in source.entities
        if e.inferred
    )


def _chosen(entity: Entity | None, inferred: frozenset[str]) -> ChosenEntity | None:
    if entity is None:
        return None
    return ChosenEntity(
        id=entity.id,
        type=entity.type,
        position=entity.position,
        orientation=entity.orientation,
        inferred=entity.id in inferred,
    )


def avoid_of(options: DecideOptions) -> Avoid | None:
    """What a request asks the guard to avoid, as the planner takes it (with its build order): a
    set-aside refused at a given spot only rules out that spot; a refusal at the pick, every move
    of the object."""
    if not options.avoid and not options.clear_for and options.build_order == "policy":
        return None
    placing = [a for a in options.avoid if a.stage == "place"]
    spots = [a.target for a in placing if a.goal is None and a.target is not None]
    moves = {
        (a.object, a.goal): a.reason or "refused by the cell"
        for a in placing
        if a.goal is not None or a.target is None
    }
    unpickable = {a.object: a.reason or "refused by the cell" for a in options.avoid if a.stage == "pick"}
    blockers = [a.blocker for a in options.avoid if a.blocker is not None]
    return Avoid(
        moves, spots, blockers, unpickable, options.clear_for, low_first=options.build_order == "low_first"
    )


def _outlook(decision: Decision) -> Outlook | None:
    o = decision.outlook
    if o is None:
        return None
    return Outlook(
        completable=o.completable,
        direct=o.direct,
        set_asides=o.set_asides,
        lower_bound=o.lower_bound,
        exact=o.exact,
    )


def _plain(scores: Mapping[str, float]) -> dict[str, float]:
    """The scores as a dict for the reply (which copies it as it validates)."""
    return scores.as_dict() if isinstance(scores, Scores) else dict(scores)


def reply_of(
    decision: Decision,
    *,
    model_id: str,
    instance: str,
    scores: bool,
    set_aside: bool = True,
    inferred: frozenset[str] = frozenset(),
    **fields: object,
) -> DecideReply:
    """The wire reply of a decision; a client that does not take set-asides (``set_aside`` false)
    gets ``deadlock`` where the guard would set a cube aside."""
    if decision.action == "set_aside" and not set_aside:
        return DecideReply(
            status="deadlock",
            outlook=_outlook(decision),
            model_id=model_id,
            instance=instance,
            **fields,  # type: ignore[arg-type]
        )
    target = None
    if decision.target is not None:
        target = TargetPose(position=decision.target[0], orientation=decision.target[1])
    return DecideReply(
        status=decision.status,
        action=decision.action if decision.status == "ok" else None,
        object=_chosen(decision.object, inferred),
        goal=_chosen(decision.goal, inferred),
        target=target,
        outlook=_outlook(decision),
        object_scores=_plain(decision.object_scores) if scores else {},
        goal_scores=_plain(decision.goal_scores) if scores else {},
        corrected=decision.corrected,
        correction=decision.correction,
        model_id=model_id,
        instance=instance,
        **fields,  # type: ignore[arg-type]
    )
