"""The zenoh side of the service: the one module that sees zenoh's types.

It opens the session (with zenoh's own message-size bound from the settings), declares a queryable
per endpoint (the instance's key, and the fleet's shared key for shared endpoints), turns every
query into a service.jobs.Job and hands it to the endpoint's handler; the liveliness token comes
last, so a client that sees it finds every queryable already there. ``publisher`` declares a put
key (the load report).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import zenoh

from pickgraph.proto.transport import (
    DEFAULT_ENDPOINT,
    JSON_ENCODING,
    SHARED_ENDPOINTS,
    lease_entries,
    session_entries,
)
from pickgraph.service.jobs import Job
from pickgraph.service.settings import TRANSPORT_MAX_MESSAGE_BYTES, ServiceSettings

log = logging.getLogger("pickgraph.service")

Handler = Callable[[Job], None]


def zenoh_config(settings: ServiceSettings) -> zenoh.Config:
    """The session's config: the settings' file (passed through) or the embedded default, then
    what the flags set, and always zenoh's message-size bound."""
    from_file = settings.zenoh_config is not None
    config = zenoh.Config.from_file(str(settings.zenoh_config)) if from_file else zenoh.Config()
    listen = settings.listen
    if listen is None and not from_file and settings.mode in (None, "peer", "router"):
        listen = (DEFAULT_ENDPOINT,)  # a client-mode session listens on nothing
    entries = session_entries(
        settings.mode,
        list(listen) if listen is not None else None,
        list(settings.connect) if settings.connect is not None else None,
        defaults=not from_file,
    )
    if settings.lease_ms is not None:
        entries |= lease_entries(settings.lease_ms)
    entries["transport/link/rx/max_message_size"] = str(TRANSPORT_MAX_MESSAGE_BYTES)
    for key, value in entries.items():
        config.insert_json5(key, value)
    return config


def _job_of(endpoint: str, declared_key: str, query: zenoh.Query) -> Job:
    payload = query.payload
    attachment = query.attachment

    def read_payload() -> bytes:
        return payload.to_bytes() if payload is not None else b""

    def reply(body: bytes, *, error: bool = False, encoding: str = JSON_ENCODING) -> None:
        try:
            if error:
                query.reply_err(body, encoding=zenoh.Encoding(encoding))
            else:
                query.reply(declared_key, body, encoding=zenoh.Encoding(encoding))
        except Exception:  # the querier is gone or the session closing: nobody to tell
            log.debug("reply on %s failed", declared_key, exc_info=True)
        finally:
            query.drop()

    return Job(
        endpoint=endpoint,
        key=str(query.key_expr),
        declared_key=declared_key,
        encoding=str(query.encoding),
        size=len(payload) if payload is not None else 0,
        read_payload=read_payload,
        attachment=attachment.to_bytes() if attachment is not None else None,
        reply=reply,
    )


class ZenohTransport:
    """One zenoh session serving one instance's endpoints; ``close()`` undeclares and closes."""

    def __init__(self, settings: ServiceSettings, handlers: dict[str, Handler]):
        self.settings = settings
        self._session = zenoh.open(zenoh_config(settings))
        self._declared: list[Any] = []
        try:
            keys = settings.keys
            for endpoint, handler in handlers.items():
                self._declare(endpoint, keys.instance(settings.instance, endpoint), handler)
                if endpoint in SHARED_ENDPOINTS:
                    self._declare(endpoint, keys.shared(endpoint), handler)
            self._declared.append(self._session.liveliness().declare_token(keys.alive(settings.instance)))
        except BaseException:
            self.close()
            raise

    def _declare(self, endpoint: str, key: str, handler: Handler) -> None:
        def on_query(query: zenoh.Query) -> None:
            handler(_job_of(endpoint, key, query))

        self._declared.append(self._session.declare_queryable(key, on_query, complete=True))

    def publisher(self, key: str) -> Callable[[bytes], None]:
        """A put on ``key`` (JSON), undeclared with the queryables; best effort: a report that is late
        is worth less than the next one, so it is dropped rather than queued when the link is full."""
        publisher = self._session.declare_publisher(
            key, encoding=zenoh.Encoding(JSON_ENCODING), congestion_control=zenoh.CongestionControl.DROP
        )
        self._declared.append(publisher)
        return lambda payload: publisher.put(payload)

    def stop_answering(self) -> None:
        """Undeclare the token and the queryables: no new request arrives after this."""
        for declared in reversed(self._declared):
            try:
                declared.undeclare()
            except Exception:  # already gone with a closing session
                log.debug("undeclare failed", exc_info=True)
        self._declared.clear()

    def close(self) -> None:
        self.stop_answering()
        self._session.close()
