"""The set-aside search: can a task state be finished, and with how few set-asides.

``Feasibility`` answers these questions for one layout (``policy.rules``) by a memoised
depth-first search over abstract states; ``Outlook`` is its summary of one state.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pickgraph.policy.rules import Layout, TaskState, bits


class SearchBudgetExceeded(RuntimeError):
    """The search visited more states than it was allowed to."""


@dataclass(frozen=True)
class Outlook:
    """What it takes to finish a task from one state.

    ``completable``: valid placements and set-asides can fill every goal (not so when an object
    sits in a goal of another type). ``set_asides``: the fewest set-asides of any plan when
    ``exact``; when the search ran out of its budget, the set-asides of a plan found greedily, with
    ``lower_bound`` proved (no plan needs fewer). ``visited``: states the search looked at.
    """

    completable: bool
    set_asides: int
    lower_bound: int
    exact: bool
    visited: int

    @property
    def direct(self) -> bool:
        """Placements alone finish the task."""
        return self.completable and self.set_asides == 0


_NEVER = 1 << 30


@dataclass
class Feasibility:
    """Memoised depth-first search: can a state be completed, with at most k set-asides?

    A *placement* puts a pickable object into an open goal of its type (``TaskState.moves``); a
    *set-aside* takes a pickable object off its stack onto a free spot of the table, where it blocks
    nothing and stays pickable. Abstract states are four bitmasks over one layout: objects still to
    be moved, goals occupied, objects set aside, and *fresh* objects (those the last placement made
    pickable, plus those set-asides since made pickable).

    Two facts keep the search small. A set-aside done later could as well have been done in the step
    its object became pickable (nothing ever lands on an object stack, and a set-aside only frees
    sooner what is under it), so a plan sets an object aside only while it is fresh. And setting
    aside an object that rests on nothing still to be moved frees nothing, so it is never tried.

    One instance serves one layout (one task); its memo is shared by every question asked of it, so
    a guard asking about each candidate move pays for each state once. Placements are applied
    incrementally: a move can only free the objects under the one it takes and open the goals above
    the one it fills, so each step looks at those and no others. ``budget`` bounds the states
    visited over the instance's life (``SearchBudgetExceeded``).
    """

    layout: Layout
    budget: int | None = None
    visited: int = 0
    _direct: dict[tuple[int, int, int], bool] = field(default_factory=dict)
    _bounded: dict[tuple[int, int, int, int], tuple[int, int]] = field(default_factory=dict)
    """(fewest set-asides proved enough, most proved too few) per state with its fresh objects."""

    def __post_init__(self) -> None:
        layout = self.layout
        by_type: dict[int, list[int]] = {}
        for o, t in enumerate(layout.object_types):
            by_type.setdefault(t, [0, 0])[0] |= 1 << o
        for g, t in enumerate(layout.goal_types):
            by_type.setdefault(t, [0, 0])[1] |= 1 << g
        self._by_type = [(objects, goals) for objects, goals in by_type.values()]
        self._all_goals = (1 << len(layout.goal_types)) - 1
        self._resting = sum(1 << o for o, under in enumerate(layout.object_supports) if under)

    # Questions ----------------------------------------------------------------------------------

    def completable(self, state: TaskState) -> bool:
        """Placements alone can finish the task."""
        return self.finishable(state, 0)

    def good_moves(self, state: TaskState) -> list[tuple[int, int]]:
        """The valid placements after which placements alone can still finish the task."""
        return self.good_placements(state, 0)

    def finishable(self, state: TaskState, set_asides: int, aside: int = 0) -> bool:
        """Placements and at most ``set_asides`` set-asides can finish the task; ``aside`` is a
        bitmask of objects already set aside (as a hypothesis on this layout)."""
        remaining, occupied = state.remaining, state.occupied
        pickable = self._pickable(remaining, aside)
        return self._search(remaining, occupied, aside, pickable, self._open(state), pickable, set_asides)

    def good_placements(self, state: TaskState, set_asides: int) -> list[tuple[int, int]]:
        """The valid placements after which at most ``set_asides`` set-asides still finish the task."""
        return [(o, g) for o, g in state.moves() if self.finishable(state.apply(o, g), set_asides)]

    def good_set_asides(self, state: TaskState, set_asides: int) -> list[int]:
        """The objects whose set-aside leaves a task that ``set_asides - 1`` more can finish."""
        if set_asides < 1:
            return []
        return [
            o
            for o in self.set_aside_candidates(state)
            if self.finishable(state, set_asides - 1, aside=1 << o)
        ]

    def set_aside_candidates(self, state: TaskState) -> list[int]:
        """Pickable objects resting on an object still to be moved (setting aside others frees nothing)."""
        supports = self.layout.object_supports
        return [o for o in state.pickable() if supports[o] & state.remaining]

    def outlook(self, state: TaskState) -> Outlook:
        """The fewest set-asides that finish the task, by iterative deepening on their number."""
        if not self._enough_objects(state):
            return Outlook(False, 0, 0, True, self.visited)
        most = bin(self._resting & state.remaining).count("1")  # every one of them set aside: all free
        for k in range(most + 1):
            try:
                if self.finishable(state, k):
                    return Outlook(True, k, k, True, self.visited)
            except SearchBudgetExceeded:
                return Outlook(True, max(k, self.greedy_set_asides(state)), k, False, self.visited)
        raise AssertionError("with every resting object set aside, every object is free")

    def greedy_set_asides(self, state: TaskState) -> int:
        """The set-asides of a plan found without search: place while any placement is valid, else set
        aside the candidate that frees an object some open goal takes (or else the first)."""
        layout = self.layout
        ot, gt = layout.object_types, layout.goal_types
        remaining, occupied, aside = state.remaining, state.occupied, 0
        count = 0
        while occupied != self._all_goals:
            pickable = self._pickable(remaining, aside)
            open_goals = self._open_masks(occupied)
            placement = next(
                ((o, g) for o in bits(pickable) for g in bits(open_goals) if ot[o] == gt[g]), None
            )
            if placement is not None:
                remaining &= ~(1 << placement[0])
                aside &= ~(1 << placement[0])
                occupied |= 1 << placement[1]
                continue
            candidates = [o for o in bits(pickable & ~aside) if layout.object_supports[o] & remaining]
            wanted = {gt[g] for g in bits(open_goals)}
            useful = [
                o
                for o in candidates
                if any(ot[b] in wanted for b in bits(layout.object_supports[o] & remaining))
            ]
            aside |= 1 << (useful or candidates)[0]
            count += 1
        return count

    # The search ---------------------------------------------------------------------------------

    def _enough_objects(self, state: TaskState) -> bool:
        """No object sits in a goal of another type, and every type has objects left for its goals."""
        if self.layout.misplaced_objects:
            return False
        return all(
            bin(state.remaining & objects).count("1") >= bin(goals & ~state.occupied).count("1")
            for objects, goals in self._by_type
        )

    def _pickable(self, remaining: int, aside: int) -> int:
        blocking = remaining & ~aside
        blockers = self.layout.object_blockers
        return sum(1 << o for o in bits(remaining) if aside >> o & 1 or not blockers[o] & blocking)

    def _open_masks(self, occupied: int) -> int:
        return sum(
            1 << g
            for g, supports in enumerate(self.layout.goal_supports)
            if not occupied >> g & 1 and not supports & ~occupied
        )

    def _open(self, state: TaskState) -> int:
        return sum(1 << g for g in state.open_goals())

    def _search(
        self, remaining: int, occupied: int, aside: int, pickable: int, open_goals: int, fresh: int, k: int
    ) -> bool:
        direct_key = (remaining, occupied, aside)
        known = self._direct.get(direct_key)
        if known is not None and (known or not k):
            return known
        if k:
            key = (remaining, occupied, aside, fresh)
            enough, too_few = self._bounded.get(key, (_NEVER, -1))
            if enough <= k:
                return True
            if too_few >= k:
                return False
        self.visited += 1
        if self.budget is not None and self.visited > self.budget:
            raise SearchBudgetExceeded(f"the plan search exceeded {self.budget} states")
        if occupied == self._all_goals:
            result = not self.layout.misplaced_objects
            self._direct[direct_key] = result
            return result
        found = self._place(remaining, occupied, aside, pickable, open_goals, k) or (
            k > 0 and self._set_aside(remaining, occupied, aside, pickable, open_goals, fresh, k)
        )
        if not k:
            self._direct[direct_key] = found
        else:
            enough, too_few = self._bounded.get(key, (_NEVER, -1))
            self._bounded[key] = (min(enough, k), too_few) if found else (enough, max(too_few, k))
        return found

    def _place(
        self, remaining: int, occupied: int, aside: int, pickable: int, open_goals: int, k: int
    ) -> bool:
        # Bits are walked lowest first (``m & -m``) rather than as index lists: this loop is the
        # guard's cost per decision.
        layout = self.layout
        goal_supports, carries = layout.goal_supports, layout.goal_carries
        for objects_of_type, goals_of_type in self._by_type:
            candidates, targets = pickable & objects_of_type, open_goals & goals_of_type
            if not candidates or not targets:
                continue
            while candidates:
                taken = candidates & -candidates
                candidates ^= taken
                o = taken.bit_length() - 1
                left = remaining ^ taken
                # A set-aside object is off its stack: taking it frees nothing now.
                freed = 0 if aside & taken else self._freed_under(o, left, left & ~aside)
                now_pickable, still_aside = (pickable ^ taken) | freed, aside & ~taken
                goals = targets
                while goals:
                    put = goals & -goals
                    goals ^= put
                    g = put.bit_length() - 1
                    filled, opened = occupied | put, open_goals ^ put
                    over = carries[g]
                    while over:
                        above = over & -over
                        over ^= above
                        if not filled & above and not goal_supports[above.bit_length() - 1] & ~filled:
                            opened |= above
                    if self._search(left, filled, still_aside, now_pickable, opened, freed, k):
                        return True
        return False

    def _freed_under(self, o: int, remaining: int, blocking: int) -> int:
        """The objects under ``o`` still to be moved that nothing in ``blocking`` rests on any more."""
        blockers = self.layout.object_blockers
        freed, under = 0, self.layout.object_supports[o]
        while under:
            below = under & -under
            under ^= below
            if remaining & below and not blockers[below.bit_length() - 1] & blocking:
                freed |= below
        return freed

    def _set_aside(
        self, remaining: int, occupied: int, aside: int, pickable: int, open_goals: int, fresh: int, k: int
    ) -> bool:
        supports = self.layout.object_supports
        candidates = fresh & pickable & ~aside & self._resting
        while candidates:
            taken = candidates & -candidates
            candidates ^= taken
            o = taken.bit_length() - 1
            if not supports[o] & remaining:
                continue
            now_aside = aside | taken
            freed = self._freed_under(o, remaining, remaining & ~now_aside)
            if self._search(
                remaining, occupied, now_aside, pickable | freed, open_goals, (fresh ^ taken) | freed, k - 1
            ):
                return True
        return False
