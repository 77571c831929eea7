"""Policy benchmarks: decision latency in-process and, with --train, the Table I training time.

Prints figures and their ratio to the targets (one 18-object decision <= 1 ms; training the
Table I configuration <= 10 min on this machine). Nothing here passes or fails.

    .venv/bin/python benchmarks/bench_policy.py
    .venv/bin/python benchmarks/bench_policy.py --train
"""

from __future__ import annotations

import argparse
import time

import numpy as np

DECISION_TARGET_MS = 1.0
TRAIN_TARGET_S = 600.0


def bench_decisions(model: str | None, scenes: int, repeats: int, threads: int) -> None:
    from pickgraph.policy.generator import TaskSpec, sample_task
    from pickgraph.policy.planner import Planner
    from pickgraph.policy.threads import configure_threads

    configure_threads(threads)
    planner = Planner.load(model)
    rng = np.random.default_rng(0)
    spec = TaskSpec(type_slots=planner.n_types, types=(4, 4), objects=(18, 18), region="anywhere")
    tasks = [sample_task(spec, rng) for _ in range(scenes)]
    for guard in (False, True):
        for scene in tasks[:10]:
            planner.decide(scene, guard=guard)  # warm-up
        times = []
        for _ in range(repeats):
            for scene in tasks:
                t0 = time.perf_counter()
                planner.decide(scene, guard=guard)
                times.append(time.perf_counter() - t0)
        ms = np.array(times) * 1e3
        p50, p99 = np.percentile(ms, [50, 99])
        label = "guard on " if guard else "raw GNN  "
        print(
            f"decide, 18 objects, {label}: p50 {p50:.3f} ms  p99 {p99:.3f} ms  "
            f"(p50 / target {p50 / DECISION_TARGET_MS:.2f}; {len(ms)} decisions, {threads} thread)"
        )
    batch = tasks[:64]
    t0 = time.perf_counter()
    for _ in range(repeats):
        planner.decide_batch(batch)
    per = (time.perf_counter() - t0) / (repeats * len(batch)) * 1e3
    print(f"decide_batch of 64 scenes, guard on: {per:.3f} ms per scene")


def bench_training(threads: int) -> None:
    from pickgraph.policy.network import PolicyConfig
    from pickgraph.policy.training import TrainConfig, train
    from pickgraph.policy.training_data import DataConfig

    config = TrainConfig(
        policy=PolicyConfig(n_types=4, layers=8),
        data=DataConfig(demos=1000, max_types=4, max_objects=12),
        threads=threads,
    )
    t0 = time.perf_counter()
    _, summary = train(
        config,
        on_epoch=lambda r: print(
            f"  epoch {r.epoch:3d}  loss_obj {r.loss_obj:.4f}  loss_goal {r.loss_goal:.4f}  "
            f"val_acc {r.validation_accuracy:.4f}  ({r.seconds:.1f} s)",
            flush=True,
        ),
    )
    seconds = time.perf_counter() - t0
    print(
        f"training, Table I configuration (4 types, 1000 demos, <= 12 objects, 8 layers): {seconds:.0f} s "
        f"over {summary['epochs_run']} epochs, best validation accuracy {summary['validation_accuracy']:.4f} "
        f"at epoch {summary['best_epoch']} (time / target {seconds / TRAIN_TARGET_S:.2f})"
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--model", default=None, help="model path (default: the shipped model)")
    parser.add_argument("--scenes", type=int, default=100, help="distinct 18-object scenes")
    parser.add_argument("--repeats", type=int, default=5, help="passes over the scenes")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--train", action="store_true", help="also time the Table I training (minutes)")
    args = parser.parse_args()
    bench_decisions(args.model, args.scenes, args.repeats, args.threads)
    if args.train:
        bench_training(args.threads)


if __name__ == "__main__":
    main()
