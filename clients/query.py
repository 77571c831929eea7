"""One zenoh get of a client's request, delivered as an ``Answer`` on a queue: the first reply, or
at the query's end without any, NO_REPLY. Several gets of one request (a hedged one) share the queue
and a cancellation token."""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

import zenoh

from pickgraph.proto.transport import deadline_attachment


@dataclass(frozen=True)
class Answer:
    """How one query ended, its reply's body (empty for TIMEOUT and NO_REPLY), and whom it asked
    (None: the shared key)."""

    outcome: Outcome
    body: bytes
    target: str | None


class Outcome(Enum):
    """How one query ended."""

    OK = "ok"  # a reply: the body is the answer
    REFUSED = "refused"  # the service's ErrorReply (JSON body)
    TIMEOUT = "timeout"  # zenoh's own error reply "Timeout": a queryable took it, no answer in time
    NO_REPLY = "no_reply"  # no reply at all: nobody declares the key (or access control denies it)


@dataclass(frozen=True)
class Query:
    """Where the gets of one request put their answers, and the token that cancels those still open."""

    answers: queue.SimpleQueue[Answer]
    cancel: zenoh.CancellationToken

    def send(
        self,
        session: zenoh.Session,
        key: str,
        payload: bytes,
        encoding: str,
        timeout: float,
        target: str | None,
        on_end: Callable[[str], None] | None = None,
    ) -> None:
        """Start one get on ``key`` (``target``: the instance it names, None for the shared key);
        ``on_end(target)`` runs when zenoh ends it, whatever the outcome."""
        done = threading.Event()

        def on_reply(reply: zenoh.Reply) -> None:
            if done.is_set():
                return
            done.set()
            if reply.ok is not None:
                self.answers.put(Answer(Outcome.OK, reply.ok.payload.to_bytes(), target))
                return
            assert reply.err is not None  # a reply is either ok or err
            body = reply.err.payload.to_bytes()
            # The service refuses with an ErrorReply (JSON); zenoh's own error reply is b"Timeout".
            outcome = Outcome.REFUSED if body.startswith(b"{") else Outcome.TIMEOUT
            self.answers.put(Answer(outcome, body if outcome is Outcome.REFUSED else b"", target))

        def on_drop() -> None:
            if on_end is not None and target is not None:
                on_end(target)
            if not done.is_set():
                done.set()
                self.answers.put(Answer(Outcome.NO_REPLY, b"", target))

        # One instance answers and the first reply is the answer: no consolidation, so zenoh hands it
        # over as it arrives rather than after the query's end.
        session.get(
            key,
            # Run on zenoh's own thread: they only hand the reply over, and a hop to another thread
            # would cost each request about a millisecond here.
            zenoh.handlers.Callback(on_reply, on_drop, indirect=False),
            payload=payload,
            encoding=zenoh.Encoding(encoding),
            attachment=deadline_attachment(timeout),  # the service drops work we stopped waiting for
            timeout=timeout,
            consolidation=zenoh.ConsolidationMode.NONE,
            cancellation_token=self.cancel,
        )
