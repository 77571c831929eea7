"""A ROS 2 node without ROS: one zenoh session that speaks rmw_zenoh's conventions (``rmw.py``).

    with RosNode("pickgraph_bridge", connect=["tcp/127.0.0.1:7447"]) as node:
        pub = node.publisher("~/decision", "pickgraph_msgs/msg/Decision")
        pub.publish(message)                       # a rosbags message of that type
        node.subscribe("/camera/image", "sensor_msgs/msg/Image", on_image)
        node.serve("~/memorise_goal", "std_srvs/srv/Trigger", handler)   # handler(request) -> response
        response = node.client("/other/service", "std_srvs/srv/Trigger").call(request)

Messages are the dataclasses of ``Interfaces`` (rosbags); every entity declares its liveliness token,
so the node and its endpoints show in ``ros2 node list``, ``ros2 topic list`` and ``ros2 service
list`` of rmw_zenoh nodes on the same zenoh network. Callbacks (subscriptions) run on zenoh's
threads and must return quickly; service handlers run on one thread per service. No zenoh object
leaves this module: callers see messages, bytes and ``MessageInfo``.
"""

from __future__ import annotations

import contextlib
import itertools
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from pickgraph.clients.ros2 import rmw
from pickgraph.clients.ros2.interfaces import DEFAULT_DISTRO, InterfaceError, Interfaces, interfaces
from pickgraph.proto.transport import session_entries

ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where rmw_zenoh's router (``ros2 run rmw_zenoh_cpp rmw_zenohd``) listens by default."""


class RosError(RuntimeError):
    """A service call that got no response, or a node used after it was closed."""


@dataclass(frozen=True)
class MessageInfo:
    """What came with a message or request: its attachment (all zero when it had none) and key."""

    sequence_number: int
    source_timestamp_ns: int
    source_gid: bytes
    key: str


def _info(attachment: Any, key: str) -> MessageInfo:
    if attachment is not None:
        try:
            a = rmw.Attachment.decode(attachment.to_bytes())
            return MessageInfo(a.sequence_number, a.source_timestamp_ns, a.source_gid, key)
        except rmw.RmwError:
            pass  # a plain zenoh sender: the message still counts
    return MessageInfo(0, 0, bytes(rmw.GID_SIZE), key)


def _complain(what: str, exc: BaseException) -> None:
    print(f"pickgraph ros2: {what}: {type(exc).__name__}: {exc}", file=sys.stderr)


class _Endpoint:
    """An entity of the node: its token's key and GID, and what to undeclare."""

    def __init__(self, node: RosNode, kind: rmw.EntityKind, name: str, typename: str, qos: rmw.Qos):
        self.node = node
        self.name = name
        self.typename = typename
        self.key = node.key(name, typename)
        self.token_key = node.entity_token(kind, name, typename, qos)
        self.gid = rmw.gid_of(self.token_key)
        self._token = node.session.liveliness().declare_token(self.token_key)
        self._declared: list[Any] = [self._token]
        node._endpoints.append(self)

    def close(self) -> None:
        for declared in reversed(self._declared):
            with contextlib.suppress(zenoh.ZError):  # the session is closing anyway
                declared.undeclare()
        self._declared.clear()


class Publisher(_Endpoint):
    """Publishes messages of one type on one topic (a zenoh put with rmw_zenoh's attachment)."""

    def __init__(self, node: RosNode, name: str, typename: str, qos: rmw.Qos):
        super().__init__(node, rmw.PUBLISHER, name, typename, qos)
        self._publisher = node.session.declare_publisher(self.key)
        self._declared.append(self._publisher)
        self._sequence = itertools.count(1)
        self._lock = threading.Lock()

    def publish(self, message: Any) -> None:
        self.publish_cdr(self.node.types.serialize(message, self.typename))

    def publish_cdr(self, data: bytes) -> None:
        """Publish an already serialised message."""
        with self._lock:  # sequence numbers in the order of the puts
            attachment = rmw.Attachment(next(self._sequence), time.time_ns(), self.gid).encode()
            self._publisher.put(data, attachment=attachment)


class Subscription(_Endpoint):
    """Calls ``callback(message, info)`` for each message on one topic."""

    def __init__(
        self,
        node: RosNode,
        name: str,
        typename: str,
        callback: Callable[[Any, MessageInfo], None],
        qos: rmw.Qos,
    ):
        super().__init__(node, rmw.SUBSCRIPTION, name, typename, qos)
        types = node.types

        def deliver(sample: zenoh.Sample) -> None:
            try:
                message = types.deserialize(sample.payload.to_bytes(), typename)
                callback(message, _info(sample.attachment, str(sample.key_expr)))
            except Exception as exc:  # a bad message or a failing callback must not stop delivery
                _complain(f"message on {name}", exc)

        self._subscriber = node.session.declare_subscriber(self.key, deliver)
        self._declared.append(self._subscriber)


class Server(_Endpoint):
    """Answers calls of one service with ``handler(request, info) -> response`` (a complete
    queryable; one worker thread, so calls are answered one at a time, in order)."""

    def __init__(
        self,
        node: RosNode,
        name: str,
        service: str,
        handler: Callable[[Any, MessageInfo], Any],
        qos: rmw.Qos,
    ):
        types = node.types
        if service not in types.services:
            raise InterfaceError(f"unknown service type {service!r}")
        super().__init__(node, rmw.SERVICE, name, service, qos)
        parts = types.services[service]
        self._queryable = node.session.declare_queryable(
            self.key, zenoh.handlers.FifoChannel(64), complete=True
        )
        self._declared.append(self._queryable)

        def work() -> None:
            for query in self._queryable:  # ends when the queryable is undeclared
                with query:  # the query is finalised (answered) when the block ends
                    try:
                        info = _info(query.attachment, str(query.key_expr))
                        payload = query.payload.to_bytes() if query.payload is not None else b""
                        response = handler(types.deserialize(payload, parts.request), info)
                        # The reply carries the request's sequence number and client GID.
                        attachment = rmw.Attachment(info.sequence_number, time.time_ns(), info.source_gid)
                        query.reply(
                            query.key_expr,
                            types.serialize(response, parts.response),
                            attachment=attachment.encode(),
                        )
                    except Exception as exc:  # ROS has no error replies: the caller times out
                        _complain(f"call of {name}", exc)

        self._worker = threading.Thread(target=work, name=f"ros2-service-{name}", daemon=True)
        self._worker.start()

    def close(self) -> None:
        super().close()
        self._worker.join(timeout=5.0)


class Client(_Endpoint):
    """Calls one service: ``call(request) -> response`` (a zenoh get of the CDR request)."""

    def __init__(self, node: RosNode, name: str, service: str, qos: rmw.Qos):
        if service not in node.types.services:
            raise InterfaceError(f"unknown service type {service!r}")
        super().__init__(node, rmw.CLIENT, name, service, qos)
        self._parts = node.types.services[service]
        self._sequence = itertools.count(1)

    def call(self, request: Any, timeout: float = 10.0) -> Any:
        """The response; ``RosError`` when no server answers within ``timeout`` seconds."""
        types = self.node.types
        attachment = rmw.Attachment(next(self._sequence), time.time_ns(), self.gid).encode()
        for reply in self.node.session.get(
            self.key,
            payload=types.serialize(request, self._parts.request),
            attachment=attachment,
            target=zenoh.QueryTarget.ALL_COMPLETE,
            timeout=timeout,
        ):
            if reply.ok is not None:
                return types.deserialize(reply.ok.payload.to_bytes(), self._parts.response)
        raise RosError(f"no server of {self.name} ({self.typename}) answered within {timeout} s")


class RosNode:
    """One ROS 2 node on its own zenoh session (close it, or use ``with``).

    Without ``zenoh_config`` the session is a peer that listens on loopback and connects to
    ``connect`` (default: rmw_zenoh's router on this machine) with multicast scouting off, like
    rmw_zenoh's own default session."""

    def __init__(
        self,
        name: str,
        *,
        namespace: str = "/",
        domain: int = 0,
        distro: str | None = None,
        types: Interfaces | None = None,
        mode: str | None = None,
        connect: list[str] | None = None,
        listen: list[str] | None = None,
        zenoh_config: str | Path | None = None,
    ):
        self.name = rmw.check_node_name(name)
        self.namespace = rmw.check_namespace(namespace)
        if not 0 <= domain <= 232:
            raise rmw.RmwError(f"ROS_DOMAIN_ID {domain} is outside 0-232")
        self.domain = domain
        self.types = types if types is not None else interfaces(distro or DEFAULT_DISTRO)
        config = zenoh.Config.from_file(str(zenoh_config)) if zenoh_config is not None else zenoh.Config()
        if zenoh_config is None:
            connect = connect if connect is not None else [ROUTER_ENDPOINT]
            if listen is None and (mode or "peer") == "peer":
                listen = ["tcp/127.0.0.1:0"]
        for key, value in session_entries(mode, listen, connect, defaults=zenoh_config is None).items():
            config.insert_json5(key, value)
        self._config = config
        self._session: zenoh.Session | None = None
        self._endpoints: list[_Endpoint] = []
        self._node_token: Any = None
        self._ids = itertools.count(1)  # entity ids; the node is 0 (rmw_zenoh counts per context)
        self.zid = ""

    # Lifecycle -----------------------------------------------------------------------------------

    def open(self) -> RosNode:
        if self._session is None:
            self._session = zenoh.open(self._config)
            self.zid = str(self._session.info.zid())
            try:
                self._node_token = self._session.liveliness().declare_token(self.node_token)
            except BaseException:
                self.close()
                raise
        return self

    def close(self) -> None:
        for endpoint in reversed(self._endpoints):
            endpoint.close()
        self._endpoints.clear()
        if self._node_token is not None:
            with contextlib.suppress(zenoh.ZError):
                self._node_token.undeclare()
            self._node_token = None
        if self._session is not None:
            self._session.close()
            self._session = None

    def __enter__(self) -> RosNode:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RosError("the node is not open: use `with RosNode(...) as node:`")
        return self._session

    # Names ---------------------------------------------------------------------------------------

    def resolve(self, name: str) -> str:
        """``name`` fully qualified in this node's namespace (``~`` is the node)."""
        return rmw.fully_qualified(name, self.namespace, self.name)

    def key(self, name: str, typename: str) -> str:
        return rmw.data_key(self.domain, self.resolve(name), typename, self.types.type_hash(typename))

    @property
    def node_token(self) -> str:
        return rmw.node_token(self.domain, self.zid, 0, self.namespace, self.name)

    def entity_token(self, kind: rmw.EntityKind, name: str, typename: str, qos: rmw.Qos) -> str:
        return rmw.entity_token(
            self.domain,
            self.zid,
            0,
            next(self._ids),
            kind,
            self.namespace,
            self.name,
            self.resolve(name),
            typename,
            self.types.type_hash(typename),
            qos,
        )

    # Entities ------------------------------------------------------------------------------------

    def publisher(self, name: str, typename: str, qos: rmw.Qos = rmw.DEFAULT_QOS) -> Publisher:
        return Publisher(self, self.resolve(name), typename, qos)

    def subscribe(
        self,
        name: str,
        typename: str,
        callback: Callable[[Any, MessageInfo], None],
        qos: rmw.Qos = rmw.DEFAULT_QOS,
    ) -> Subscription:
        return Subscription(self, self.resolve(name), typename, callback, qos)

    def serve(
        self,
        name: str,
        service: str,
        handler: Callable[[Any, MessageInfo], Any],
        qos: rmw.Qos = rmw.SERVICE_QOS,
    ) -> Server:
        return Server(self, self.resolve(name), service, handler, qos)

    def client(self, name: str, service: str, qos: rmw.Qos = rmw.SERVICE_QOS) -> Client:
        return Client(self, self.resolve(name), service, qos)

    def graph(self, timeout: float = 1.0) -> list[rmw.Token]:
        """Every ROS 2 entity of this domain the network knows (its liveliness tokens), this
        node's own included."""
        tokens = []
        for reply in self.session.liveliness().get(f"{rmw.ADMIN_SPACE}/{self.domain}/**", timeout=timeout):
            if reply.ok is not None:
                with contextlib.suppress(rmw.RmwError):  # not a ROS entity's token
                    tokens.append(rmw.parse_token(str(reply.ok.key_expr)))
        return tokens
