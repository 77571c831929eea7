"""How an episode ends: its codes (``EndCode``), the exit codes of ``pickgraph demo``, the errors
that end it before it starts (``SetUpError``) or before the goal configuration (``Stop``), and its
report (``EpisodeReport``)."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:
    from pickgraph.pickable import Unpickable

EXIT_NEEDS_HELP = 3
"""``pickgraph demo``'s exit code when the episode ended ``needs_help``."""
EXIT_PLUGIN_FAILED = 4
"""``pickgraph demo``'s exit code when a plugin failed (a bug, not a refusal)."""

EndCode = Literal[
    "done",
    "needs_help",
    "deadlock",
    "no_goals",
    "service_error",
    "motion_refused",
    "no_progress",
    "out_of_steps",
    "plugin_failed",
]
"""How an episode ended: ``done`` the service found every goal filled; ``needs_help`` a cube the
goals need cannot be picked (``EpisodeReport.help`` holds it, ``stopped`` names it); ``deadlock`` /
``no_goals`` the service's status; ``service_error`` the service refused a step; ``motion_refused``
every move of a step was refused; ``no_progress`` the cubes came back to where they were twice
before (with no refused pick to name: else it is ``needs_help``); ``out_of_steps`` the loop ran out
of steps; ``plugin_failed`` a plugin raised something other than a refusal, returned the wrong
type, or took longer than its budget."""


class SetUpError(Exception):
    """The episode cannot start (a bad cell, task or plugin): a one-line reason; the exit code is 2."""


class Stop(Exception):
    """The loop gives up before the goal configuration: how (``code``) and why (the message)."""

    def __init__(self, code: EndCode, message: str) -> None:
        super().__init__(message)
        self.code: EndCode = code


@dataclasses.dataclass
class EpisodeReport:
    """What one closed-loop episode did."""

    goals: int
    filled: int = 0
    set_asides: int = 0
    planned_set_asides: int | None = None
    decide_ms: list[float] = dataclasses.field(default_factory=list)
    plan_ms: list[float] = dataclasses.field(default_factory=list)
    robot_s: float = 0.0
    knocked: list[str] = dataclasses.field(default_factory=list)
    """Cubes the cell reports moved without being picked, over the whole episode."""
    judged: int = 0
    """Steps in a state that placements alone can finish, where the network's own pair was judged."""
    valid: int = 0
    """Of those, steps whose network pair was a valid move: the paper's accuracy with replay is
    ``valid / judged`` (a wrong pair is replaced, here by the guard's move)."""
    correct: int = 0
    """Of those, steps whose network pair was a good move (valid, and placements alone can still
    finish): strict accuracy."""
    stopped: str | None = None
    """Why the loop stopped before the goal configuration was reached, if it did."""
    ended: EndCode | None = None
    """How the episode ended, as a code (``stopped`` says why)."""
    left_out: list[Unpickable] = dataclasses.field(default_factory=list)
    """Every cube left out of the scenes sent to the service (each once, by id and code)."""
    help: list[Unpickable] = dataclasses.field(default_factory=list)
    """With ``ended`` ``needs_help``: the cubes a person must see to."""
    beside_workspace: list[str] = dataclasses.field(default_factory=list)
    """Cubes kept in the task while outside the workspace (knocked or dropped there), each once."""

    @property
    def completed(self) -> bool:
        return self.filled == self.goals

    @property
    def exit_code(self) -> int:
        """``pickgraph demo``'s: 0 completed, ``EXIT_NEEDS_HELP`` when a person must help,
        ``EXIT_PLUGIN_FAILED`` when a plugin failed, else 1."""
        if self.completed:
            return 0
        return {"needs_help": EXIT_NEEDS_HELP, "plugin_failed": EXIT_PLUGIN_FAILED}.get(self.ended or "", 1)
