"""rmw_zenoh's conventions, as plain strings and bytes: what a ROS 2 node looks like on zenoh.

From rmw_zenoh's design document (ros2/rmw_zenoh, docs/design.md) and its ``liveliness_utils.cpp``:

- A topic or service travels on the key ``<domain>/<name without its outer slashes>/<DDS type
  name>/<type hash>``; a publication is a zenoh put of the CDR message, a service call a zenoh get
  of the CDR request answered by one reply of the CDR response (the queryable is complete).
- Every put, get and reply carries a 33-byte attachment: the sequence number (int64), the source
  timestamp (int64, nanoseconds since the UNIX epoch), both little-endian, one byte with the GID's
  length (16), and the 16-byte GID of the publisher or client. A reply repeats the request's
  sequence number and client GID with its own timestamp.
- Each node, publisher, subscription, service server and client holds a liveliness token
  ``@ros2_lv/<domain>/<session id>/<node id>/<entity id>/<kind>/<enclave>/<namespace>/<node>``
  (a node's entity id is its node id), followed for the others by ``/<topic>/<DDS type
  name>/<type hash>/<QoS>``; names are mangled (each ``/`` becomes ``%``), and the QoS is a
  compact string that leaves out every value equal to rmw_zenoh's default. ``ros2 node list``
  and ``ros2 topic list`` are built from these tokens.
- An entity's GID is XXH3-128 of its token's key (the low 64 bits first, each little-endian).

Zenoh-free: ``node.py`` declares these keys on a session.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, replace
from typing import Literal

import xxhash

from pickgraph.clients.ros2.interfaces import dds_type_name

ADMIN_SPACE = "@ros2_lv"
EntityKind = Literal["NN", "MP", "MS", "SS", "SC"]
NODE, PUBLISHER, SUBSCRIPTION, SERVICE, CLIENT = "NN", "MP", "MS", "SS", "SC"
GID_SIZE = 16
_ATTACHMENT = struct.Struct("<qqB16s")
ATTACHMENT_SIZE = _ATTACHMENT.size

# rmw's enum values (rmw/types.h), as they appear in the QoS string.
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2

_NAME_CHARS = re.compile(r"^[A-Za-z0-9_/~{}]+$")


class RmwError(ValueError):
    """A name, token or attachment that does not follow rmw_zenoh's conventions."""


def mangle(name: str) -> str:
    """A name as one key chunk: each ``/`` becomes ``%``."""
    return name.replace("/", "%")


def demangle(chunk: str) -> str:
    return chunk.replace("%", "/")


def fully_qualified(name: str, namespace: str = "/", node: str | None = None) -> str:
    """ROS 2's expansion of a topic or service name: ``~/x`` -> ``/<namespace>/<node>/x``,
    a relative ``x`` -> ``/<namespace>/x``, an absolute name stays."""
    if not name or not _NAME_CHARS.match(name) or "//" in name or name.endswith("/"):
        raise RmwError(f"{name!r} is not a ROS 2 topic or service name")
    ns = namespace.rstrip("/")
    if name.startswith("~"):
        if node is None:
            raise RmwError(f"{name!r} needs a node to expand '~'")
        name = f"{ns}/{node}{name[1:]}"
    elif not name.startswith("/"):
        name = f"{ns}/{name}"
    return name


def check_node_name(name: str) -> str:
    if not re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", name):
        raise RmwError(f"{name!r} is not a ROS 2 node name (letters, digits, '_'; not a digit first)")
    return name


def check_namespace(namespace: str) -> str:
    if namespace != "/" and not re.match(r"^(/[A-Za-z_][A-Za-z0-9_]*)+$", namespace):
        raise RmwError(f"{namespace!r} is not a ROS 2 namespace ('/' or '/a/b')")
    return namespace


def data_key(domain: int, name: str, typename: str, type_hash: str) -> str:
    """The key of a topic or service: ``<domain>/<name>/<DDS type name>/<type hash>``."""
    return f"{domain}/{name.strip('/')}/{dds_type_name(typename)}/{type_hash}"


@dataclass(frozen=True)
class Qos:
    """The QoS of an endpoint, with rmw_zenoh's defaults (reliable, volatile, keep last 42,
    infinite deadline, lifespan and lease, automatic liveliness). Durations are (s, ns);
    ``None`` is infinite. Zenoh delivers whatever the QoS: it only shows in the graph."""

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 42
    deadline: tuple[int, int] | None = None
    lifespan: tuple[int, int] | None = None
    liveliness: int = 1  # automatic
    lease: tuple[int, int] | None = None

    def key(self) -> str:
        """rmw_zenoh's ``qos_to_keyexpr``: each value that differs from the default, in the fixed
        layout ``R:D:H,depth:dl_s,dl_ns:ls_s,ls_ns:L,lease_s,lease_ns``."""
        default = Qos()

        def part(value: object, default_value: object) -> str:
            return "" if value == default_value else str(value)

        def duration(value: tuple[int, int] | None, default_value: tuple[int, int] | None) -> list[str]:
            if value == default_value or value is None:
                return ["", ""]
            return [str(value[0]), str(value[1])]

        fields = [
            part(self.reliability, default.reliability),
            part(self.durability, default.durability),
            part(self.history, default.history) + "," + part(self.depth, default.depth),
            ",".join(duration(self.deadline, default.deadline)),
            ",".join(duration(self.lifespan, default.lifespan)),
            ",".join([part(self.liveliness, default.liveliness), *duration(self.lease, default.lease)]),
        ]
        return ":".join(fields)


SENSOR_QOS = Qos(reliability=BEST_EFFORT, depth=5)
"""rclcpp's SensorDataQoS: what camera drivers publish with."""
DEFAULT_QOS = Qos(depth=10)
"""rclcpp's default for publishers and subscriptions (reliable, volatile, depth 10)."""
SERVICE_QOS = Qos(depth=10)
"""rmw_qos_profile_services_default."""


def node_token(domain: int, zid: str, node_id: int, namespace: str, node: str, enclave: str = "/") -> str:
    """The liveliness token of a node."""
    return "/".join(
        [
            ADMIN_SPACE,
            str(domain),
            zid,
            str(node_id),
            str(node_id),
            NODE,
            mangle(enclave),
            mangle(namespace),
            node,
        ]
    )


def entity_token(
    domain: int,
    zid: str,
    node_id: int,
    entity_id: int,
    kind: EntityKind,
    namespace: str,
    node: str,
    name: str,
    typename: str,
    type_hash: str,
    qos: Qos,
    enclave: str = "/",
) -> str:
    """The liveliness token of a publisher, subscription, service server or client of ``node``
    on ``name`` (fully qualified)."""
    if kind == NODE:
        raise RmwError("a node's token is node_token's")
    return "/".join(
        [
            ADMIN_SPACE,
            str(domain),
            zid,
            str(node_id),
            str(entity_id),
            kind,
            mangle(enclave),
            mangle(namespace),
            node,
            mangle(name),
            dds_type_name(typename),
            type_hash,
            qos.key(),
        ]
    )


@dataclass(frozen=True)
class Token:
    """A parsed liveliness token (what rmw_zenoh's graph cache reads)."""

    domain: int
    zid: str
    node_id: str
    entity_id: str
    kind: str
    enclave: str
    namespace: str
    node: str
    name: str | None = None
    dds_type: str | None = None
    type_hash: str | None = None
    qos: str | None = None

    @property
    def typename(self) -> str | None:
        """``package/msg/Name`` of the entity's DDS type name, if it has one."""
        if self.dds_type is None:
            return None
        match = re.match(r"^([^:]+)::(msg|srv)::dds_::(.+)_$", self.dds_type)
        if not match:
            raise RmwError(f"{self.dds_type!r} is not a DDS type name of a ROS 2 type")
        return "/".join(match.groups())


def parse_token(key: str) -> Token:
    """A liveliness token's parts; ``RmwError`` for a key of another layout."""
    parts = key.split("/")
    if len(parts) < 9 or parts[0] != ADMIN_SPACE or any(not p for p in parts):
        raise RmwError(f"{key!r} is not an rmw_zenoh liveliness token")
    kind = parts[5]
    if kind not in (NODE, PUBLISHER, SUBSCRIPTION, SERVICE, CLIENT):
        raise RmwError(f"{key!r}: unknown entity kind {kind!r}")
    if not parts[1].isdigit():
        raise RmwError(f"{key!r}: the domain {parts[1]!r} is not a number")
    node = Token(
        domain=int(parts[1]),
        zid=parts[2],
        node_id=parts[3],
        entity_id=parts[4],
        kind=kind,
        enclave=demangle(parts[6]),
        namespace=demangle(parts[7]),
        node=parts[8],
    )
    if kind == NODE:
        if len(parts) != 9:
            raise RmwError(f"{key!r}: a node's token has 9 parts")
        return node
    # rmw_zenoh 0.10 (Lyrical) may add a 14th part (the buffer backends); it is kept out of here.
    if len(parts) not in (13, 14):
        raise RmwError(f"{key!r}: an endpoint's token has 13 parts")
    return replace(node, name=demangle(parts[9]), dds_type=parts[10], type_hash=parts[11], qos=parts[12])


def gid_of(token: str) -> bytes:
    """The 16-byte GID rmw_zenoh derives from an entity's token: XXH3-128 of the key, its low 64
    bits then its high 64 bits, each little-endian."""
    value = xxhash.xxh3_128_intdigest(token.encode())
    return struct.pack("<QQ", value & 0xFFFF_FFFF_FFFF_FFFF, value >> 64)


@dataclass(frozen=True)
class Attachment:
    """The attachment of every rmw_zenoh put, get and reply."""

    sequence_number: int
    source_timestamp_ns: int
    source_gid: bytes

    def encode(self) -> bytes:
        if len(self.source_gid) != GID_SIZE:
            raise RmwError(f"a GID has {GID_SIZE} bytes, not {len(self.source_gid)}")
        return _ATTACHMENT.pack(self.sequence_number, self.source_timestamp_ns, GID_SIZE, self.source_gid)

    @classmethod
    def decode(cls, data: bytes) -> Attachment:
        if len(data) != ATTACHMENT_SIZE:
            raise RmwError(f"an rmw_zenoh attachment has {ATTACHMENT_SIZE} bytes, not {len(data)}")
        sequence, stamp, size, gid = _ATTACHMENT.unpack(data)
        if size != GID_SIZE:
            raise RmwError(f"the attachment's GID length byte is {size}, not {GID_SIZE}")
        return cls(sequence, stamp, gid)
