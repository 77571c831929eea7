"""A synchronous client for the planner service (zenoh and pickgraph.proto only: imports fast).

    with PickgraphClient() as client:
        reply = client.decide(scene)            # a SceneGraph
        reply = client.decide(goal=goal_graph, current=frame)   # the one-shot form, frames allowed

Each request goes to one live instance, found through the instances' liveliness tokens, on that
instance's own key: the next one in turn (``balance="round_robin"``, the default), one drawn at
random with less weight the busier its load reports say it is (``"least_loaded"``), or the fleet's
shared key, where zenoh picks the same instance while it lives (``"shared"``: active/standby).
When the chosen instance vanishes, times out or refuses with ``overloaded``/``shutting_down``, the
client retries on another live instance by its own key. A session that has not yet learnt any
token asks the shared key.

A decision or a perception (they change nothing) that has no answer within the hedge delay — a few
times this client's median answer time — is sent to one more live instance too, and the first answer
wins (a "hedged request"): an instance cut off by a partition whose token is still listed costs
that delay, not the whole timeout. An instance that let a request go unanswered is left out of the
rotation until its token is declared again or SHUN_S has passed.
"""

from __future__ import annotations

import json
import math
import queue
import time
from pathlib import Path
from typing import Literal, TypeVar

import zenoh
from pydantic import BaseModel, ValidationError

from pickgraph.clients.query import Answer, Outcome, Query
from pickgraph.clients.rotation import Balance, Rotation
from pickgraph.proto import messages as m
from pickgraph.proto.errors import ProtocolError
from pickgraph.proto.frames import FrameWriter, RgbdFrame
from pickgraph.proto.transport import (
    DEFAULT_ENDPOINT,
    DEFAULT_FLEET,
    DEFAULT_NAMESPACE,
    FRAMES_ENCODING,
    JSON_ENCODING,
    Keys,
    session_entries,
    zenoh_reason,
)

R = TypeVar("R", bound=BaseModel)

RETRY_ELSEWHERE = frozenset({"overloaded", "shutting_down"})
HEDGED = frozenset({"decide", "perceive"})
"""Requests that may be sent to a second instance while the first is silent: they change nothing."""
_NO_REPLY_BACKOFF_S = 0.02


class PickgraphError(ProtocolError, RuntimeError):
    """The service refused a request (``code`` is one of pickgraph.proto.codes.ErrorCode), or the
    client's own: ``timeout`` (an instance took the request but its answer did not come within the
    timeout) or ``unavailable`` (no instance answered at all; the message says whether anything was
    reached: "nothing listens at ENDPOINTS", "no instance answers KEY", "cannot join ...")."""

    @staticmethod
    def of(reply: m.ErrorReply) -> PickgraphError:
        return PickgraphError(reply.code, reply.message, reply.field, reply.entity)


View = tuple[RgbdFrame, str | None, m.Pose | None]
"""One picture of a frame set: the frame, the name of the service's cell camera that took it (None:
the frame's own camera is sent), and for a wrist camera the world pose of its link."""


def _source(
    writer: FrameWriter, source: m.SceneGraph | RgbdFrame | list[View] | None
) -> m.SceneGraph | m.FrameHeader | m.FrameSet | None:
    """A request's scene source: graphs as they are, frames and views as headers of ``writer``'s blobs."""
    if isinstance(source, RgbdFrame):
        return writer.add(source)
    if isinstance(source, list):
        return m.FrameSet(frames=[writer.add(frame, name, pose) for frame, name, pose in source])
    return source


class PickgraphClient:
    """One zenoh session to a fleet of planner instances; close it (or use ``with``)."""

    def __init__(
        self,
        *,
        fleet: str = DEFAULT_FLEET,
        namespace: str = DEFAULT_NAMESPACE,
        instance: str | None = None,
        mode: str | None = None,
        connect: list[str] | None = None,
        listen: list[str] | None = None,
        zenoh_config: str | Path | None = None,
        timeout: float = 2.0,
        retries: int = 2,
        wait: float = 2.0,
        balance: Balance = "round_robin",
        hedge: bool = True,
    ):
        """``instance`` pins every request to one instance (no failover). ``timeout`` bounds one
        attempt, ``retries`` the attempts after a timeout, ``wait`` how long to wait for an instance
        to appear when none answers. ``balance`` picks the instance of each other request, ``hedge``
        lets a decision or perception that waits past the hedge delay go to a second instance too
        (module docstring). Without ``zenoh_config`` the client is a peer that connects to the embedded
        default (tcp/127.0.0.1:7447) with multicast scouting off."""
        if not (isinstance(timeout, int | float) and math.isfinite(timeout) and timeout > 0):
            raise ValueError(f"timeout must be a positive number of seconds, not {timeout!r}")
        self.keys = Keys(namespace, fleet)
        self.instance = instance
        self.timeout = timeout
        self.retries = retries
        self.wait = wait
        self.rotation = Rotation(balance)
        self.balance = balance
        self.hedge = hedge
        self._config = self._zenoh_config(mode, connect, listen, zenoh_config)
        self._session: zenoh.Session | None = None
        self._watcher: zenoh.Subscriber | None = None  # type: ignore[name-defined]
        self._load_watcher: zenoh.Subscriber | None = None  # type: ignore[name-defined]
        self._last_replier: str | None = None
        self._shared_replier: str | None = None
        """Who answered the shared key last: where zenoh routes it while that instance lives."""

    @staticmethod
    def _zenoh_config(
        mode: str | None, connect: list[str] | None, listen: list[str] | None, path: str | Path | None
    ) -> zenoh.Config:
        config = zenoh.Config.from_file(str(path)) if path is not None else zenoh.Config()
        if path is None:
            connect = connect if connect is not None else [DEFAULT_ENDPOINT]
            # A peer listens only on loopback unless told otherwise (zenoh's default is every interface).
            if listen is None and (mode or "peer") == "peer":
                listen = ["tcp/127.0.0.1:0"]
        for key, value in session_entries(mode, listen, connect, defaults=path is None).items():
            config.insert_json5(key, value)
        return config

    # Lifecycle ------------------------------------------------------------------------------------

    def open(self) -> PickgraphClient:
        if self._session is None:
            try:
                self._session = zenoh.open(self._config)
            except zenoh.ZError as exc:  # client mode: no router at any endpoint, or a refused handshake
                raise PickgraphError(
                    "unavailable", f"cannot join the zenoh network at {self.endpoints()}: {zenoh_reason(exc)}"
                ) from None
            try:
                self._watcher = self._session.liveliness().declare_subscriber(
                    self.keys.alive_pattern, self._on_liveliness, history=True
                )
                if self.balance == "least_loaded":  # only then: each report reaches every subscriber
                    self._load_watcher = self._session.declare_subscriber(
                        f"{self.keys.prefix}/*/load", self._on_load
                    )
            except BaseException:
                self.close()
                raise
        return self

    def close(self) -> None:
        if self._session is not None:
            for watcher in (self._watcher, self._load_watcher):
                if watcher is not None:
                    watcher.undeclare()
            self._watcher = self._load_watcher = None
            self._session.close()
            self._session = None

    def endpoints(self) -> str:
        """Where this client connects, for messages: its connect endpoints, or "scouting"."""
        value = json.loads(self._config.get_json("connect/endpoints"))
        if isinstance(value, dict):  # one list per mode
            value = [e for endpoints in value.values() for e in endpoints]
        return ", ".join(value) or "no endpoint (scouting)"

    def __enter__(self) -> PickgraphClient:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        name = self.keys.instance_of_alive(str(sample.key_expr))
        if name is None:
            return
        self.rotation.saw_token(name, alive=sample.kind != zenoh.SampleKind.DELETE)

    def _on_load(self, sample: zenoh.Sample) -> None:
        """A load report (``{"queued": N, "busy": F, "interval_ms": T, ...}``); a malformed one is ignored."""
        key = str(sample.key_expr)
        # <prefix>/<instance>/load: named as its liveliness key would be, with the same checks.
        name = (
            self.keys.instance_of_alive(key.removesuffix("/load") + "/alive")
            if key.endswith("/load")
            else None
        )
        try:
            fields = json.loads(sample.payload.to_bytes())
            load = float(fields["queued"]) + float(fields["busy"])
            interval_s = float(fields["interval_ms"]) / 1e3
        except (ValueError, KeyError, TypeError):
            return
        if name is not None:
            self.rotation.saw_load(name, load, interval_s)

    def connected(self) -> bool:
        """Whether the session reached any zenoh peer or router (a peer whose connect endpoints have
        nothing listening opens anyway, alone)."""
        session = self._session
        if session is None:
            return False
        return any(True for _ in session.info.peers_zid()) or any(True for _ in session.info.routers_zid())

    def nobody(self, what: str) -> PickgraphError:
        """The ``unavailable`` error for ``what`` found no answer: nothing reached at all, or a
        network reached on which nobody answers."""
        if not self.connected():
            return PickgraphError(
                "unavailable",
                f"nothing listens at {self.endpoints()}: no zenoh peer or router reached "
                "(is the service or router started there?)",
            )
        return PickgraphError("unavailable", f"{what} (via {self.endpoints()})")

    def instances(self) -> list[str]:
        """The instances of the fleet that are alive now (by their liveliness tokens)."""
        return self.rotation.instances()

    def discover(self, timeout: float = 2.0) -> list[str]:
        """The live instances as the connected network knows them: a liveliness query, which ends
        when every peer has answered (``instances`` may still be filling in on a new session)."""
        if self._session is None:
            raise RuntimeError("the client is not open: use `with PickgraphClient() as client:`")
        names = set()
        for reply in self._session.liveliness().get(self.keys.alive_pattern, timeout=timeout):
            if reply.ok is not None and (name := self.keys.instance_of_alive(str(reply.ok.key_expr))):
                names.add(name)
        return sorted(names)

    # Requests ---------------------------------------------------------------------------------------

    def decide(
        self,
        scene: m.SceneGraph | None = None,
        *,
        goal: m.SceneGraph | RgbdFrame | list[View] | None = None,
        current: m.SceneGraph | RgbdFrame | list[View] | None = None,
        guard: bool | None = None,
        scores: bool = True,
        set_aside: bool = True,
        avoid: list[m.AvoidMove] | None = None,
        build_order: Literal["policy", "low_first"] = "policy",
        clear_for: list[str] | None = None,
        request_id: str | None = None,
    ) -> m.DecideReply:
        """Which object to pick and where to put it: ``scene`` alone, or ``goal`` with ``current``.
        ``set_aside`` false: a client that only places gets ``deadlock`` where a set-aside is needed;
        ``avoid``: moves the cell cannot carry out (their motion was refused), which the guard avoids;
        ``build_order`` ``low_first``: of the good placements, one into the lowest goal; ``clear_for``:
        cubes the cell cleared the way for (set aside when every other move is avoided).
        ``goal`` and ``current`` may each be a scene graph, a frame, or several views of one instant."""
        writer = FrameWriter()
        sources = [_source(writer, s) for s in (goal, current)]
        request = m.DecideRequest(
            scene=scene,
            goal=sources[0],
            current=sources[1],
            options=m.DecideOptions(
                guard=guard,
                scores=scores,
                set_aside=set_aside,
                avoid=avoid or [],
                build_order=build_order,
                clear_for=clear_for or [],
            ),
            request_id=request_id,
        )
        if any(isinstance(s, RgbdFrame | list) for s in (goal, current)):
            return self._call("decide", writer.encode(request), FRAMES_ENCODING, m.DecideReply)
        return self._call("decide", request.model_dump_json().encode(), JSON_ENCODING, m.DecideReply)

    def perceive(self, frame: RgbdFrame, request_id: str | None = None) -> m.PerceiveReply:
        """The scene graph the service's perception plugin sees in ``frame``."""
        writer = FrameWriter()
        request = m.PerceiveRequest(frame=writer.add(frame), request_id=request_id)
        return self._call("perceive", writer.encode(request), FRAMES_ENCODING, m.PerceiveReply)

    def perceive_views(self, views: list[View], request_id: str | None = None) -> m.PerceiveReply:
        """One scene graph fused from several views of one instant; ``views`` in the reply says which
        views saw each cube."""
        writer = FrameWriter()
        request = m.PerceiveRequest(frames=_source(writer, views), request_id=request_id)
        return self._call("perceive", writer.encode(request), FRAMES_ENCODING, m.PerceiveReply)

    def push_model(self, path: str | Path, instance: str) -> m.ModelReply:
        """Give ``instance`` the model at ``path`` (weights and card, see ``proto.messages.model_files``);
        it answers once the model is checked, loaded and swapped in."""
        weights, card = m.model_files(path)
        try:
            card_fields = json.loads(card.read_text())
            data = weights.read_bytes()
        except (OSError, ValueError) as exc:
            raise PickgraphError("invalid_request", f"cannot read the model at {path}: {exc}") from None
        if len(data) > m.MAX_MODEL_BYTES:  # the service's transport would drop it unanswered
            message = f"the model has {len(data)} bytes; the limit is {m.MAX_MODEL_BYTES}"
            raise PickgraphError("payload_too_large", message, "weights")
        writer = FrameWriter()
        push = m.ModelPush(card=card_fields, weights=writer.add_bytes(data))
        return self._call("model", writer.encode(push), FRAMES_ENCODING, m.ModelReply, pinned=instance)

    def rollback_model(self, instance: str) -> m.ModelReply:
        """Send ``instance`` back to the model it served before the current one."""
        request = m.ModelRollback().model_dump_json().encode()
        return self._call("model", request, JSON_ENCODING, m.ModelReply, pinned=instance)

    def info(self, instance: str | None = None) -> m.InfoReply:
        """An instance's state and statistics (``instance``, else the pinned one, else any live one)."""
        target = instance or self.instance or self._any_instance()
        return self._call("info", b"", JSON_ENCODING, m.InfoReply, pinned=target)

    def _any_instance(self) -> str:
        give_up = time.monotonic() + self.wait
        while True:
            live = self.instances()
            if self._last_replier in live:
                return self._last_replier  # type: ignore[return-value]
            if live:
                return live[0]
            if time.monotonic() >= give_up:
                raise self.nobody(f"no live instance in fleet {self.keys.fleet!r}")
            time.sleep(_NO_REPLY_BACKOFF_S)

    def load_of(self, instance: str) -> float | None:
        """The instance's last reported load (queued requests + busy fraction), None when unknown or
        stale; only a ``least_loaded`` client hears reports."""
        return self.rotation.load_of(instance)

    def hedge_delay(self) -> float:
        """How long a decision or perception waits for its instance before asking another too."""
        return self.rotation.hedge_delay(self.timeout)

    def _call(
        self, endpoint: str, payload: bytes, encoding: str, reply_model: type[R], pinned: str | None = None
    ) -> R:
        session = self._session
        if session is None:
            raise RuntimeError("the client is not open: use `with PickgraphClient() as client:`")
        pinned = pinned or self.instance
        give_up = time.monotonic() + self.wait
        suspects: set[str] = set()
        timeouts = 0
        while True:
            target = pinned or self.rotation.choose(suspects)
            key = self.keys.instance(target, endpoint) if target else self.keys.shared(endpoint)
            hedge = self.hedge and pinned is None and endpoint in HEDGED
            answer = self._ask(session, endpoint, payload, encoding, target, suspects if hedge else None)
            if answer.outcome is Outcome.OK:
                try:
                    reply = reply_model.model_validate_json(answer.body)
                except ValidationError as exc:
                    raise PickgraphError(
                        "invalid_request", f"the service's reply does not parse: {exc}"
                    ) from None
                self._last_replier = getattr(reply, "instance", answer.target)
                if target is None:
                    self._shared_replier = self._last_replier
                return reply
            if answer.outcome is Outcome.REFUSED:
                error = m.ErrorReply.model_validate_json(answer.body)
                if error.code not in RETRY_ELSEWHERE or pinned:
                    raise PickgraphError.of(error)
                suspects.add(error.instance or answer.target or "")
                if not self.rotation.choose(suspects):
                    raise PickgraphError.of(error)
                continue
            if answer.outcome is Outcome.TIMEOUT:
                timeouts += 1
                if timeouts > self.retries:
                    raise self._too_late(key, timeouts)
            # Timeout or no reply: the target (or whoever answered the shared key last) is suspect.
            suspect = target or self._shared_replier
            if suspect is not None and suspect not in suspects:
                suspects.add(suspect)
                continue
            if time.monotonic() >= give_up:
                # An instance that took the request and was slow is not an absent one.
                raise self._too_late(key, timeouts) if timeouts else self.nobody(f"no instance answers {key}")
            suspects.clear()  # everyone was tried: start again from the shared key
            time.sleep(_NO_REPLY_BACKOFF_S)

    def _too_late(self, key: str, attempts: int) -> PickgraphError:
        tries = f"{attempts} attempt{'' if attempts == 1 else 's'}"
        return PickgraphError(
            "timeout", f"an instance took {key} but did not answer within {self.timeout} s ({tries})"
        )

    def _ask(
        self,
        session: zenoh.Session,
        endpoint: str,
        payload: bytes,
        encoding: str,
        target: str | None,
        suspects: set[str] | None,
    ) -> Answer:
        """One attempt: the query to ``target`` (None: the shared key), and — when ``suspects`` is
        given and no answer came within the hedge delay — the same query to one more live instance
        not among them; the first answer or refusal wins. An instance that stayed silent while
        another answered is shunned (module docstring)."""
        answers: queue.SimpleQueue[Answer] = queue.SimpleQueue()
        cancel = zenoh.CancellationToken()
        reached = target or self._shared_replier  # whom the first query most likely reached
        asked = [reached]
        self._send(session, endpoint, payload, encoding, target, Query(answers, cancel))
        started = time.monotonic()
        hedge_at = started + self.hedge_delay() if suspects is not None else math.inf
        last = Answer(Outcome.NO_REPLY, b"", target)
        open_queries = 1
        try:
            while open_queries:
                wait = self.timeout if math.isinf(hedge_at) else max(0.0, hedge_at - time.monotonic())
                try:
                    answer = answers.get(timeout=wait)
                except queue.Empty:
                    if math.isinf(hedge_at):
                        break  # zenoh ends every query by its timeout: not reached, kept as a bound
                    hedge_at = math.inf
                    assert suspects is not None
                    other = self.rotation.choose(suspects | {name for name in asked if name})
                    if other is not None and other not in asked:
                        asked.append(other)
                        open_queries += 1
                        self._send(session, endpoint, payload, encoding, other, Query(answers, cancel))
                    continue
                if answer.outcome in (Outcome.OK, Outcome.REFUSED):
                    if answer.outcome is Outcome.OK:
                        self.rotation.answered_in(time.monotonic() - started)
                    first_answered = answer.target == target  # else the hedge, asked second
                    if not first_answered and reached is not None:
                        self.rotation.shun(reached)
                    return answer
                open_queries -= 1
                last = answer
        finally:
            cancel.cancel()  # the slower query, if any: its instance's reply is not waited for
        if reached is not None:  # no answer from anyone asked
            self.rotation.shun(reached)
        return last

    def _send(
        self,
        session: zenoh.Session,
        endpoint: str,
        payload: bytes,
        encoding: str,
        target: str | None,
        query: Query,
    ) -> None:
        key = self.keys.instance(target, endpoint) if target else self.keys.shared(endpoint)
        counted = target if self.balance == "least_loaded" else None  # under way there meanwhile
        if counted is not None:
            self.rotation.started(counted)
        on_end = self.rotation.finished if counted is not None else None
        query.send(session, key, payload, encoding, self.timeout, target, on_end)
