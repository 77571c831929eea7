"""Evaluate a model on a named test scenario (the paper's Tables I-III and Fig. 4, and harder ones).

Reports, per point of the scenario and over --runs test tasks: the paper's accuracy with replay
and accuracy end-of-episode (mean ± std; unfeasible states left out as the paper does), and two
stricter numbers the paper's metrics forgive: strict accuracy (a move counts only if valid AND
the task stays completable) and task completion (the share of episodes the policy's own moves
complete), for the raw GNN and with the guard.

The paper's metrics need tasks that direct moves can finish, so they are scored on filtered draws.
Unless ``--filtered``, each point is also drawn as a user sets tasks up (unfiltered: most large
draws need set-asides) and the table adds the guard's task completion on those draws and its
set-asides per task against the optimum (an exact search per task).

    pickgraph eval --scenario table1 --runs 300
    pickgraph eval --scenario fig4 --runs 300 --plot fig4.png --json fig4.json
    pickgraph eval --scenario drawn40 --filtered

The scenarios (listed at the end of --help) are the ones `pickgraph experiment` evaluates.

It writes only where it is told: --json FILE, --plot PNG, and with --record the card of the model
given with --model (the shipped models' cards are part of the installed package, so --record
without --model is refused).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from pickgraph.cmdline.flags import FlagError, add_flag, flag_error, values, writable
from pickgraph.proto.world import CUBE_EDGE_M

if TYPE_CHECKING:  # torch and numpy load only once a run starts
    from pickgraph.policy.evaluation import PointResult, Summary
    from pickgraph.policy.planner import Planner
    from pickgraph.policy.scenarios import Scenario


class EvalSettings(BaseModel):
    """Everything ``pickgraph eval`` is run with: the one definition of each flag's default and help."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    model: Path | None = Field(None, description="model path (default: the shipped model)")
    scenario: tuple[str, ...] = Field(min_length=1, description="test scenario; repeat for several")
    runs: int = Field(300, ge=1, le=100_000, description="test tasks per point")
    filtered: bool = Field(
        False,
        description="only the paper's filtered draws (tasks direct moves can finish); no unfiltered columns",
    )
    cube_edge: float = Field(
        CUBE_EDGE_M, ge=0.005, le=0.1, description="cube edge of the test tasks in metres"
    )
    seed: int = Field(12345, description="seed of the test tasks")
    json_out: Path | None = Field(None, description="also write the results as JSON here")
    plot: Path | None = Field(None, description="write a Fig.-4-style PNG of a sweep")
    threads: int = Field(1, ge=1, le=1024, description="torch and BLAS threads")
    record: bool = Field(
        False,
        description="store the results in the card of the model given with --model (refused without "
        "--model: the shipped model's card is part of the installed package)",
    )

    @model_validator(mode="after")
    def _record_needs_a_model(self) -> EvalSettings:
        if self.record and self.model is None:
            raise ValueError(
                "--record writes into the model's card: give --model PATH (the shipped model's card "
                "is part of the installed package; --json FILE keeps the results anywhere)"
            )
        return self

    @field_validator("scenario")
    @classmethod
    def _known(cls, names: tuple[str, ...]) -> tuple[str, ...]:
        from pickgraph.policy.scenarios import scenario  # numpy: not while building every command's parser

        for name in names:
            try:
                scenario(name, 1)
            except KeyError as exc:
                raise ValueError(exc.args[0]) from None
        return names


_FLAGS = {
    "--model": "model", "--scenario": "scenario", "--runs": "runs", "--filtered": "filtered",
    "--cube-edge": "cube_edge", "--seed": "seed", "--json": "json_out", "--plot": "plot",
    "--threads": "threads", "--record": "record",
}  # fmt: skip
"""Flag -> EvalSettings field: defaults and help come from the field."""


HELP = "evaluate a model on a test scenario (the paper's Tables I-III and Fig. 4)"
DESCRIPTION = """\
Evaluate a model on a named test scenario: per point of the scenario, over --runs test
tasks, accuracy with replay and at the end of the episode (the paper's metrics), strict
accuracy (valid moves that keep the task completable) and task completion, for the raw
network and with the guard. Unless --filtered, each point is also drawn as a user sets
tasks up, with the guard's completion and set-asides on those draws.

Main options: --scenario (table1, table2, fig4, pyramid6, stack3x3, stack40), --runs,
--model (default: the shipped model), --json FILE and --plot PNG (written only when given),
--record (store the results in the card of the --model given).

examples:
  pickgraph eval --scenario table1 --runs 300
  pickgraph eval --scenario fig4 --runs 300 --plot fig4.png --json fig4.json
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from pickgraph.policy.scenarios import SCENARIOS, scenario

    extra = {
        "scenario": {"choices": SCENARIOS, "metavar": "NAME"},
        "model": {"metavar": "PATH"},
        "cube_edge": {"metavar": "M"},
        "json_out": {"metavar": "FILE"},
        "plot": {"metavar": "PNG"},
    }
    for flag, field in _FLAGS.items():
        add_flag(parser, flag, EvalSettings, field, **extra.get(field, {}))
    width = max(map(len, SCENARIOS))
    parser.epilog = "scenarios:\n" + "\n".join(
        f"  {name:{width}s}  {scenario(name, 1).description}" for name in SCENARIOS
    )


def settings_of(args: argparse.Namespace) -> EvalSettings:
    """The parsed flags as settings; ValidationError names the field (see :func:`flag_error`)."""
    return EvalSettings(**values(args, EvalSettings))


def run(args: argparse.Namespace) -> int:
    try:
        settings, planner = _prepare(args)
    except FlagError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from pickgraph.policy.scenarios import scenario

    report: dict[str, object] = {"model_id": planner.model_id, "runs": settings.runs, "seed": settings.seed}
    for name in settings.scenario:
        sc = scenario(name, planner.n_types, settings.cube_edge)
        results = _evaluate(sc, planner, settings)
        print(f"\n{sc.name}: {sc.description} — model {planner.model_id}, {settings.runs} runs per point")
        _print_table(results, settings.filtered)
        points = [asdict(r) for r in results]
        report[name] = {"description": sc.description, "sweep": sc.sweep, "points": points}
        if settings.record:
            from pickgraph.policy.checkpoint import record_metrics

            entry = {"runs": settings.runs, "seed": settings.seed, "points": points}
            print(f"recorded in {record_metrics(settings.model, name, entry)}")
        if settings.plot and len(sc.points) > 1:
            _plot(sc, results, planner.model_id, settings)
    if settings.json_out:
        settings.json_out.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {settings.json_out}")
    return 0


def _prepare(args: argparse.Namespace) -> tuple[EvalSettings, Planner]:
    """The settings and the loaded planner, every mistake found before the first task: FlagError
    with the one line to print."""
    try:
        settings = settings_of(args)
    except ValidationError as exc:
        raise FlagError(flag_error(exc, {field: flag for flag, field in _FLAGS.items()})) from None
    for flag, path in (("--json", settings.json_out), ("--plot", settings.plot)):
        if path is not None:  # before the evaluation (and before torch loads), not after it
            writable(path, flag)
    from pickgraph.policy.checkpoint import ModelFileError
    from pickgraph.policy.planner import Planner
    from pickgraph.policy.scenarios import scenario
    from pickgraph.policy.threads import configure_threads

    if settings.plot and all(len(scenario(n, 8).points) == 1 for n in settings.scenario):
        raise FlagError("--plot draws a sweep; give a scenario of several points (table2, fig4)")
    configure_threads(settings.threads)
    try:
        planner = Planner.load(settings.model)
    except ModelFileError as exc:
        raise FlagError(f"--model {settings.model}: {exc}" if settings.model else str(exc)) from None
    if settings.record and settings.model is not None:
        from pickgraph.proto.messages import model_files

        writable(model_files(settings.model)[1], "--record (the card of --model)")
    return settings, planner


def _evaluate(sc: Scenario, planner: Planner, settings: EvalSettings) -> list[PointResult]:
    """Every point of the scenario on ``settings.runs`` tasks (a point that needs more types than the
    model has is skipped), and unless ``--filtered`` on as many unfiltered draws."""
    import numpy as np
    from tqdm import tqdm

    from pickgraph.policy.evaluation import PointResult, draw_tasks, evaluate_point, evaluate_unfiltered

    rng = np.random.default_rng(settings.seed)
    results: list[PointResult] = []
    for point in tqdm(sc.points, desc=sc.name, unit="point", disable=len(sc.points) == 1):
        if point.needs_types > planner.n_types:
            skipped = f"needs {point.needs_types} types; the model has {planner.n_types}"
            results.append(PointResult.skip(point.label, point.x, skipped))
            continue
        tasks = draw_tasks(point.draw, settings.runs, rng, progress=True)
        result = evaluate_point(planner, point.label, point.x, tasks, rng)
        if not settings.filtered and point.draw_unfiltered is not None:
            user_tasks = draw_tasks(point.draw_unfiltered, settings.runs, rng, progress=True)
            result.unfiltered = evaluate_unfiltered(planner, user_tasks)
        results.append(result)
    return results


def _fmt(s: Summary) -> str:
    return f"{s.mean:.3f} ± {s.std:.3f}"


def _print_table(results: list[PointResult], filtered: bool) -> None:
    """One row a point, the unfiltered columns unless ``filtered``."""
    header: tuple[str, ...] = (
        "point", "acc. replay", "acc. end-of-ep.", "strict acc.", "done (raw)", "done (guard)"
    )  # fmt: skip
    if not filtered:
        header += ("unfiltered: done (guard)", "set-asides / optimum")
    rows = []
    for r in results:
        if r.skipped:
            rows.append((r.label, "—", "—", "—", "—", r.skipped, *([""] * (len(header) - 6))))
            continue
        row: tuple[str, ...] = (
            r.label,
            _fmt(r.accuracy_replay),
            _fmt(r.accuracy_end_of_episode),
            _fmt(r.strict_accuracy),
            f"{r.completion_raw:.3f}",
            f"{r.completion_guarded:.3f}",
        )
        if not filtered:
            u = r.unfiltered
            row += (
                (f"{u.completion:.3f}", f"{u.set_asides_mean:.2f} / {u.optimum_mean:.2f} ({u.ratio:.3f}x)")
                if u
                else ("—", "—")
            )
        rows.append(row)
    widths = [max(len(str(row[i])) for row in (header, *rows)) for i in range(len(header))]
    for row in (header, *rows):
        print("  ".join(str(c).ljust(w) for c, w in zip(row, widths, strict=True)))


def _plot(sc: Scenario, results: list[PointResult], model_id: str, settings: EvalSettings) -> None:
    """The sweep's figure at --plot (one file a scenario when several are given)."""
    from pickgraph.policy.plots import plot_sweep

    assert settings.plot is not None
    path = (
        settings.plot
        if len(settings.scenario) == 1
        else settings.plot.with_stem(f"{settings.plot.stem}-{sc.name}")
    )
    plot_sweep([r for r in results if not r.skipped], sc.sweep, f"{sc.description} ({model_id})", path)
    print(f"wrote {path}")
