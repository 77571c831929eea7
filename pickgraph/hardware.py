"""``pickgraph hardware``: the paper's hardware protocol (its Sec. V) run in simulation.

The protocol: the model trained on 5 types and at most 12 objects (``types5_max12``), cubes of
2.5 cm, and a camera on the robot's wrist only (``wrist_cell``). Each episode draws, from
``seed * 1000 + k``, its number of cubes (``--min-objects``..``--max-objects``), of types (1 to 5)
and of cubes per type, and its configurations (tasks that placements alone can finish, as the
paper's were); the goal configuration is shown once, from the wrist camera's survey pose, and the
cubes then stand where the start configuration puts them, drawn apart from the goal (the paper
displaced them by hand). Each episode is one ``pickgraph demo --rgbd`` loop (``demo.play``, judged).

Written: OUT/results.json (a summary and one row per episode), OUT/hardware.md (the metrics beside
``PAPER``'s) and OUT/logs/episodeNN.txt. Accuracy with replay: at each step whose state placements
alone can finish, is the network's own pair a valid move (a wrong one is replaced by the guard's,
as the expert's in the paper); end-of-episode accuracy: episodes without an invalid pair; strict
accuracy: the pair also keeps the task finishable; completed with nothing knocked: the cell
reports every cube that moved without being picked.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pickgraph.cmdline.flags import FlagError, add_flag, flag_error, values, writable
from pickgraph.proto.cell import CellDescription, parse_cell

if TYPE_CHECKING:
    from pickgraph.policy.planner import Planner

PAPER = {"accuracy_replay": 1.0, "accuracy_end_of_episode": 1.0, "completed_nothing_knocked": "30 of 30"}
"""The paper's figures for its hardware runs (30 episodes)."""


class HardwareSettings(BaseModel):
    """Everything ``pickgraph hardware`` is run with: the one definition of each flag's default and help."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    episodes: int = Field(30, ge=1, le=1000, description="episodes to run, as the paper's 30")
    seed: int = Field(0, ge=0, description="seed of the episodes' draws (episode k uses seed*1000 + k)")
    cell: str = Field("sapien", description="robot cell: a pickgraph.sim plugin (sapien reports knocks)")
    model: Path | None = Field(
        None, description="model path (default: the shipped 5-type model, trained on at most 12 objects)"
    )
    cube_edge_m: float = Field(0.025, gt=0.0, le=0.05, description="cube edge (m): the paper's 2.5 cm")
    min_objects: int = Field(3, ge=1, description="fewest cubes in an episode")
    max_objects: int = Field(12, ge=1, le=12, description="most cubes in an episode (the model's 12)")
    out: Path = Field(
        Path("runs/hardware"),
        description="results directory; docs/results/hardware holds the committed ones",
    )
    quiet: bool = Field(False, description="no progress bar")
    record: Path | None = Field(
        None,
        description="record each episode as a rosbag2 bag (MCAP) in this new folder: FOLDER/episodeNN "
        "(see pickgraph demo --record)",
    )


_FLAGS = {
    "--episodes": "episodes", "--seed": "seed", "--cell": "cell", "--model": "model",
    "--cube-edge": "cube_edge_m", "--min-objects": "min_objects", "--max-objects": "max_objects",
    "--out": "out", "--quiet": "quiet", "--record": "record",
}  # fmt: skip


HELP = "run the paper's hardware protocol in simulation: episodes seen through a wrist camera"
DESCRIPTION = """\
Run the paper's hardware protocol in simulation: closed-loop episodes (as pickgraph demo
--rgbd) with the 5-type model trained on at most 12 objects, 2.5 cm cubes and a camera on
the robot's wrist only; each episode draws its own number of cubes (3 to 12), of types and
its configurations. It reports accuracy with replay, end-of-episode accuracy, strict
accuracy and the episodes completed with nothing knocked, beside the paper's figures, in
OUT/results.json and OUT/hardware.md, with each episode's log in OUT/logs/.

Main options: --episodes (default 30), --seed, --cell (default sapien), --model,
--cube-edge, --min-objects/--max-objects, --out (default runs/hardware), --record FOLDER.

examples:
  pickgraph hardware
  pickgraph hardware --episodes 3 --cell kinematic --out /tmp/hw
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    for flag, field in _FLAGS.items():
        add_flag(parser, flag, HardwareSettings, field)


def wrist_cell(edge: float) -> CellDescription:
    """The default cell with cubes of ``edge`` and the wrist camera as its only camera."""
    data = CellDescription.default().model_dump()
    data["cube_edge_m"] = edge
    data["cameras"] = [c for c in data["cameras"] if c.get("mount_link")]
    return parse_cell(data)


class _Refused(Exception):
    """A run that cannot start or go on (a flag's value, a model or an episode's set-up): the line
    ``run`` prints after ``error:`` before it exits 2."""


def run(args: argparse.Namespace) -> int:
    try:
        settings = _settings(args)
        from tqdm import tqdm

        from pickgraph.policy.threads import configure_threads

        configure_threads(1)
        description = wrist_cell(settings.cube_edge_m)
        model, planner = _planner(settings, description)
        logs = _prepare_outputs(settings)
        rows = []
        started = time.perf_counter()
        for k in tqdm(range(settings.episodes), desc="episodes", unit="ep", disable=settings.quiet):
            rows.append(_episode(k, settings, description, planner, model, logs))
    except _Refused as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    summary = _summary(rows, time.perf_counter() - started, settings, planner.model_id)
    (settings.out / "results.json").write_text(
        json.dumps({"summary": summary, "episodes": rows}, indent=2) + "\n"
    )
    (settings.out / "hardware.md").write_text(_markdown(summary, rows))
    print(
        f"accuracy with replay {summary['accuracy_replay']:.3f} (paper 1.0), end-of-episode "
        f"{summary['accuracy_end_of_episode']:.3f} (paper 1.0), completed with nothing knocked "
        f"{summary['completed_nothing_knocked']} of {len(rows)} (paper 30 of 30); "
        f"written to {settings.out}/hardware.md, {settings.out}/results.json and {settings.out}/logs/"
    )
    return 0


def _settings(args: argparse.Namespace) -> HardwareSettings:
    """The flags as settings, and OUT checked writable before the first episode, not after the last."""
    try:
        settings = HardwareSettings(**values(args, HardwareSettings))
    except ValidationError as exc:
        raise _Refused(flag_error(exc, {field: flag for flag, field in _FLAGS.items()})) from None
    if settings.min_objects > settings.max_objects:
        raise _Refused(f"--min-objects {settings.min_objects} is above --max-objects {settings.max_objects}")
    try:
        writable(settings.out, "--out", folder=True)
    except FlagError as exc:
        raise _Refused(str(exc)) from None
    return settings


def _planner(settings: HardwareSettings, description: CellDescription) -> tuple[Path, Planner]:
    """The model file (``--model``, or the shipped ``types5_max12``) and the planner it loads into."""
    from pickgraph.policy import checkpoint
    from pickgraph.policy.planner import Planner
    from pickgraph.policy.table import table_of

    model = settings.model or checkpoint.DEFAULT_MODEL.with_name("types5_max12.safetensors")
    try:
        return model, Planner.load(model, table=table_of(description))
    except checkpoint.ModelFileError as exc:
        raise _Refused(f"--model {model}: {exc}") from None


def _prepare_outputs(settings: HardwareSettings) -> Path:
    """OUT/logs made, and the ``--record`` folder (new: no bag of an earlier run is mixed in)."""
    logs = settings.out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    if settings.record is not None:
        try:
            settings.record.mkdir(parents=True)
        except OSError as exc:
            raise _Refused(f"--record {settings.record}: {exc.strerror or exc}") from None
    return logs


def _episode(
    k: int,
    settings: HardwareSettings,
    description: CellDescription,
    planner: Planner,
    model: Path,
    logs: Path,
) -> dict:
    """Episode ``k``: its draw (seeded by ``settings.seed`` and ``k``), played through the demo loop,
    its log written to ``logs``; the row of results.json it gives."""
    from pickgraph.demo import DemoSettings, SetUpError, play

    seed = settings.seed * 1000 + k
    rng = np.random.default_rng(seed)
    objects = int(rng.integers(settings.min_objects, settings.max_objects + 1))
    types = int(rng.integers(1, min(5, objects, planner.n_types) + 1))
    options = DemoSettings(
        objects=objects, types=types, seed=seed, filtered=True, cell=settings.cell, rgbd=True,
        model=model, record=settings.record / f"episode{k:02d}" if settings.record else None,
    )  # fmt: skip
    lines: list[str] = []
    try:
        report = play(options, description, planner, say=lines.append, judge=True)
    except SetUpError as exc:
        raise _Refused(f"episode {k}: {exc}") from None
    (logs / f"episode{k:02d}.txt").write_text("\n".join(lines) + "\n")
    return {
        "episode": k, "seed": seed, "objects": objects, "types": types,
        "judged": report.judged, "valid": report.valid, "correct": report.correct,
        "accuracy_replay": report.valid / report.judged if report.judged else None,
        "strict_accuracy": report.correct / report.judged if report.judged else None,
        "completed": report.completed, "filled": report.filled, "goals": report.goals,
        "knocked": sorted(set(report.knocked)), "set_asides": report.set_asides,
        "robot_s": round(report.robot_s, 1), "stopped": report.stopped,
    }  # fmt: skip


def _summary(rows: list[dict], seconds: float, settings: HardwareSettings, model_id: str) -> dict:
    scored = [r for r in rows if r["judged"]]
    return {
        "episodes": len(rows),
        "model": model_id,
        "cell": settings.cell,
        "cube_edge_m": settings.cube_edge_m,
        "accuracy_replay": float(np.mean([r["accuracy_replay"] for r in scored])) if scored else float("nan"),
        "steps_judged": sum(r["judged"] for r in rows),
        "accuracy_end_of_episode": float(np.mean([r["valid"] == r["judged"] for r in scored]))
        if scored
        else float("nan"),
        "strict_accuracy": float(np.mean([r["strict_accuracy"] for r in scored])) if scored else float("nan"),
        "completed": sum(r["completed"] for r in rows),
        "completed_nothing_knocked": sum(r["completed"] and not r["knocked"] for r in rows),
        "wall_s": round(seconds, 1),
        "command": f"pickgraph hardware --episodes {settings.episodes} --seed {settings.seed} "
        f"--cell {settings.cell}",
    }


def _markdown(summary: dict, rows: list[dict]) -> str:
    out = [
        "# The paper's hardware protocol, in simulation",
        "",
        f"`{summary['command']}`: {summary['episodes']} episodes, model {summary['model']}, cell "
        f"`{summary['cell']}`, {1e2 * summary['cube_edge_m']:.1f} cm cubes, wrist camera only; "
        f"{summary['wall_s']:.0f} s.",
        "",
        "| metric | ours | paper |",
        "|---|---|---|",
        f"| accuracy with replay | {summary['accuracy_replay']:.3f} ({summary['steps_judged']} steps) "
        "| 1.0 |",
        f"| end-of-episode accuracy | {summary['accuracy_end_of_episode']:.3f} | 1.0 |",
        f"| strict accuracy (valid and still finishable) | {summary['strict_accuracy']:.3f} | — |",
        f"| completed, nothing knocked | {summary['completed_nothing_knocked']} of {summary['episodes']} "
        "| 30 of 30 |",
        "",
        "| episode | cubes | types | steps judged | valid | good | completed | knocked | set-asides "
        "| robot s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        knocked = ", ".join(r["knocked"]) or "none"
        out.append(
            f"| {r['episode']} | {r['objects']} | {r['types']} | {r['judged']} | {r['valid']} "
            f"| {r['correct']} | "
            f"{'yes' if r['completed'] else 'no: ' + str(r['stopped'])} | {knocked} | {r['set_asides']} "
            f"| {r['robot_s']} |"
        )
    return "\n".join(out) + "\n"
