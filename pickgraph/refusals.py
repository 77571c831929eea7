"""The closed loop's bookkeeping of refused motions: which moves to avoid, from step to step.

A motion plugin refuses a move when a cube is in the way (``MotionRefusal`` with ``entity``, the
cube in the way). The refusal would come again while both cubes stay put, so it is kept
(``StandingRefusals``) and sent with every request; placements that would wall the refused site in are
deferred. When the guard sets a placed cube aside to clear the way, the cube is held back
(``HeldBack``) until the refused cube has moved, or the guard would build straight back what was in
the way. Cubes are found again by where they are: a camera's ids are its own from one picture to
the next.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from pickgraph.proto.messages import GOAL_ID_PREFIX, AvoidMove, DecideReply, SceneGraph

Position = tuple[float, ...]


def cube_at(cubes: SceneGraph, spot: Sequence[float] | None, edge: float) -> str | None:
    """The id of the object at ``spot`` (within half an edge), if one is there."""
    if spot is None:
        return None
    for e in cubes.entities:
        if e.kind == "object" and np.linalg.norm(np.subtract(e.position, spot)) < edge / 2:
            return e.id
    return None


@dataclass(frozen=True)
class HeldCube:
    """A cube taken out of a goal to clear the way for refused moves."""

    spot: Position
    """Where it was set aside."""
    goal: str
    """The goal it came out of (as the service names goals: ``goal/<id>``)."""
    goal_type: int
    waiting: tuple[Position, ...]
    """Where the cubes whose moves were refused stood; the hold ends once one of them has moved."""


@dataclass
class HeldBack:
    """The cubes held back: every move of a held cube is avoided, and so is refilling the goal it
    came out of, until one of the cubes it cleared the way for has moved."""

    held: list[HeldCube] = field(default_factory=list)

    def hold(
        self, reply: DecideReply, goals: SceneGraph, refused: list[AvoidMove], cubes: SceneGraph, edge: float
    ) -> None:
        """After a set-aside: hold the cube back if it came out of a goal, for the ``refused`` moves
        (of the ``cubes`` as they were) that named something in the way."""
        assert reply.object is not None and reply.target is not None
        here = np.asarray(reply.object.position)
        where = {e.id: e.position for e in cubes.entities}
        # Its own refused moves (a set-aside spot it could not be put on) are not what it clears the
        # way for: as it moves they would end the hold at once.
        waiting = tuple(
            where[m.object]
            for m in refused
            if m.blocker is not None and m.object in where and m.object != reply.object.id
        )
        for goal in goals.entities:
            if np.linalg.norm(np.asarray(goal.position) - here) < edge / 2 and waiting:
                self.held.append(
                    HeldCube(reply.target.position, GOAL_ID_PREFIX + goal.id, goal.type, waiting)
                )

    def avoid(self, cubes: SceneGraph, edge: float) -> list[AvoidMove]:
        """What the holds rule out now; a hold ends once one of its refused cubes has moved."""
        self.held = [h for h in self.held if all(cube_at(cubes, p, edge) for p in h.waiting)]
        out = []
        for hold in self.held:
            if (cube := cube_at(cubes, hold.spot, edge)) is not None:
                why = "held back: it was taken out of a goal to clear the way for another move"
                out.append(AvoidMove(object=cube, stage="pick", reason=why))
            why = f"held open: {hold.goal} was emptied to clear the way for another move"
            same_type = [c for c in cubes.entities if c.kind == "object" and c.type == hold.goal_type]
            out += [AvoidMove(object=c.id, goal=hold.goal, reason=why) for c in same_type]
        return out

    def waiting(self, cubes: SceneGraph, edge: float) -> list[str]:
        """The cubes the holds cleared the way for."""
        ids = (cube_at(cubes, p, edge) for hold in self.held for p in hold.waiting)
        return sorted({cube for cube in ids if cube is not None})

    def release(self) -> None:
        self.held.clear()


@dataclass(frozen=True)
class StandingRefusal:
    """A refused move with where its cube and the cube in its way stood."""

    move: AvoidMove
    position: Position
    blocker_position: Position | None


@dataclass
class StandingRefusals:
    """Motions the cell refused because a cube was in the way, kept from step to step while that
    cube and the refused one stay put (the refusal would come again), and the goals each would wall
    in: a refused placement into a goal (or a refused pick) defers placements into the unfilled goals
    above that site's level within the hand's ``footprint`` — built first, they would leave the hand
    no way in."""

    footprint: float
    refusals: list[StandingRefusal] = field(default_factory=list)

    def add(self, refused: list[AvoidMove], cubes: SceneGraph) -> None:
        where = {e.id: e.position for e in cubes.entities}
        known = {(r.move.goal, r.move.stage, r.move.target, r.position) for r in self.refusals}
        for move in refused:
            if move.blocker is None or move.object not in where:
                continue
            key = (move.goal, move.stage, move.target, where[move.object])
            if key not in known:
                known.add(key)
                self.refusals.append(StandingRefusal(move, where[move.object], where.get(move.blocker)))

    def moves(self, cubes: SceneGraph, edge: float) -> list[AvoidMove]:
        """The refusals that stand, with the cubes' ids of this picture; the rest are dropped."""
        out, kept = [], []
        for refusal in self.refusals:
            cube, in_way = (
                cube_at(cubes, refusal.position, edge),
                cube_at(cubes, refusal.blocker_position, edge),
            )
            if cube is not None and in_way is not None:
                kept.append(refusal)
                out.append(refusal.move.model_copy(update={"object": cube, "blocker": in_way}))
        self.refusals = kept
        return out

    def deferred(self, cubes: SceneGraph, goals: SceneGraph, edge: float) -> list[AvoidMove]:
        """Placements into the unfilled ``goals`` that would wall in a standing refused goal."""
        by_id = {GOAL_ID_PREFIX + g.id: g for g in goals.entities}
        walled: list[tuple[str, Position]] = []  # (what was refused, the site)
        for refusal in self.refusals:
            move = refusal.move
            if move.stage == "pick":  # the refused cube's site, while it is there
                walled.append((f"the pick of {move.object}", refusal.position))
            elif move.goal in by_id and cube_at(cubes, by_id[move.goal].position, edge) is None:
                walled.append((f"goal {by_id[move.goal].id}", by_id[move.goal].position))
        out = []
        for goal in goals.entities:
            if cube_at(cubes, goal.position, edge) is not None:
                continue
            for what, site in walled:
                near = np.linalg.norm(np.subtract(goal.position[:2], site[:2])) < self.footprint
                if near and goal.position[2] > site[2] + edge / 2:
                    why = f"deferred: built first, it would wall in {what} (refused)"
                    out += [
                        AvoidMove(object=c.id, goal=GOAL_ID_PREFIX + goal.id, reason=why)
                        for c in cubes.entities
                        if c.kind == "object" and c.type == goal.type
                    ]
                    break
        return out


def picks_refused(avoid: list[AvoidMove], cubes: SceneGraph) -> dict[str, AvoidMove]:
    """The cubes whose every pick the motion plugin refused (the ``avoid`` moves at the pick stage,
    the loop's own holds aside): cube id -> the first such refusal."""
    present = {e.id for e in cubes.entities}
    out: dict[str, AvoidMove] = {}
    for move in avoid:
        if move.stage == "pick" and move.object in present and not move.reason.startswith("held "):
            out.setdefault(move.object, move)
    return out
