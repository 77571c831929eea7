"""How long a parallel gripper takes to grasp a cube and to let it go (numpy-free, for the planner
and the cells alike).

A grasp takes the fingers' travel from the opening to the cube's faces at the gripper's speed, and
then ``settle`` for the grip force to build before the arm may lift. A release needs the fingers
only ``release_gap`` off the cube's faces (each) before the arm lifts away: they go on opening as
it rises, so the wait is that travel and ``settle`` (the squeeze relaxing), not the full opening.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class GripperMotion:
    """A parallel gripper's fingers: ``width_speed`` (m/s) at which the gap between them changes,
    ``settle`` (s) after they touch (or leave) the cube before the arm moves, ``release_gap`` (m)
    each finger is off the cube's faces before the arm lifts away from a released cube."""

    width_speed: float
    settle: float
    release_gap: float

    def travel_time(self, from_width: float, to_width: float) -> float:
        """Seconds for the gap between the fingers to go from ``from_width`` to ``to_width`` (m)."""
        return abs(to_width - from_width) / self.width_speed

    def grasp_time(self, open_width: float, cube: float) -> float:
        """From a grasp command (fingers ``open_width`` apart) until the arm may lift the cube."""
        return self.travel_time(open_width, cube) + self.settle

    def release_time(self) -> float:
        """From an open command until the arm may lift away from the released cube."""
        return self.travel_time(0.0, 2 * self.release_gap) + self.settle


FRANKA_HAND = GripperMotion(width_speed=0.1, settle=0.05, release_gap=0.002)
"""The Franka Hand: its fingers' gap changes at up to 0.1 m/s (the fastest speed libfranka's
``Gripper::move`` and ``grasp`` take, frankx's ``Gripper::max_speed``). ``settle`` is this
project's assumption (no datasheet figure): 50 ms for the grip force to build; the sapien cell,
whose fingers move at that speed, lifted and released every cube of the demo's tasks with it
(docs/results.md, "#24 motion"). ``release_gap``: 2 mm a side, more than the 1.5 mm the planner
keeps between the fingers and a cube they stand beside (``support_clearance``)."""
