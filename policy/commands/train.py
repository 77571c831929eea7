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
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", type=Path, required=True, help="output path stem (OUT.safetensors, OUT.json)"
    )
    parser.add_argument("--types", type=int, default=5, help="types the model handles (N; default 5)")
    parser.add_argument("--demos", type=int, default=1000, help="training demonstrations (default 1000)")
    parser.add_argument("--max-objects", type=int, default=12, help="objects per demonstration, at most")
    parser.add_argument(
        "--max-stacks", type=int, default=4, help="object and goal stacks, at most (default 4)"
    )
    parser.add_argument(
        "--conv", choices=("sage", "gat"), default="sage", help="message passing (default sage)"
    )
    parser.add_argument("--layers", type=int, default=8, help="message-passing layers (default 8)")
    parser.add_argument("--hidden", type=int, default=100, help="hidden units per layer (default 100)")
    parser.add_argument("--epochs", type=int, default=200, help="at most this many epochs (default 200)")
    parser.add_argument("--min-epochs", type=int, default=80, help="never stop early before (default 80)")
    parser.add_argument(
        "--patience", type=int, default=30, help="early-stopping patience in epochs (default 30)"
    )
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument(
        "--grow-objects",
        type=int,
        default=None,
        help="a second stage (curriculum): go on training on tasks of up to this many objects, "
        "validating on tasks of exactly this many",
    )
    parser.add_argument("--grow-epochs", type=int, default=30, help="epochs of the second stage (default 30)")
    parser.add_argument("--grow-lr", type=float, default=3e-4, help="learning rate of the second stage")
    parser.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default 1e-3)")
    parser.add_argument("--no-yaw", action="store_true", help="train on unrotated cubes only")
    parser.add_argument(
        "--val-objects",
        type=int,
        default=None,
        help="validate (and early-stop) on tasks of exactly this many objects from the whole "
        "workspace, instead of held-out training demonstrations",
    )
    parser.add_argument(
        "--init", type=Path, default=None, help="fine-tune from this model (same architecture)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from pickgraph.policy import checkpoint
    from pickgraph.policy.network import PolicyConfig
    from pickgraph.policy.training import DataConfig, TrainConfig, train

    config = TrainConfig(
        policy=PolicyConfig(n_types=args.types, conv=args.conv, layers=args.layers, hidden=args.hidden),
        data=DataConfig(
            demos=args.demos,
            max_types=args.types,
            max_objects=args.max_objects,
            max_stacks=args.max_stacks,
            random_yaw=not args.no_yaw,
            validation_objects=args.val_objects,
        ),
        seed=args.seed,
        epochs=args.epochs,
        min_epochs=min(args.min_epochs, args.epochs),
        patience=args.patience,
        batch_size=args.batch_size,
        learning_rate=args.lr,
        threads=args.threads,
        init=str(args.init) if args.init else None,
    )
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
        )
    assert policy is not None
    weights = checkpoint.save(args.out, policy, {"train": plan, "training": summary})
    print(f"wrote {weights}")
    return 0
