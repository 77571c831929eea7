"""The Franka Panda's pick-and-place motion plugin: entry point ``panda`` of ``pickgraph.motion``
(``PandaPickAndPlace``, the primitive of ``pick_and_place`` for the Panda with its hand)."""

from __future__ import annotations

import inspect
import math
from typing import Any

from pickgraph.plugins.motion.arm import PANDA
from pickgraph.plugins.motion.keeping_clear import CHECK_MARGIN
from pickgraph.plugins.motion.kinematics import CAPSULES, FINGER_BOXES
from pickgraph.plugins.motion.pick_and_place import PickAndPlace


class PandaPickAndPlace(PickAndPlace):
    """Entry point ``panda`` of ``pickgraph.motion``: ``PickAndPlace`` for the Franka Panda with its
    hand (options as ``PickAndPlace``'s), with the room its hand needs (``StatesHandRoom``) from
    Franka's collision model."""

    def __init__(self, **options: Any) -> None:
        super().__init__(arm=PANDA, **options)

    # The registry reads a factory's signature for what to pass it: PickAndPlace's, less ``arm``.
    __init__.__signature__ = inspect.signature(PickAndPlace.__init__).replace(  # type: ignore[attr-defined]
        parameters=[
            p for p in inspect.signature(PickAndPlace.__init__).parameters.values() if p.name != "arm"
        ]
    )

    @property
    def footprint_radius_m(self) -> float:
        """How far from a pick or place site (in the table's plane) a cube can be in the hand's way:
        the hand's capsule reaches 9 cm from its axis, plus the clearance kept and a cube's
        half-diagonal. Taller neighbours within it can wall a site in."""
        hand = next(c for c in CAPSULES if c.link == "panda_hand")
        return hand.length / 2 + hand.radius + self.keep_clear + self.cube_size / math.sqrt(2)

    @property
    def stack_room_m(self) -> float:
        """How far apart (in the table's plane) two stack centres must be for the fingers to reach
        down beside a cube of one at any yaws of both: the open fingers' widest box (the screw
        mount, 4.2 cm from the hand's axis at the default opening), plus the clearance kept and a
        cube's half-diagonal; 6.7 cm with 2 cm cubes. A neighbour along the other axis needs less,
        but two neighbours can take both (measured: docs/results.md, "Motion and cell notes moved
        from docstrings (issue 23)")."""
        reach = max(
            self.open_width / 2
            + box.centre[1]
            + abs(box.half_size[1] * math.cos(box.roll))
            + abs(box.half_size[2] * math.sin(box.roll))
            for box in FINGER_BOXES
            if box.link == "panda_finger_left"
        )
        return reach + self.keep_clear + CHECK_MARGIN + self.cube_size / math.sqrt(2)
