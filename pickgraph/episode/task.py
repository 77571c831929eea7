"""Drawing an episode's task as a user would set it up in the cell, within the arm's reach."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from pickgraph.episode.ends import SetUpError

if TYPE_CHECKING:
    from pickgraph.episode.settings import DemoSettings
    from pickgraph.policy.scene import Scene
    from pickgraph.proto.cell import CellDescription
    from pickgraph.proto.plugins import ReachCheck


def draw_task(
    options: DemoSettings,
    description: CellDescription,
    n_types: int,
    stack_room_m: float | None,
    reach: ReachCheck | None = None,
) -> Scene:
    """The task of ``options`` as a user would set it up in the cell: no stack taller than the
    cell's ``max_stack_m``, stacks as far apart as the hand needs to reach down between two
    (``stack_room_m``, a motion plugin's; the generator's spacing where it says none), and with a
    motion plugin's ``reach``, every cube and goal where its arm can pick (or place) one, from above
    the task's tallest stack (``_within_reach``): tasks are
    drawn from the seed's generator until one fits (the first, for an arm that reaches the whole
    workspace), at most ``MAX_TASK_DRAWS``. Raises SetUpError."""
    from pickgraph.policy.generator import TaskSpec, sample_task, sample_unfiltered_task

    spec = TaskSpec(
        type_slots=n_types,
        types=(options.types,) * 2,
        objects=(options.objects,) * 2,
        region="anywhere",
        edge=description.cube_edge_m,
        table_z=description.table_z_m,
        max_stack=description.max_stack_cubes,
        stack_spacing=max(TaskSpec.stack_spacing, stack_room_m or 0.0),
    )
    draw = sample_task if options.filtered else sample_unfiltered_task
    rng = np.random.default_rng(options.seed)
    for _ in range(MAX_TASK_DRAWS):
        try:
            task = draw(spec, rng)
        except ValueError as exc:  # e.g. more cubes than the cell's stacks can hold
            raise SetUpError(f"{exc} (the cell's max_stack_m is {description.max_stack_m} m)") from None
        if reach is None or _within_reach(task, reach):
            return task
    raise SetUpError(f"no task of {MAX_TASK_DRAWS} drawn lies within the arm's reach")


MAX_TASK_DRAWS = 500
"""Tasks ``draw_task`` draws for an arm at most before it gives up: an arm whose reach ends inside
the workspace (the xArm 6's, near its far edge, sooner above tall stacks) needs several (docs/
results.md, "#24 motion")."""


def _within_reach(task: Scene, reach: ReachCheck) -> bool:
    """Whether the arm can pick every cube and goal of ``task`` where it lies, and reach above
    each stack at the height of the task's tallest (a cube there, as ``can_reach`` asks it: the
    motions carry cubes over the tallest stack, so an arm whose reach shrinks with height must
    come down onto every stack from there). The highest first: what an arm fails soonest."""
    cubes = sorted((*task.objects, *task.goals), key=lambda e: -e.position[2])
    top = cubes[0].position[2]
    sites = {(e.position[0], e.position[1], top): e.orientation for e in cubes}
    return all(reach.can_reach(site, orientation).ok for site, orientation in sites.items()) and all(
        reach.can_reach(cube.position, cube.orientation).ok for cube in cubes
    )
