"""The rows of a plugin check: how a check runs, what it records, how the report reads."""

from __future__ import annotations

import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, TypeVar, cast

from pickgraph.plugins import registry

Status = Literal["PASS", "FAIL", "SKIP"]
T = TypeVar("T")


@dataclass(frozen=True)
class Check:
    """One row of a report: what was checked, its result and what was seen."""

    name: str
    status: Status
    detail: str = ""


@dataclass
class CheckReport:
    """The rows of one plugin's check; ``ok`` when none failed."""

    kind: str
    name: str
    checks: list[Check] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return bool(self.checks) and not self.failed

    @property
    def failed(self) -> list[Check]:
        return [c for c in self.checks if c.status == "FAIL"]

    def table(self) -> str:
        """The report as a table, one row per check, and a count."""
        width = max([len("check"), *(len(c.name) for c in self.checks)])
        lines = [f"{self.kind} plugin {self.name!r}", f"{'check':<{width}}  result  detail"]
        lines += [f"{c.name:<{width}}  {c.status:<6}  {c.detail}" for c in self.checks]
        counts = {s: sum(c.status == s for c in self.checks) for s in ("PASS", "FAIL", "SKIP")}
        lines.append(
            f"{len(self.checks)} check{'' if len(self.checks) == 1 else 's'}: {counts['PASS']} passed, "
            f"{counts['FAIL']} failed, {counts['SKIP']} skipped"
        )
        return "\n".join(lines)

    def assert_ok(self) -> None:
        """Raise AssertionError with the table when a check failed."""
        if not self.ok:
            raise AssertionError(f"the plugin does not keep the contract:\n{self.table()}")


class SetUpError(ValueError):
    """A mistake in what was asked (an unknown kind, a plugin that is not installed, an option
    that is not KEY=VALUE): nothing was checked. ``pickgraph plugin check`` exits 2 on it."""


class Failed(Exception):
    """An expectation the plugin did not meet; the message is the row's detail."""


class Stop(Exception):
    """A check that later ones need failed: the run ends there."""


def raised(exc: BaseException) -> str:
    """A plugin's exception as a row's detail: its type, message and where it was raised."""
    if isinstance(exc, registry.PluginError):  # a wrong return type: the registry's words
        return str(exc)
    frames = traceback.extract_tb(exc.__traceback__)
    where = f" (at {Path(frames[-1].filename).name}:{frames[-1].lineno})" if frames else ""
    return f"raised {type(exc).__name__}: {exc}{where}"


class Rows:
    """Runs checks into a report: an exception from the plugin is a FAIL row, never a traceback."""

    def __init__(self, report: CheckReport) -> None:
        self.report = report

    def add(self, name: str, status: Status, detail: str = "") -> None:
        self.report.checks.append(Check(name, status, detail[:400]))

    def attempt(self, name: str, run: Callable[[], tuple[T, str]]) -> tuple[bool, T | None]:
        """Whether ``run`` passed, and its value if it did."""
        try:
            value, detail = run()
        except (Failed, Stop) as failed:
            self.add(name, "FAIL", str(failed))
            return False, None
        except Exception as exc:  # the plugin's own fault, whatever it is
            self.add(name, "FAIL", raised(exc))
            return False, None
        self.add(name, "PASS", detail)
        return True, value

    def stopped(self, stop: Stop) -> None:
        self.add("(stopped)", "SKIP", f"the checks left need {str(stop)!r}")

    def check(self, name: str, run: Callable[[], tuple[T, str]]) -> T | None:
        """The value of ``run`` if it passed, else None (its row failed)."""
        return self.attempt(name, run)[1]

    def need(self, name: str, run: Callable[[], tuple[T, str]]) -> T:
        """Like ``check``, but a failure ends the run (``Stop``): later checks need the value."""
        ok, value = self.attempt(name, run)
        if not ok:
            raise Stop(name)
        return cast(T, value)
