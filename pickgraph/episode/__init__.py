"""One closed-loop episode through the decision service, driving any perception, motion and cell
plugin by name.

An ``Episode`` (``steps``) is made of named steps: **set up** (``setup``: load the plugins, draw the
task (``task``), start a service on a loopback port), **show the goal** (the cell's one-shot goal
configuration, perceived once with ``rgbd``), then at every step **observe** (the cell's cubes, or
its cameras' pictures read by the perception plugin), **ask** the service for a move, **plan** it
with the motion plugin (a refusal is avoided and the service asked again: ``pickgraph.refusals``),
**execute** it in the cell, and finally **report** (``ends.EpisodeReport``: goals filled,
set-asides, timings, how it ended). It is run with ``settings.DemoSettings``.

Faults are told apart by kind (``plugin_calls``). A motion plugin's ``MotionRefusal`` is a refusal;
any other exception from a plugin, a return of the wrong type, or a call over its time budget is a
plugin failure: the episode stops at once with one line naming the plugin, the call and the cause
(``plugin_failed``), and the cell is always closed. Optional capabilities are read through the
Protocols of ``pickgraph.proto.plugins``.
"""

from pickgraph.episode.ends import EXIT_NEEDS_HELP, EXIT_PLUGIN_FAILED, EndCode, EpisodeReport, SetUpError
from pickgraph.episode.plugin_calls import BUDGET_S, PluginFailure, guarded, is_refusal
from pickgraph.episode.settings import MAX_DEMO_OBJECTS, ROBOT_PRESETS, DemoSettings, RobotName
from pickgraph.episode.steps import MAX_REFUSALS_PER_STEP, Episode
from pickgraph.episode.task import MAX_TASK_DRAWS, draw_task

__all__ = [
    "BUDGET_S", "EXIT_NEEDS_HELP", "EXIT_PLUGIN_FAILED", "MAX_DEMO_OBJECTS", "MAX_REFUSALS_PER_STEP",
    "MAX_TASK_DRAWS", "ROBOT_PRESETS", "DemoSettings", "EndCode", "Episode", "EpisodeReport",
    "PluginFailure", "RobotName", "SetUpError", "draw_task", "guarded", "is_refusal",
]  # fmt: skip
