"""Where an experiment's models and evaluations live, keyed by their configuration (``specs``):

    MODELS/<model key>.safetensors, .json (card), .history.json (per-epoch training history)
    OUT/evals/<model key>/<eval key>.json (one ``PointResult``)

A finished model or evaluation is found and not redone, and two experiments that need the same
model (Fig. 4 and Table I) share it.
"""

from __future__ import annotations

import json
from pathlib import Path

from pickgraph.experiments.specs import EvalSpec, Model, ShippedModel
from pickgraph.policy.evaluation import PointResult, Summary


class Store:
    """Where models and evaluations live, keyed by configuration."""

    def __init__(self, out: Path, models: Path):
        self.out = out
        self.models = models

    def model_path(self, spec: Model) -> Path:
        return spec.path if isinstance(spec, ShippedModel) else self.models / f"{spec.key}.safetensors"

    def history_path(self, spec: Model) -> Path:
        return self.model_path(spec).with_suffix(".history.json")

    def has_model(self, spec: Model) -> bool:
        """A shipped model is there when its file is; a trained one when its card carries its key
        (written last, so an interrupted training leaves no finished model)."""
        if isinstance(spec, ShippedModel):
            return spec.path.is_file()
        card = self.model_path(spec).with_suffix(".json")
        return card.is_file() and json.loads(card.read_text()).get("experiment_model") == spec.key

    def history(self, spec: Model) -> list[dict[str, float]] | None:
        path = self.history_path(spec)
        return json.loads(path.read_text()) if path.is_file() else None

    def training_summary(self, spec: Model) -> dict | None:
        card = self.model_path(spec).with_suffix(".json")
        return json.loads(card.read_text()).get("training") if self.has_model(spec) else None

    def eval_path(self, spec: EvalSpec) -> Path:
        return self.out / "evals" / spec.model.key / f"{spec.key}.json"

    def result(self, spec: EvalSpec) -> PointResult | None:
        """The stored result; None when there is none, or when it was written by a version of the
        evaluation whose result had other fields (then it is evaluated again)."""
        path = self.eval_path(spec)
        if not path.is_file():
            return None
        try:
            return point_result(json.loads(path.read_text()))
        except TypeError:
            return None


def point_result(data: dict) -> PointResult:
    """A stored evaluation as a ``PointResult`` (TypeError when its fields are not the current ones)."""
    summaries = ("accuracy_replay", "accuracy_end_of_episode", "strict_accuracy")
    fields = {k: v for k, v in data.items() if k != "model_id"}
    return PointResult(**{k: Summary(**v) if k in summaries else v for k, v in fields.items()})
