"""Run the main job end to end: train a small policy, evaluate it, and plan one task with it.

This is the stand-in for the closed-loop demo until the simulator exists: it trains a small
two-GNN policy (3 types, 300 demonstrations, 4 layers; about a minute on two cores), scores it
on 18-object test tasks with the paper's metrics, and walks one task to completion with the
guarded planner, printing each decision.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=int, default=100, help="test tasks for the evaluation (default 100)")
    parser.add_argument("--epochs", type=int, default=60, help="training epochs (default 60)")
    parser.add_argument("--seed", type=int, default=0)


def run(args: argparse.Namespace) -> int:
    import numpy as np
    from tqdm import tqdm

    from pickgraph.policy import checkpoint
    from pickgraph.policy.evaluation import evaluate_point
    from pickgraph.policy.generator import TaskSpec, sample_task
    from pickgraph.policy.network import PolicyConfig
    from pickgraph.policy.planner import Planner
    from pickgraph.policy.training import DataConfig, TrainConfig, train

    config = TrainConfig(
        policy=PolicyConfig(n_types=3, layers=4),
        data=DataConfig(demos=300, max_types=3, max_objects=10),
        seed=args.seed,
        epochs=args.epochs,
        min_epochs=args.epochs,
    )
    bar = tqdm(total=config.epochs, desc="training a small policy", unit="epoch")

    def on_epoch(report) -> None:  # type: ignore[no-untyped-def]
        bar.update(1)
        bar.set_postfix(val_acc=f"{report.validation_accuracy:.3f}", loss_goal=f"{report.loss_goal:.4f}")

    policy, _ = train(config, on_epoch=on_epoch)
    bar.close()
    with tempfile.TemporaryDirectory() as tmp:
        path = checkpoint.save(Path(tmp) / "demo", policy, {"train": config.model_dump()})
        planner = Planner.load(path)
    rng = np.random.default_rng(args.seed + 1)
    spec = TaskSpec(type_slots=3, types=(3, 3), objects=(18, 18), region="anywhere")
    tasks = [sample_task(spec, rng) for _ in range(args.runs)]
    r = evaluate_point(planner, "18 objects, 3 types", 18, tasks, rng)
    print(f"\n{planner.model_id}: {args.runs} test tasks of 18 objects and 3 types")
    for name, s in (
        ("accuracy with replay", r.accuracy_replay),
        ("accuracy end-of-episode", r.accuracy_end_of_episode),
        ("strict accuracy", r.strict_accuracy),
    ):
        print(f"  {name:<26}{s.mean:.3f} ± {s.std:.3f}")
    print(f"  task completion  raw GNN {r.completion_raw:.3f}, with the guard {r.completion_guarded:.3f}")
    scene = tasks[0]
    print("\none task, decision by decision (guard on):")
    for step in range(1, len(scene.objects) + 2):
        d = planner.decide(scene)
        if d.status != "ok":
            print(f"  {d.status}")
            break
        note = f"  (corrected: {d.correction})" if d.corrected else ""
        print(f"  {step:2d}. pick {d.object.id} (type {d.object.type}) -> place in {d.goal.id}{note}")
        scene = scene.move(scene.objects.index(d.object), scene.goals.index(d.goal))
    return 0
