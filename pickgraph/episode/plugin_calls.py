"""Guarded plugin calls: a plugin's bug (an exception other than a motion refusal, a wrong return
type, a call over its time budget) becomes one ``PluginFailure`` naming the plugin and the call."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, TypeVar, get_args

from pickgraph.proto.errors import CodedError
from pickgraph.proto.motion import FailureCode, MotionRefusal

BUDGET_S = {"perceive": 10.0, "plan": 30.0, "execute": 300.0, "observe": 30.0, "reset": 300.0}
"""The longest a plugin call may take before it counts as a failure (seconds; others: 60)."""


class PluginFailure(Exception):
    """A plugin did something its contract does not allow: ``kind`` ``name``'s ``call`` and why."""

    def __init__(self, kind: str, name: str, call: str, cause: str) -> None:
        super().__init__(f"{kind} {name!r}: {call}() {cause}")
        self.kind, self.name, self.call = kind, name, call


T = TypeVar("T")


def is_refusal(exc: BaseException) -> bool:
    """A ``MotionRefusal``, or (the contract of earlier releases, still kept) any ``CodedError``
    whose ``code`` is a ``FailureCode``; an exception that merely has a ``code`` attribute is not."""
    return isinstance(exc, MotionRefusal) or (
        isinstance(exc, CodedError) and exc.code in get_args(FailureCode)
    )


def guarded(kind: str, name: str, call: str, method: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """``method(*args, **kwargs)`` of plugin ``kind`` ``name``, its bugs as ``PluginFailure``:
    anything it raises but a motion refusal, a wrong return type (the registry's check), and a
    call over ``BUDGET_S`` for ``call``."""
    from pickgraph.plugins.registry import PluginError

    start = time.perf_counter()
    try:
        result = method(*args, **kwargs)
    except PluginError as exc:  # the registry's return-type check: its message names the plugin
        raise PluginFailure(kind, name, call, str(exc).split(": ", 1)[-1].split("() ", 1)[-1]) from exc
    except Exception as exc:
        if kind == "motion" and is_refusal(exc):
            raise
        raise PluginFailure(kind, name, call, f"raised {type(exc).__name__}: {exc}") from exc
    took, budget = time.perf_counter() - start, BUDGET_S.get(call, 60.0)
    if took > budget:
        raise PluginFailure(kind, name, call, f"took {took:.1f} s, over its budget of {budget:.0f} s")
    return result
