"""Write the JSON Schema of every wire message to proto/schemas/.

Run ``python -m pickgraph.proto.export_schemas``; the files are committed, and tests/proto/test_proto.py fails
when they drift from the models.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from pickgraph.proto import cell, messages, motion

MESSAGES = (*messages.MESSAGES, *motion.MESSAGES, cell.CellDescription)
"""The wire messages, and the cell description users write (``pickgraph.proto.cell``)."""

SCHEMA_DIR = Path(__file__).resolve().parent / "schemas"


def schemas() -> dict[str, str]:
    """File name -> file text, for every message."""
    return {
        f"{model.__name__}.json": json.dumps(model.model_json_schema(), indent=2, sort_keys=True) + "\n"
        for model in MESSAGES
    }


def main() -> int:
    SCHEMA_DIR.mkdir(exist_ok=True)
    for name, text in schemas().items():
        (SCHEMA_DIR / name).write_text(text)
    print(f"wrote {len(MESSAGES)} schemas to {SCHEMA_DIR}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
