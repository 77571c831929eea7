"""Check an installed perception, motion or cell plugin against pickgraph's plugin contract.

``pickgraph plugin check KIND NAME`` (``command``) loads the plugin the way pickgraph does (its
entry point, through ``pickgraph.plugins.registry``, with the cell description and the model's
types), calls it on scenes whose truth it knows, and prints one row per check: PASS, FAIL or SKIP
(an optional capability not offered), with a detail. The contract is ``pickgraph/proto/plugins.py``;
docs/plugins.md walks through one plugin of each kind. The checks of each kind: ``perception``,
``motion``, ``cells``; the run and its report: ``runner``, ``report``.

From pytest, in a plugin's own package::

    from pickgraph.plugin_check import check_plugin

    def test_my_plugin_keeps_the_contract():
        check_plugin("motion", "gantry").assert_ok()  # AssertionError with the table
"""

from pickgraph.plugin_check.report import Check, CheckReport, SetUpError
from pickgraph.plugin_check.runner import DEFAULT_TYPES, KINDS, check_plugin

__all__ = ["DEFAULT_TYPES", "KINDS", "Check", "CheckReport", "SetUpError", "check_plugin"]
