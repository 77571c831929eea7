"""The SAPIEN cell's scene: physics with or without SAPIEN's renderer (``new_scene``), the table,
the cubes (rigid boxes of the cell's cube edge, moved only by contact) and the goal markers (drawn
only in pictures of the goal configuration)."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from pickgraph.proto.cell import CellDescription
from pickgraph.proto.messages import EntityMsg, SceneGraph

log = logging.getLogger(__name__)

CUBE_MASS_KG = 0.008
CUBE_FRICTION = 1.0


@dataclass
class Cube:
    id: str
    type: int
    actor: Any


def new_scene(sapien: Any, render: bool, warned: bool) -> tuple[Any, str]:
    """A scene with physics, and with SAPIEN's renderer when pictures are asked for (``render``)
    and a Vulkan device is there; otherwise pictures are ray-cast (and the log says why, unless
    ``warned`` before). Returns the scene and what draws its pictures: ``sapien`` or ``raycast``."""
    physics = sapien.physx.PhysxCpuSystem()
    if not render:
        return sapien.Scene([physics]), "raycast"
    try:
        scene = sapien.Scene([physics, sapien.render.RenderSystem()])
    except RuntimeError as error:  # "failed to find a rendering device"
        if not warned:
            log.warning("sapien cell: no Vulkan rendering device (%s); pictures are ray-cast", error)
        return sapien.Scene([physics]), "raycast"
    scene.set_ambient_light([0.45, 0.45, 0.45])
    scene.add_directional_light([0.3, 0.2, -1.0], [0.6, 0.6, 0.6], shadow=True)
    return scene, "sapien"


def add_table(sapien: Any, scene: Any, cell: CellDescription, table_z: float, visuals: bool) -> None:
    """The table: a 10 cm slab whose top is at ``table_z`` over the cell's table area."""
    table = scene.create_actor_builder()
    (x0, x1), (y0, y1) = cell.table_x_m, cell.table_y_m  # the robot's base stands below it
    half = [0.5 * (x1 - x0), 0.5 * (y1 - y0), 0.05]
    centre = [
        0.5 * (x0 + x1),
        0.5 * (y0 + y1),
        table_z - 0.05,
    ]
    table.add_box_collision(half_size=half)
    if visuals:
        table.add_box_visual(
            half_size=half, material=sapien.render.RenderMaterial(base_color=linear_rgba(cell.table_rgb))
        )
    table.build_static(name="table").set_pose(sapien.Pose(centre))


def add_cubes(sapien: Any, scene: Any, cell: CellDescription, task: SceneGraph, visuals: bool) -> list[Cube]:
    """A rigid box for each of ``task``'s objects, where it is, in its type's colour if ``visuals``."""
    edge = cell.cube_edge_m
    material = scene.create_physical_material(CUBE_FRICTION, CUBE_FRICTION, 0.0)
    density = CUBE_MASS_KG / edge**3
    cubes = []
    for e in task.entities:
        if e.kind != "object":
            continue
        builder = scene.create_actor_builder()
        builder.add_box_collision(half_size=[edge / 2] * 3, material=material, density=density)
        if visuals:
            builder.add_box_visual(half_size=[edge / 2] * 3, material=cube_material(sapien, cell, e.type))
        actor = builder.build(name=e.id)
        actor.set_pose(sapien.Pose(list(e.position), list(e.orientation)))
        cubes.append(Cube(e.id, e.type, actor))
    return cubes


def add_goal_markers(sapien: Any, scene: Any, cell: CellDescription, goals: list[EntityMsg]) -> list[Any]:
    """A kinematic, visual-only cube for each goal, in its type's colour."""
    markers = []
    for goal in goals:
        builder = scene.create_actor_builder()
        builder.add_box_visual(
            half_size=[cell.cube_edge_m / 2] * 3, material=cube_material(sapien, cell, goal.type)
        )
        marker = builder.build_kinematic(name=f"goal {goal.id}")
        marker.set_pose(sapien.Pose(list(goal.position), list(goal.orientation)))
        markers.append(marker)
    return markers


def cube_material(sapien: Any, cell: CellDescription, cube_type: int) -> Any:
    palette = cell.colours
    return sapien.render.RenderMaterial(
        base_color=linear_rgba(palette[cube_type % len(palette)]), roughness=0.6, metallic=0.0
    )


def linear_rgba(rgb: tuple[int, int, int]) -> list[float]:
    """sRGB 0..255 to linear 0..1, opaque (the renderer's materials are linear)."""
    encoded = np.asarray(rgb, dtype=float) / 255.0
    linear = np.where(encoded <= 0.04045, encoded / 12.92, ((encoded + 0.055) / 1.055) ** 2.4)
    return [*linear.tolist(), 1.0]
