"""ROS 2 message and service types without ROS: rosbags' type store, pickgraph_msgs, RIHS01 hashes.

``Interfaces(distro)`` is a rosbags type store of a ROS 2 distribution with the interface package
``ros2/pickgraph_msgs`` registered from its own ``.msg``/``.srv`` files (the files a colcon build of
that package reads), plus the few standard services this package serves (``std_srvs/srv/Trigger``,
which rosbags' stores lack). It serialises and deserialises CDR (with its 4-byte encapsulation
header, as rmw_zenoh sends it) and computes each type's RIHS01 hash.

The hash is REP 2011's: SHA-256 over the canonical JSON of the type description (the type, its
fields' names and type ids, and every type it references, sorted by name). It is computed here and
not by rosbags' ``Typestore.hash_rihs01`` for two reasons: rosbags has no service hashes, and it
gives a ``char`` field the type id of IDL ``char`` (13) where rosidl converts a msg ``char`` to
``uint8`` (3) first — so rosbags' hash of ``service_msgs/msg/ServiceEventInfo``, and of every
service, differs from ROS's own. For types without ``char`` fields both agree.

Zenoh-free: nothing here opens a session.
"""

from __future__ import annotations

import functools
import hashlib
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

PACKAGE = "pickgraph_msgs"

DISTROS: dict[str, Stores] = {
    "jazzy": Stores.ROS2_JAZZY,
    "kilted": Stores.ROS2_KILTED,
    "humble": Stores.ROS2_HUMBLE,
}
"""The distributions rmw_zenoh is released for; Jazzy is its first with type hashes in keys."""
DEFAULT_DISTRO = "jazzy"
NO_TYPE_HASH = "TypeHashNotSupported"
"""What rmw_zenoh on Humble (no type descriptions before Iron) writes in place of a type hash."""

# Standard services this package serves, as their .srv text (rosbags' stores hold messages only).
STANDARD_SERVICES: dict[str, str] = {
    "std_srvs/srv/Trigger": "---\nbool success\nstring message\n",
}

# rosidl's type ids (type_description_interfaces/msg/FieldType) of the msg primitive types. A msg
# ``char`` is IDL ``uint8`` and a msg ``byte`` IDL ``octet`` by the time rosidl describes the type.
_TYPE_IDS = {
    "int8": 2,
    "uint8": 3,
    "char": 3,
    "int16": 4,
    "uint16": 5,
    "int32": 6,
    "uint32": 7,
    "int64": 8,
    "uint64": 9,
    "float32": 10,
    "float64": 11,
    "float128": 12,
    "bool": 15,
    "byte": 16,
    "octet": 16,
    "string": 17,
}
_NESTED = 1
_BOUNDED_STRING = 21
_ARRAY, _BOUNDED_SEQUENCE, _UNBOUNDED_SEQUENCE = 48, 96, 144
_SERVICE_EVENT_INFO = "service_msgs/msg/ServiceEventInfo"
_SEPARATOR = re.compile(r"^---[ \t]*$", re.MULTILINE)


class InterfaceError(ValueError):
    """A type that is not known, or an interface file that does not parse."""


def interface_dir() -> Path:
    """The ``pickgraph_msgs`` package folder: beside this module when installed as package data,
    else ``ros2/pickgraph_msgs`` of the source tree."""
    here = Path(__file__).resolve().parent
    for candidate in (here / PACKAGE, here.parents[1] / "ros2" / PACKAGE):
        if (candidate / "msg").is_dir():
            return candidate
    raise InterfaceError(f"the {PACKAGE} interface files are not installed (looked beside {here})")


def dds_type_name(typename: str) -> str:
    """The DDS type name rmw_zenoh puts in keys (``sensor_msgs::msg::dds_::Image_`` of
    ``sensor_msgs/msg/Image``)."""
    parts = typename.split("/")
    if len(parts) != 3 or parts[1] not in ("msg", "srv") or not all(parts):
        raise InterfaceError(f"{typename!r} is not a ROS 2 type name (package/msg/Name or package/srv/Name)")
    package, kind, name = parts
    return f"{package}::{kind}::dds_::{name}_"


def split_service(text: str) -> tuple[str, str]:
    """A ``.srv`` file's request and response parts."""
    parts = _SEPARATOR.split(text, maxsplit=1)
    if len(parts) != 2:
        raise InterfaceError("a service definition needs a '---' line between request and response")
    return parts[0], parts[1]


@dataclass(frozen=True)
class ServiceTypes:
    """The message types of one service (``package/srv/Name``)."""

    name: str

    @property
    def request(self) -> str:
        return f"{self.name}_Request"

    @property
    def response(self) -> str:
        return f"{self.name}_Response"

    @property
    def event(self) -> str:
        return f"{self.name}_Event"


class Interfaces:
    """One distribution's types with pickgraph_msgs and ``STANDARD_SERVICES`` registered.

    Type names are ROS 2's (``package/msg/Name``, ``package/srv/Name`` for a service and
    ``package/srv/Name_Request``/``_Response`` for its messages)."""

    def __init__(self, distro: str = DEFAULT_DISTRO, package_dir: Path | None = None) -> None:
        if distro not in DISTROS:
            raise InterfaceError(f"unknown distribution {distro!r} (known: {', '.join(DISTROS)})")
        self.distro = distro
        self.store: Typestore = get_typestore(DISTROS[distro])
        self.services: dict[str, ServiceTypes] = {}
        folder = package_dir if package_dir is not None else interface_dir()
        messages: dict[str, Any] = {}
        for path in sorted((folder / "msg").glob("*.msg")):
            messages.update(self._parse(path.read_text(), f"{PACKAGE}/msg/{path.stem}", path))
        self.store.register(messages)
        for path in sorted((folder / "srv").glob("*.srv")):
            self.add_service(f"{PACKAGE}/srv/{path.stem}", path.read_text(), path)
        for name, text in STANDARD_SERVICES.items():
            self.add_service(name, text)

    @staticmethod
    def _parse(text: str, typename: str, where: Path | str | None = None) -> dict[str, Any]:
        try:
            return get_types_from_msg(text, typename)
        except Exception as exc:  # rosbags' parser raises its own errors and plain ones
            raise InterfaceError(f"{where or typename}: {exc}") from exc

    def add_service(self, name: str, text: str, where: Path | str | None = None) -> ServiceTypes:
        """Register service ``name`` (``package/srv/Name``) from its ``.srv`` text: its request,
        response and event messages (the event as rosidl generates it, for the hash)."""
        package, kind, _ = name.split("/")
        if kind != "srv":
            raise InterfaceError(f"{name!r} is not a service type name")
        service = ServiceTypes(name)
        request, response = split_service(text)
        types: dict[str, Any] = {}
        # rosbags' parser resolves relative names in package/msg; the parts are renamed into srv.
        for part, typename in ((request, service.request), (response, service.response)):
            (parsed,) = self._parse(part, f"{package}/msg/{typename.split('/')[-1]}", where).values()
            types[typename] = parsed
        types[service.event] = (
            [],
            [
                ("info", (Nodetype.NAME, _SERVICE_EVENT_INFO)),
                ("request", (Nodetype.SEQUENCE, ((Nodetype.NAME, service.request), 1))),
                ("response", (Nodetype.SEQUENCE, ((Nodetype.NAME, service.response), 1))),
            ],
        )
        self.store.register(types)
        self.services[name] = service
        return service

    # Types -------------------------------------------------------------------------------------

    def knows(self, typename: str) -> bool:
        return typename in self.store.fielddefs or typename in self.services

    def message_class(self, typename: str) -> Any:
        """The dataclass of message ``typename`` (construct messages with it)."""
        try:
            return self.store.types[typename]
        except KeyError:
            raise InterfaceError(f"unknown message type {typename!r}") from None

    def new(self, typename: str, **fields: Any) -> Any:
        """A message of ``typename`` with every field not given at its zero value (as rclpy's)."""
        cls = self.message_class(typename)
        values = {name: self._zero(desc) for name, desc in self.store.fielddefs[typename][1]}
        values.update(fields)
        return cls(**values)

    def _zero(self, desc: Any) -> Any:
        import numpy as np

        kind, rest = desc
        if kind == Nodetype.BASE:
            base = rest[0]
            return "" if base == "string" else False if base == "bool" else 0.0 if "float" in base else 0
        if kind == Nodetype.NAME:
            return self.new(rest)
        (sub_kind, sub_rest), count = rest
        numeric = sub_kind == Nodetype.BASE and sub_rest[0] not in ("string", "bool")
        if kind == Nodetype.SEQUENCE:
            return np.zeros(0, _NUMPY[sub_rest[0]]) if numeric else []
        if numeric:
            return np.zeros(count, _NUMPY[sub_rest[0]])
        return [self._zero((sub_kind, sub_rest)) for _ in range(count)]

    def serialize(self, message: Any, typename: str | None = None) -> bytes:
        """CDR, little-endian, with its encapsulation header."""
        return bytes(self.store.serialize_cdr(message, typename or message.__msgtype__))

    def deserialize(self, data: bytes | memoryview, typename: str) -> Any:
        try:
            return self.store.deserialize_cdr(data, typename)
        except KeyError:
            raise InterfaceError(f"unknown message type {typename!r}") from None

    def message_definition(self, typename: str) -> str:
        """The concatenated ``.msg`` text rosbag2 stores for a topic of ``typename``."""
        return self.store.generate_msgdef(typename, ros_version=2)[0]

    # Hashes ------------------------------------------------------------------------------------

    def type_hash(self, typename: str) -> str:
        """The type hash rmw_zenoh puts in keys and tokens: RIHS01 of the message or service, or
        ``TypeHashNotSupported`` on Humble."""
        if self.distro == "humble":
            return NO_TYPE_HASH
        return rihs01(typename, self._fields)

    def _fields(self, typename: str) -> list[tuple[str, Any]]:
        if typename in self.services:
            service = self.services[typename]
            return [
                ("request_message", (Nodetype.NAME, service.request)),
                ("response_message", (Nodetype.NAME, service.response)),
                ("event_message", (Nodetype.NAME, service.event)),
            ]
        try:
            return list(self.store.fielddefs[typename][1])
        except KeyError:
            raise InterfaceError(f"unknown type {typename!r}") from None


_NUMPY = {
    "int8": "<i1",
    "uint8": "u1",
    "char": "u1",
    "byte": "u1",
    "int16": "<i2",
    "uint16": "<u2",
    "int32": "<i4",
    "uint32": "<u4",
    "int64": "<i8",
    "uint64": "<u8",
    "float32": "<f4",
    "float64": "<f8",
}


def rihs01(typename: str, fields_of: Any) -> str:
    """REP 2011's RIHS01 hash of ``typename``; ``fields_of(name)`` gives a type's fields as rosbags'
    field descriptions (``[(name, (Nodetype, ...)), ...]``)."""
    described: dict[str, dict[str, Any]] = {}

    def field(name: str, desc: Any) -> dict[str, Any]:
        kind, rest = desc
        offset, capacity = 0, 0
        if kind == Nodetype.ARRAY:
            (kind, rest), capacity = rest
            offset = _ARRAY
        elif kind == Nodetype.SEQUENCE:
            (kind, rest), capacity = rest
            offset = _BOUNDED_SEQUENCE if capacity else _UNBOUNDED_SEQUENCE
        nested, string_capacity = "", 0
        if kind == Nodetype.NAME:
            type_id, nested = _NESTED, rest
            describe(nested)
        elif rest[0] == "string" and rest[1]:
            type_id, string_capacity = _BOUNDED_STRING, rest[1]
        elif rest[0] in _TYPE_IDS:
            type_id = _TYPE_IDS[rest[0]]
        else:
            raise InterfaceError(f"field {name!r}: type {rest[0]!r} has no RIHS01 type id here")
        return {
            "name": name,
            "type": {
                "type_id": type_id + offset,
                "capacity": capacity,
                "string_capacity": string_capacity,
                "nested_type_name": nested,
            },
        }

    def describe(name: str) -> None:
        if name in described:
            return
        described[name] = {}  # first, so that a type met again while describing stops here
        fields = fields_of(name) or [("structure_needs_at_least_one_member", (Nodetype.BASE, ("uint8", 0)))]
        described[name] = {"type_name": name, "fields": [field(n, d) for n, d in fields]}

    describe(typename)
    description = {
        "type_description": described[typename],
        "referenced_type_descriptions": [d for n, d in sorted(described.items()) if n != typename],
    }
    # rosidl hashes json.dumps' default form: ", " and ": " separators, keys in this order.
    return "RIHS01_" + hashlib.sha256(json.dumps(description).encode()).hexdigest()


@functools.cache
def interfaces(distro: str = DEFAULT_DISTRO) -> Interfaces:
    """The shared ``Interfaces`` of ``distro`` (building one parses every definition)."""
    return Interfaces(distro)
