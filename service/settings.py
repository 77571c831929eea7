"""What one service instance is configured with: the one definition of every ``pickgraph serve``
setting, its default and its help (the CLI flags are built from these fields, see pickgraph.cmdline.flags)."""

from __future__ import annotations

import os
import re
import socket
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from pickgraph.proto import messages as m
from pickgraph.proto.transport import DEFAULT_ENDPOINT, DEFAULT_FLEET, DEFAULT_NAMESPACE, Keys, check_chunk

FRAME_HEADER_SLACK_BYTES = 1 << 16
"""Room above the largest endpoint limit for a frames payload's header and zenoh's own framing."""
TRANSPORT_MAX_MESSAGE_BYTES = max(m.MAX_FRAMES_BYTES, m.MAX_MODEL_BYTES) + FRAME_HEADER_SLACK_BYTES
"""Zenoh's ``transport/link/rx/max_message_size``: a larger message is dropped while it arrives
(never buffered whole; its sender gets no reply). Smaller ones over an endpoint's own limit are
answered ``payload_too_large`` before their payload is copied out of zenoh."""


def default_instance_name() -> str:
    """``<host>-<pid>``: unique on a machine and readable in ``info``."""
    return re.sub(r"[^A-Za-z0-9_.\-]", "-", f"{socket.gethostname()}-{os.getpid()}")


class ServiceSettings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    namespace: str = Field(DEFAULT_NAMESPACE, description="first key chunk(s)")
    fleet: str = Field(DEFAULT_FLEET, description="fleet name: instances that share keys")
    instance: str = Field(
        default_factory=default_instance_name, description="this instance's name (default <host>-<pid>)"
    )
    mode: Literal["peer", "client", "router"] | None = Field(
        None, description="zenoh mode (default peer, or the config file's)"
    )
    listen: tuple[str, ...] | None = Field(
        None, description=f"zenoh endpoint to listen on, repeatable (default {DEFAULT_ENDPOINT})"
    )
    connect: tuple[str, ...] | None = Field(None, description="zenoh endpoint to connect to, repeatable")
    zenoh_config: Path | None = Field(
        None, description="zenoh JSON5 config, passed through (TLS, authentication, access control)"
    )
    lease_ms: int | None = Field(
        None,
        gt=0,
        description="zenoh lease: a hung instance is dropped by its peers after this long (zenoh "
        "default 10000); it is this side's lease that counts, a hung process cannot renew it",
    )
    max_batch: int = Field(32, ge=1, description="decide requests per forward pass")
    batch_wait_ms: float = Field(
        1.0, ge=0, description="how long a batch may wait for more requests once they arrive concurrently"
    )
    queue_size: int = Field(256, ge=1, description="waiting decide requests before 'overloaded'")
    perceive_queue_size: int = Field(16, ge=1, description="waiting frame requests before 'overloaded'")
    accept_models: bool = Field(
        False, description="take new models pushed over zenoh (pickgraph rollout); off: refuse them"
    )
    model_store: Path | None = Field(
        None,
        description="directory that keeps the pushed models: a restarted instance comes back with its "
        "last one, and rollout --rollback finds the one before",
    )
    threads: int = Field(1, ge=1, description="torch and BLAS threads of the planner")
    metrics_port: int | None = Field(
        None, ge=0, le=65535, description="serve Prometheus metrics over HTTP on this port (0: any free one)"
    )
    metrics_host: str = Field("127.0.0.1", description="address the metrics HTTP server binds")

    @field_validator("namespace")
    @classmethod
    def _key_chunks(cls, value: str) -> str:
        Keys(value)  # every part one plain key chunk
        return value

    @field_validator("fleet", "instance")
    @classmethod
    def _one_chunk(cls, value: str, info) -> str:  # type: ignore[no-untyped-def]
        return check_chunk(value, info.field_name)

    @property
    def keys(self) -> Keys:
        return Keys(self.namespace, self.fleet)
