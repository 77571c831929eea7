"""Pushed models: the compatibility check before a swap, and the store that outlives a restart.

A model fits a serving instance when it reads the same features: the same number of types N and so
the same node feature vector of 2N+9 entries. A client that sends the 5-type encoding to a 4-type
model would be refused (``type_out_of_range``) or, worse, mis-read; so the swap is refused first.

The store is a directory with up to three models, each a ``<slot>.safetensors`` beside its
``<slot>.json`` card: ``current`` (what the instance serves, loaded again after a restart),
``previous`` (what rollback returns to) and ``incoming`` (a push being checked). Files are
written with the process's normal permissions, like any other output.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Literal

from pickgraph.policy import checkpoint
from pickgraph.policy.features import feature_size
from pickgraph.policy.planner import Planner
from pickgraph.proto import messages as m
from pickgraph.proto.errors import ProtocolError
from pickgraph.proto.messages import model_files
from pickgraph.proto.transport import FRAMES_ENCODING
from pickgraph.service.jobs import Job
from pickgraph.service.requests import decode

Slot = Literal["current", "previous", "incoming"]


def check_compatible(serving: Planner, pushed: Planner) -> None:
    """Refuse a model that reads other features than the one it would replace."""
    if pushed.n_types != serving.n_types:
        raise ProtocolError(
            "incompatible_model",
            f"model {pushed.model_id} handles {pushed.n_types} types; this instance serves "
            f"{serving.n_types} (its clients send {serving.n_types}-type scenes)",
            "card.config.n_types",
        )
    widths = _input_width(serving), _input_width(pushed)
    if widths[0] != widths[1]:
        raise ProtocolError(
            "incompatible_model",
            f"model {pushed.model_id} reads {widths[1]} features per node; this instance encodes "
            f"{widths[0]} ({feature_size(serving.n_types)} for {serving.n_types} types)",
            "weights",
        )


def _input_width(planner: Planner) -> int:
    """Features per node that the network's first layer reads (from the weights, not the card)."""
    return int(planner.policy.gnn_obj.convs[0].root.in_features)


def write_model(stem: Path, weights: bytes, card: dict[str, Any]) -> Path:
    """A pushed model's files, as sent (the card's sha256 is checked when they load); the stem."""
    weights_path, card_path = model_files(stem)
    weights_path.write_bytes(weights)
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    return stem


class ModelStore:
    def __init__(self, directory: Path):
        self.directory = directory

    def stem(self, slot: Slot) -> Path:
        return self.directory / slot

    def has(self, slot: Slot) -> bool:
        return all(path.exists() for path in model_files(self.stem(slot)))

    def write_incoming(self, weights: bytes, card: dict[str, Any]) -> Path:
        self.directory.mkdir(parents=True, exist_ok=True)
        return write_model(self.stem("incoming"), weights, card)

    def _move(self, source: Slot, target: Slot) -> None:
        for src, dst in zip(model_files(self.stem(source)), model_files(self.stem(target)), strict=True):
            os.replace(src, dst)

    def adopt(self, model: Path) -> None:
        """Keep a copy of the model an instance starts with as ``current`` when the store is empty,
        so that the first push has a model to roll back to, even after a restart."""
        if self.has("current"):
            return
        self.directory.mkdir(parents=True, exist_ok=True)
        for src, dst in zip(model_files(model), model_files(self.stem("current")), strict=True):
            shutil.copyfile(src, dst)  # the process's own permissions, not the source's

    def commit_incoming(self) -> None:
        """incoming becomes current; the current one becomes previous."""
        if self.has("current"):
            self._move("current", "previous")
        self._move("incoming", "current")

    def swap_back(self) -> None:
        """previous and current trade places (a second rollback goes forward again)."""
        self._move("current", "incoming")
        self._move("previous", "current")
        self._move("incoming", "previous")

    def discard_incoming(self) -> None:
        for path in model_files(self.stem("incoming")):
            path.unlink(missing_ok=True)


class ModelChanges:
    """One instance's pushes and rollbacks: a pushed model is checked against the serving one
    before it is taken; the model it replaces is kept for a rollback (with a ``store``, on disk too)."""

    def __init__(self, store: ModelStore | None) -> None:
        self.store = store
        self.previous: Planner | None = None
        """The model before the current one, for a rollback."""

    def pushed(self, serving: Planner, job: Job) -> Planner:
        """The model a push job carries, loaded and checked (ProtocolError ``bad_model`` or
        ``incompatible_model`` otherwise); in the store it becomes ``current``. A push of the model
        already served changes nothing: ``serving`` stays, and so does the model a rollback returns to."""
        push, data = decode(m.ModelPush, job)
        if data is None:
            raise ProtocolError("bad_model", f"a model push needs the encoding {FRAMES_ENCODING}")
        weights = data.blob(push.weights, "weights")
        if self.store is None:
            with tempfile.TemporaryDirectory() as scratch:
                planner = _checked(serving, write_model(Path(scratch) / "model", weights, push.card))
            return self._replaced(serving, planner)
        stem = self.store.write_incoming(weights, push.card)
        try:
            planner = _checked(serving, stem)
        except BaseException:
            self.store.discard_incoming()
            raise
        if planner.model_id == serving.model_id:
            self.store.discard_incoming()
        else:
            self.store.commit_incoming()
        return self._replaced(serving, planner)

    def _replaced(self, serving: Planner, pushed: Planner) -> Planner:
        """The model to serve after a checked push; ``serving`` is kept for a rollback if it differs."""
        if pushed.model_id == serving.model_id:
            return serving
        self.previous = serving
        return pushed

    def rolled_back(self, serving: Planner, job: Job) -> Planner:
        """The model before ``serving`` (ProtocolError ``no_previous_model`` when there is none); in
        the store the two trade places."""
        decode(m.ModelRollback, job)
        previous = self.previous
        if previous is None and self.store is not None and self.store.has("previous"):
            try:
                previous = Planner.load(self.store.stem("previous"), guard=serving.guard)
            except checkpoint.ModelFileError as exc:
                raise ProtocolError(
                    "no_previous_model", f"the stored previous model does not load: {exc}"
                ) from None
        if previous is None:
            raise ProtocolError("no_previous_model", "this instance has no earlier model to go back to")
        if self.store is not None and self.store.has("previous"):
            self.store.swap_back()
        self.previous = serving  # a second rollback goes forward again
        return previous


def _checked(serving: Planner, stem: Path) -> Planner:
    """Load the model at ``stem`` and check that it fits the instance that serves ``serving``."""
    try:
        planner = Planner.load(stem, guard=serving.guard)
    except checkpoint.ModelFileError as exc:
        raise ProtocolError("bad_model", str(exc).replace(str(stem.parent) + "/", "")) from None
    check_compatible(serving, planner)
    return planner
