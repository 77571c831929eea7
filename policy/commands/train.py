"""Train the two-GNN policy on synthetic demonstrations and write a model.

The defaults make the shipped default model (5 types, 1000 demonstrations, at most 12 objects,
8 GraphSAGE layers of 100 units):

    pickgraph train --out pickgraph/models/default

The model is written as OUT.safetensors (weights) and OUT.json (its card); the best epoch so far
is checkpointed there as training goes, so an interrupted run keeps its best model.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

FIELD_FLAGS = {
    "n_types": "--types", "max_types": "--types", "learning_rate": "--lr", "random_yaw": "--no-yaw",
    "validation_objects": "--val-objects", "validation_fraction": "--val-fraction",
    "min_objects": "--min-objects", "max_objects": "--max-objects",
}  # fmt: skip
"""Config field -> flag where the flag is not --field-name, and the fields that the checks across
fields name in their messages (the configs' errors name fields, the user typed flags)."""


HELP = "train the two-GNN policy on synthetic demonstrations and write a model"
DESCRIPTION = """\
Train the two-GNN policy (which cube to pick, in which goal to place it) on synthetic
demonstrations, and write the model as OUT.safetensors (weights) and OUT.json (its card).
The best epoch so far is written as training goes: an interrupted run keeps its best model.

Main options: --out (the model's path stem), --types, --demos, --max-objects (the task
sizes it learns from), --layers and --hidden (the networks' size), --epochs, --seed.
The defaults make the shipped default model.

examples:
  pickgraph train --out runs/mine
  pickgraph train --out runs/small --demos 300 --layers 4 --max-objects 8
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from pickgraph.cmdline.flags import add_flag
    from pickgraph.policy.network import PolicyConfig
    from pickgraph.policy.training import TrainConfig
    from pickgraph.policy.training_data import DataConfig

    parser.add_argument(
        "--out",
        type=Path,
        required=True,
        help="output path stem: writes OUT.safetensors, OUT.json and OUT.historyN.json (checked "
        "writable before training starts)",
    )
    # Defaults and help come from the configs that the run records in the model card.
    add_flag(parser, "--types", PolicyConfig, "n_types", dest="types")
    add_flag(parser, "--demos", DataConfig, "demos")
    add_flag(parser, "--max-objects", DataConfig, "max_objects")
    add_flag(parser, "--min-objects", DataConfig, "min_objects")
    add_flag(parser, "--max-stacks", DataConfig, "max_stacks")
    add_flag(parser, "--conv", PolicyConfig, "conv")
    add_flag(parser, "--layers", PolicyConfig, "layers")
    add_flag(parser, "--hidden", PolicyConfig, "hidden", help="hidden units per layer")
    add_flag(parser, "--epochs", TrainConfig, "epochs")
    add_flag(parser, "--min-epochs", TrainConfig, "min_epochs")
    add_flag(parser, "--patience", TrainConfig, "patience")
    add_flag(parser, "--batch-size", TrainConfig, "batch_size")
    add_flag(parser, "--lr", TrainConfig, "learning_rate", dest="lr")
    parser.add_argument(
        "--grow-objects",
        type=int,
        default=None,
        help="a second stage (curriculum): go on training on tasks of up to this many objects, "
        "validating on tasks of exactly this many",
    )
    parser.add_argument("--grow-epochs", type=int, default=30, help="epochs of the second stage (default 30)")
    parser.add_argument("--grow-lr", type=float, default=3e-4, help="learning rate of the second stage")
    add_flag(parser, "--no-yaw", DataConfig, "random_yaw", negate=True)
    add_flag(parser, "--val-objects", DataConfig, "validation_objects", dest="val_objects")
    add_flag(parser, "--val-fraction", DataConfig, "validation_fraction", dest="val_fraction")
    add_flag(parser, "--init", TrainConfig, "init", type=Path)
    add_flag(parser, "--targets", TrainConfig, "targets")
    add_flag(parser, "--expert", DataConfig, "expert")
    add_flag(parser, "--tasks", DataConfig, "tasks")
    add_flag(parser, "--visits", DataConfig, "visits")
    add_flag(parser, "--fresh", DataConfig, "fresh")
    add_flag(parser, "--networks", TrainConfig, "networks")
    add_flag(parser, "--goal-choices", TrainConfig, "goal_choices")
    add_flag(parser, "--later-ties", TrainConfig, "later_ties")
    add_flag(parser, "--trap-weight", TrainConfig, "trap_weight")
    add_flag(parser, "--select", TrainConfig, "select")
    add_flag(parser, "--keep", TrainConfig, "keep")
    add_flag(parser, "--loss", TrainConfig, "loss")
    add_flag(parser, "--seed", TrainConfig, "seed")
    add_flag(parser, "--threads", TrainConfig, "threads")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _second_stage_error(args: argparse.Namespace) -> str | None:
    """The --grow-* flags checked (they are not fields of the configs)."""
    if args.grow_objects is not None and args.grow_objects < 1:
        return f"--grow-objects: give 1 or more objects, not {args.grow_objects}"
    if args.grow_epochs < 1:
        return f"--grow-epochs: give 1 or more epochs, not {args.grow_epochs}"
    if not (math.isfinite(args.grow_lr) and args.grow_lr > 0):
        return f"--grow-lr: give a learning rate above 0, not {args.grow_lr}"
    return None


def run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from pickgraph.cmdline.flags import flag_error, writable

    try:
        config = _config(args)
    except ValidationError as exc:
        print(f"pickgraph train: {flag_error(exc, FIELD_FLAGS)}", file=sys.stderr)
        return 2
    if (mistake := _second_stage_error(args)) is not None:
        print(f"pickgraph train: {mistake}", file=sys.stderr)
        return 2
    from pickgraph.policy import checkpoint

    # Everything the run reads or writes is checked now, not after the hours it trains.
    for flag, path in (("--init", config.init), ("--visits", config.data.visits)):
        if path is not None:
            try:
                checkpoint.load(path)
            except checkpoint.ModelFileError as exc:
                print(f"pickgraph train: {flag} {path}: {exc}", file=sys.stderr)
                return 2
    for part in checkpoint.model_files(args.out):
        writable(part, "--out")
    return _train(args, config)


def _config(args: argparse.Namespace):  # -> TrainConfig (torch loads in run())
    from pickgraph.policy.network import PolicyConfig
    from pickgraph.policy.training import TrainConfig
    from pickgraph.policy.training_data import DataConfig

    return TrainConfig(
        policy=PolicyConfig(n_types=args.types, conv=args.conv, layers=args.layers, hidden=args.hidden),
        data=DataConfig(
            demos=args.demos,
            max_types=args.types,
            max_objects=args.max_objects,
            min_objects=args.min_objects,
            max_stacks=args.max_stacks,
            random_yaw=args.random_yaw,
            validation_objects=args.val_objects,
            validation_fraction=args.val_fraction,
            expert=args.expert,
            tasks=args.tasks,
            visits=args.visits,
            fresh=args.fresh,
        ),
        seed=args.seed,
        epochs=args.epochs,
        min_epochs=min(args.min_epochs, args.epochs),
        patience=args.patience,
        batch_size=args.batch_size,
        learning_rate=args.lr,
        threads=args.threads,
        init=str(args.init) if args.init else None,
        targets=args.targets,
        networks=args.networks,
        goal_choices=args.goal_choices,
        later_ties=args.later_ties,
        trap_weight=args.trap_weight,
        select=args.select,
        keep=args.keep,
        loss=args.loss,
    )


def _train(args: argparse.Namespace, config) -> int:  # type: ignore[no-untyped-def]
    from tqdm import tqdm

    from pickgraph.policy import checkpoint
    from pickgraph.policy.threads import configure_threads
    from pickgraph.policy.training import train

    configure_threads(config.threads)
    stages = [config]
    if args.grow_objects:
        data = config.data.model_copy(
            update={"max_objects": args.grow_objects, "validation_objects": args.grow_objects}
        )
        update = {"data": data, "epochs": args.grow_epochs, "min_epochs": 0, "learning_rate": args.grow_lr}
        stages.append(config.model_copy(update={**update, "seed": config.seed + 1, "init": None}))
    plan = [stage.model_dump() for stage in stages]
    policy = None
    for number, stage in enumerate(stages, 1):
        bar = tqdm(total=stage.epochs, desc=f"stage {number}/{len(stages)}", unit="epoch", disable=args.quiet)

        def on_epoch(report, bar=bar) -> None:  # type: ignore[no-untyped-def]
            bar.update(1)
            bar.set_postfix(
                loss_obj=f"{report.loss_obj:.4f}",
                loss_goal=f"{report.loss_goal:.4f}",
                val_acc=f"{report.validation_accuracy:.4f}",
                best=f"{report.best_accuracy:.4f}",
            )

        def on_best(best, info, number=number) -> None:  # type: ignore[no-untyped-def]
            checkpoint.save(args.out, best, {"train": plan, "training": {"stage": number, **info}})

        policy, summary = train(stage, on_epoch=on_epoch, on_best=on_best, initial=policy)
        bar.close()
        history = summary.pop("history")
        Path(args.out).with_suffix(f".history{number}.json").write_text(json.dumps(history, indent=1) + "\n")
        print(
            f"stage {number}: best validation accuracy {summary['validation_accuracy']:.4f} at epoch "
            f"{summary['best_epoch']} ({summary['epochs_run']} epochs, {summary['seconds']} s)"
            + (
                f"; the start scored {summary['start_validation_accuracy']:.4f}"
                if summary["start_validation_accuracy"] is not None
                else ""
            )
        )
    assert policy is not None
    weights = checkpoint.save(args.out, policy, {"train": plan, "training": summary})
    histories = ", ".join(
        str(Path(args.out).with_suffix(f".history{n}.json")) for n in range(1, len(stages) + 1)
    )
    print(f"wrote {weights}, its card {weights.with_suffix('.json')} and {histories}")
    return 0
