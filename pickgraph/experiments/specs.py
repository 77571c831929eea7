"""What an experiment trains and evaluates, each keyed by its whole configuration.

``ModelSpec`` is one model to train, ``ShippedModel`` one of the package's models (evaluated,
never trained), ``EvalSpec`` one evaluated point: a model, a point of a named scenario
(``policy.scenarios``), a decision variant, a number of runs and a seed. A key names every field,
so a stored model or result is found again by its configuration (see ``store``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from pickgraph.policy import checkpoint
from pickgraph.policy.convolutions import PaperConvolution
from pickgraph.policy.network import PolicyConfig
from pickgraph.policy.scenarios import scenario
from pickgraph.policy.training import TrainConfig
from pickgraph.policy.training_data import DataConfig

Variant = Literal["cascade", "obj_alone", "goal_alone"]
"""How the decision is made: the paper's cascade, or one GNN alone choosing both (V-D ablation)."""

_TRAINING = TrainConfig()
"""The project's training defaults: every ModelSpec default that is a training setting comes from it."""


@dataclass(frozen=True)
class ModelSpec:
    """Everything that decides one trained model; its key names every field. Its defaults are
    ``TrainConfig``'s, but for the paper's four types and its two convolutions."""

    types: int = 4
    demos: int = _TRAINING.data.demos
    layers: int = _TRAINING.policy.layers
    max_objects: int = _TRAINING.data.max_objects
    max_stacks: int = _TRAINING.data.max_stacks
    conv: PaperConvolution = "sage"
    reachability_input: bool = _TRAINING.policy.reachability_input
    hidden: int = _TRAINING.policy.hidden
    epochs: int = _TRAINING.epochs
    min_epochs: int = _TRAINING.min_epochs
    patience: int = _TRAINING.patience
    validation_objects: int | None = _TRAINING.data.validation_objects
    """Validate on tasks of exactly this many objects instead of held-out demonstrations."""
    later_ties: bool = _TRAINING.later_ties
    """Keep the latest of equally good epochs (``TrainConfig.later_ties``)."""
    seed: int = _TRAINING.seed

    @property
    def key(self) -> str:
        reach = "" if self.reachability_input else "-noreach"
        validation = "" if self.validation_objects is None else f"v{self.validation_objects}"
        validation += "t" if self.later_ties else ""
        return (
            f"{self.conv}-t{self.types}-d{self.demos}-l{self.layers}-h{self.hidden}-o{self.max_objects}"
            f"-k{self.max_stacks}{reach}-e{self.epochs}m{self.min_epochs}p{self.patience}{validation}-s{self.seed}"
        )

    def train_config(self, threads: int = 1) -> TrainConfig:
        return TrainConfig(
            policy=PolicyConfig(
                n_types=self.types,
                conv=self.conv,
                layers=self.layers,
                hidden=self.hidden,
                reachability_input=self.reachability_input,
            ),
            data=DataConfig(
                demos=self.demos,
                max_types=self.types,
                max_objects=self.max_objects,
                max_stacks=self.max_stacks,
                validation_objects=self.validation_objects,
            ),
            seed=self.seed,
            epochs=self.epochs,
            min_epochs=min(self.min_epochs, self.epochs),
            patience=self.patience,
            later_ties=self.later_ties,
            threads=threads,
        )

    @property
    def expected_epochs(self) -> int:
        """The epochs the time estimate counts on: a run with the default patience usually stops at
        about ``min_epochs`` (docs/results.md)."""
        return min(self.epochs, max(self.min_epochs, self.patience + 10))

    def work_per_epoch(self) -> float:
        """States x padded nodes x layers of one epoch (objects per demonstration are uniform in
        1..max_objects; every state is padded to the largest graph)."""
        states = self.demos * (self.max_objects + 1) / 2
        return states * 2 * self.max_objects * self.layers


@dataclass(frozen=True)
class ShippedModel:
    """A model that ships in the package (``pickgraph/models/<name>``): evaluated, never trained.
    Its key holds its model id, so a model shipped anew is evaluated anew."""

    name: str

    @property
    def path(self) -> Path:
        return checkpoint.DEFAULT_MODEL.with_name(f"{self.name}.safetensors")

    def card(self) -> dict:
        return dict(json.loads(self.path.with_suffix(".json").read_text()))

    @property
    def types(self) -> int:
        return int(self.card()["config"]["n_types"])

    @property
    def key(self) -> str:
        return f"shipped-{self.name}-{self.card()['model_id']}"


Model = ModelSpec | ShippedModel


@dataclass(frozen=True)
class EvalSpec:
    """One evaluated point: a model, a point of a named scenario, a decision variant."""

    model: Model
    scenario: str
    point: int
    """Index into ``scenario(name, types).points``."""
    runs: int = 300
    seed: int = 12345
    variant: Variant = "cascade"

    @property
    def key(self) -> str:
        return f"{self.scenario}-p{self.point}-{self.variant}-r{self.runs}-s{self.seed}"

    def objects(self) -> float:
        return scenario(self.scenario, self.model.types).points[self.point].x
