"""What ``pickgraph demo`` runs an episode with: ``DemoSettings`` (each flag's one default and help)
and the robots ``--robot`` names."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator
from pydantic_core import PydanticCustomError

MAX_DEMO_OBJECTS = 40
"""Cubes a demo task may have (the paper's largest tests); what fits is set by the cell's tallest stack
and the four stacks of each kind (a set-up error says so)."""


@dataclasses.dataclass(frozen=True)
class RobotPreset:
    """What ``--robot NAME`` stands for: the motion plugin and its options, and the options of the
    cells that can hold the robot (by cell plugin name)."""

    motion: str
    motion_options: tuple[str, ...] = ()
    cell_options: dict[str, tuple[str, ...]] = dataclasses.field(default_factory=dict)


ROBOT_PRESETS = {
    "panda": RobotPreset("panda"),
    "xarm6": RobotPreset("urdf", ('robot="xarm6"',), {"sapien": ('robot="xarm6"',)}),
}
"""The robots ``--robot`` names: the Franka Panda (the default plugins), and UFactory's xArm 6 from
its URDF (``plugins.motion.urdf``; needs the ``urdf`` extra)."""
RobotName = Literal["panda", "xarm6"]


class DemoSettings(BaseModel):
    """Everything an episode (``pickgraph demo``) is run with: the one definition of each flag's
    default and help."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    objects: int = Field(
        12, ge=1, le=MAX_DEMO_OBJECTS, description=f"cubes in the task, 1..{MAX_DEMO_OBJECTS}"
    )
    types: int = Field(4, ge=1, description="cube types (colours) in the task, 1..--objects")
    seed: int = Field(0, description="seed of the task layout")
    filtered: bool = Field(
        False,
        description="draw only tasks that direct moves can finish (the paper's generator); "
        "default: unfiltered",
    )
    cell: str = Field(
        "sapien",
        description="robot cell: a pickgraph.sim plugin (sapien: physics; kinematic moves cubes exactly)",
    )
    cell_option: tuple[str, ...] = Field(
        (), description="an option for the cell plugin's factory, KEY=VALUE (VALUE read as JSON); repeatable"
    )
    cell_file: Path | None = Field(
        None,
        description="the cell description (JSON or TOML; see proto/cell.py): cube edge, table, palette, "
        "cameras; default: the world of proto/world.py",
    )
    motion: str = Field("panda", description="motion backend: a pickgraph.motion plugin")
    motion_option: tuple[str, ...] = Field(
        (), description="an option for the motion plugin's factory, KEY=VALUE; repeatable"
    )
    robot: RobotName | None = Field(
        None,
        description="the robot: its motion plugin with its options, and the cell's option that loads "
        "it (xarm6: --motion urdf, robot=xarm6 for the plugin and the sapien cell; needs "
        "pickgraph[urdf]); --motion-option and --cell-option add to them",
    )
    perception: str = Field(
        "hsv", description="with --rgbd: the pickgraph.perception plugin that reads the pictures"
    )
    perception_option: tuple[str, ...] = Field(
        (), description="an option for the perception plugin's factory, KEY=VALUE; repeatable"
    )
    model: Path | None = Field(None, description="model path (default: the shipped model)")
    guard: bool = Field(True, description="execute the raw GNN's decisions (the guard off)")
    rgbd: bool = Field(
        False,
        description="show the service pictures, not scene graphs: RGB-D frames of the cell's cameras "
        "(ray-cast; drawn by the cell with --render), read by the --perception plugin; when the fixed "
        "camera's view cannot be right, the loop looks again with the wrist camera",
    )
    render: bool = Field(
        False,
        description="with --rgbd: pictures drawn by the cell's renderer (sapien: SAPIEN's rasteriser, "
        "the robot in view; the first picture of a process takes 10-50 s) instead of ray casting",
    )
    fault: Literal["knock", "drop"] | None = Field(
        None,
        description="a cell that injects faults (sapien): knock a stack over (knock) or drop the carried "
        "cube on its way (drop) at step --fault-step, seeded by --seed; the loop looks again and goes "
        "on (a cube it cannot pick is left out; if the goals need it, the episode ends needs_help, "
        "exit code 3)",
    )
    fault_step: int = Field(3, description="the step --fault happens at")
    record: Path | None = Field(
        None,
        description="write the episode to this new folder as a rosbag2 bag (MCAP storage): camera frames, "
        "cube and goal poses (/tf, markers), each decision with its scores, the trajectories and joint "
        "states, stamped with the cell's time (pickgraph replay FILE asks every decision again)",
    )
    view: Path | None = Field(
        None,
        description="log every step to this rerun recording (.rrd; open it with `rerun FILE`): cubes, goals, "
        "each node's scores, the chosen move, the fingertip path and, with --rgbd, the camera's picture "
        "with the cubes read from it (needs pickgraph[view])",
    )
    gif: Path | None = Field(
        None,
        description="draw every step into this GIF: the camera's picture (ray-cast without --rgbd) with the "
        "cubes outlined and the move drawn, beside a top view with the scores",
    )
    still: Path | None = Field(None, description="draw the first step, as --gif does, into this PNG")

    @model_validator(mode="before")
    @classmethod
    def _robot_preset(cls, data: Any) -> Any:
        """``robot`` fills in its preset's motion plugin and options (``_robot_fits`` refuses a
        different ``motion``)."""
        if not isinstance(data, dict) or data.get("robot") not in ROBOT_PRESETS:
            return data
        preset = ROBOT_PRESETS[data["robot"]]
        if data.get("motion", preset.motion) not in (preset.motion, cls.model_fields["motion"].default):
            return data
        cell = data.get("cell", cls.model_fields["cell"].default)
        return {
            **data,
            "motion": preset.motion,
            "motion_option": (*preset.motion_options, *data.get("motion_option", ())),
            "cell_option": (*preset.cell_options.get(cell, ()), *data.get("cell_option", ())),
        }

    @field_validator("robot")
    @classmethod
    def _robot_fits(cls, robot: RobotName | None, info: ValidationInfo) -> RobotName | None:
        motion = info.data.get("motion")
        if robot is not None and motion is not None and motion != ROBOT_PRESETS[robot].motion:
            raise PydanticCustomError(
                "robot_motion",
                "{robot} is planned by --motion {wanted}, not {motion}",
                {"robot": robot, "wanted": ROBOT_PRESETS[robot].motion, "motion": motion},
            )
        return robot

    @field_validator("types")
    @classmethod
    def _one_cube_per_type_at_least(cls, types: int, info: ValidationInfo) -> int:
        objects = info.data.get("objects")  # absent: --objects itself was refused
        if objects is not None and types > objects:
            raise PydanticCustomError(
                "too_many_types",
                "must be 1..{objects} (the cubes), got {types}",
                {"objects": objects, "types": types},
            )
        return types

    @field_validator("render")
    @classmethod
    def _pictures_need_rgbd(cls, render: bool, info: ValidationInfo) -> bool:
        if render and not info.data.get("rgbd"):
            raise PydanticCustomError("render_without_rgbd", "needs --rgbd (pictures are only shown with it)")
        return render
