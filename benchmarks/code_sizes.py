"""The code's size limits (issue 23): modules over 500 lines, functions over 80, and names starting
with ``_`` imported from the policy core outside it. Prints each offender, then the counts.

    .venv/bin/python benchmarks/code_sizes.py
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pickgraph", "cmdline", "policy", "service", "plugins", "proto", "clients")
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 80


def main() -> None:
    modules, functions, private = [], [], []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            source = path.read_text()
            name = path.relative_to(ROOT)
            if (lines := len(source.splitlines())) > MAX_MODULE_LINES:
                modules.append(f"{name}: {lines} lines")
            for node in ast.walk(ast.parse(source)):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    length = (node.end_lineno or node.lineno) - node.lineno + 1
                    if length > MAX_FUNCTION_LINES:
                        functions.append(f"{name}:{node.lineno} {node.name}: {length} lines")
                if (
                    package != "policy"
                    and isinstance(node, ast.ImportFrom)
                    and "policy" in (node.module or "")
                ):
                    private += [
                        f"{name}: {node.module}.{a.name}" for a in node.names if a.name.startswith("_")
                    ]
    for line in (*modules, *functions, *private):
        print(line)
    print(
        f"modules over {MAX_MODULE_LINES} lines: {len(modules)}; functions over {MAX_FUNCTION_LINES}: "
        f"{len(functions)}; private policy names imported outside it: {len(private)}"
    )


if __name__ == "__main__":
    main()
