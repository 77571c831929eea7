"""The one base of every pydantic model of the protocol and of the cell description."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict

PROTOCOL: Literal["pickgraph/1"] = "pickgraph/1"


class WireModel(BaseModel):
    """A model that refuses unknown fields (a typo is an error, never a silently ignored setting)."""

    model_config = ConfigDict(extra="forbid")


class WireMessage(WireModel):
    """A top-level message: it carries ``protocol: "pickgraph/1"``."""

    protocol: Literal["pickgraph/1"] = PROTOCOL
