"""Model files: weights as safetensors beside a JSON model card; never pickle.

``<stem>.safetensors`` holds both GNNs' tensors; ``<stem>.json`` (the card) holds the
architecture, how the model was made, its metrics and the sha256 of the weights file, which is
checked on every load so that a corrupted or swapped file is refused.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib.resources import files
from pathlib import Path
from typing import Any

from safetensors import SafetensorError
from safetensors.torch import load_file
from safetensors.torch import save as save_bytes

from pickgraph import __version__
from pickgraph.policy.network import PolicyConfig, TwoGNNPolicy
from pickgraph.proto.messages import model_files

CARD_FORMAT = "pickgraph-model/1"
DEFAULT_MODEL = Path(str(files("pickgraph") / "models" / "default.safetensors"))


class ModelFileError(ValueError):
    """A model file that cannot be used: missing, corrupted, or not matching its card."""


@dataclass(frozen=True)
class LoadedModel:
    policy: TwoGNNPolicy
    card: dict[str, Any]

    @property
    def model_id(self) -> str:
        return str(self.card["model_id"])


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def code_version() -> str:
    """The package version, and the git commit when run from a checkout."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=Path(__file__).parent,
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return f"{__version__}+{commit}" if commit else __version__


def save(path: str | Path, policy: TwoGNNPolicy, card: dict[str, Any]) -> Path:
    """Write weights and card; returns the weights path. ``card`` gets id, hash and provenance."""
    weights, card_path = model_files(path)
    weights.parent.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().contiguous() for k, v in policy.state_dict().items()}
    # Bytes, then an ordinary write: safetensors' save_file creates its file mode 0600, unlike any
    # other output (the umask decides here, as for the card).
    weights.write_bytes(save_bytes(tensors, metadata={"format": CARD_FORMAT}))
    digest = _sha256(weights)
    full = {
        "format": CARD_FORMAT,
        "model_id": f"pg-{digest[:12]}",
        "config": policy.config.model_dump(),
        **card,
        "sha256": digest,
        "code_version": code_version(),
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    card_path.write_text(json.dumps(full, indent=2) + "\n")
    return weights


def load(path: str | Path | None = None) -> LoadedModel:
    """Load and verify a model (the shipped default when ``path`` is None)."""
    weights, card_path = model_files(path or DEFAULT_MODEL)
    for p in (weights, card_path):
        if not p.is_file():
            raise ModelFileError(f"model file {p} does not exist")
    try:
        card = json.loads(card_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"model card {card_path} is not valid JSON: {exc}") from exc
    if not isinstance(card, dict) or card.get("format") != CARD_FORMAT:
        raise ModelFileError(f"model card {card_path} is not a {CARD_FORMAT} card")
    if _sha256(weights) != card.get("sha256"):
        raise ModelFileError(f"{weights} does not match the sha256 in its card: corrupted or replaced")
    try:
        config = PolicyConfig.model_validate(card["config"])
        policy = TwoGNNPolicy(config)
        policy.load_state_dict(load_file(str(weights)), strict=True)
    except (KeyError, ValueError, RuntimeError, SafetensorError) as exc:
        raise ModelFileError(f"{weights} does not fit the architecture in its card: {exc}") from exc
    policy.eval()
    for p in policy.parameters():
        p.requires_grad_(False)
    return LoadedModel(policy, card)


def default_model_exists() -> bool:
    return DEFAULT_MODEL.is_file() and DEFAULT_MODEL.with_suffix(".json").is_file()


def record_metrics(path: str | Path | None, name: str, metrics: Any) -> Path:
    """Store evaluation results in a model's card under ``metrics[name]`` (the weights are untouched)."""
    _, card_path = model_files(path or DEFAULT_MODEL)
    card = json.loads(card_path.read_text())
    card.setdefault("metrics", {})[name] = metrics
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    return card_path
