"""The template's plugins keep pickgraph's plugin contract: ``pytest tests`` once the package is installed.

``check_plugin`` loads each plugin by its entry point, as pickgraph does, and runs the checks of
``pickgraph plugin check``; ``assert_ok`` fails with their table.
"""

from __future__ import annotations

import pytest

from pickgraph.plugin_check import check_plugin


@pytest.mark.parametrize(("kind", "name"), [("perception", "blobs"), ("motion", "gantry"), ("sim", "gantry")])
def test_the_plugin_keeps_the_contract(kind: str, name: str) -> None:
    check_plugin(kind, name).assert_ok()


def test_a_slower_gantry_keeps_it_too() -> None:
    check_plugin("motion", "gantry", options={"max_speed": 0.2, "max_acceleration": 0.5}).assert_ok()
