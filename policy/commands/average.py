"""Average the weights of models fine-tuned from one start (a "model soup", Wortsman et al., 2022).

Give it models fine-tuned from the same start (``pickgraph train --init START --keep last``, one
run per seed): such models stay in one basin, so their mean is a model too, and often a steadier
one than any of them. The models must share one architecture. Results: docs/results.md, "What was
tried for raw completion".

    pickgraph average --out pickgraph/models/relational runs/a runs/b runs/c
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "average the weights of models fine-tuned from one start into one model"
DESCRIPTION = """\
Average the weights of models fine-tuned from the same start (a "model soup", Wortsman et
al., 2022) and write the mean as a new model: OUT.safetensors and OUT.json. Models
fine-tuned from one start stay close enough that their mean is a working model, often a
steadier one than any of them.

Main options: MODELS (the paths of the models, all of one architecture), --out (the new
model's path stem).

example:
  pickgraph average --out runs/soup runs/a runs/b runs/c
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", type=Path, required=True, help="output path stem (OUT.safetensors, OUT.json)"
    )
    parser.add_argument("models", nargs="+", type=Path, help="model paths, all of one architecture")


def run(args: argparse.Namespace) -> int:
    from pickgraph.cmdline.flags import writable
    from pickgraph.policy import checkpoint
    from pickgraph.policy.network import average

    models = []
    for path in args.models:
        try:
            models.append(checkpoint.load(path))
        except checkpoint.ModelFileError as exc:
            print(f"pickgraph average: MODEL {path}: {exc}", file=sys.stderr)
            return 2
    for part in checkpoint.model_files(args.out):
        writable(part, "--out")  # a FlagError: one line from the dispatcher
    try:
        policy = average([m.policy for m in models])
    except ValueError as error:
        print(f"pickgraph average: {error}", file=sys.stderr)
        return 2
    card = {"averaged": [{"model_id": m.model_id, "train": m.card.get("train")} for m in models]}
    weights = checkpoint.save(args.out, policy, card)
    print(f"wrote {weights} ({checkpoint.load(weights).model_id}, the mean of {len(models)} models)")
    return 0
