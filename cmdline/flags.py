"""Command-line flags read from typed settings: each setting's default and help live in one place.

A settings model (pydantic) gives every field a default and a ``description``; ``add_flag`` turns one
field into an argparse flag with that default and that help, so a CLI never types either twice
(LeRobot-style: the typed model is the source, the CLI is built from it). ``values`` reads the
parsed flags back as the model's keyword arguments.

It also holds the checks every command applies to its flags before it does anything: zenoh
endpoints (``listen_endpoint``, ``connect_endpoint``), seconds (``seconds``) and fractions as
argparse types, and ``writable`` for an output path, so that a mistake is one line naming the flag
and never a long run that fails at its end.
"""

from __future__ import annotations

import argparse
import ipaddress
import math
import os
import re
import tempfile
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError
from pydantic_core import PydanticUndefined


def _unwrapped(annotation: Any) -> Any:
    """The annotation without ``| None`` (``X | None`` -> ``X``)."""
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) in (typing.Union, types.UnionType) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            return rest[0]
    return annotation


def add_flag(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    flag: str,
    model: type[BaseModel],
    field: str,
    *,
    dest: str | None = None,
    negate: bool = False,
    **overrides: Any,
) -> None:
    """Add ``flag`` for ``model.field``: its type, default and help come from the field.

    ``negate`` makes a boolean field that defaults to True a ``--no-...`` switch; a tuple field
    becomes a repeatable flag; a Literal becomes ``choices``; a field without a default a required
    flag. ``help`` stands in for a field without a description (or for a description that would
    mislead this command's user); other ``overrides`` go to argparse as they are.
    """
    info = model.model_fields[field]
    annotation = _unwrapped(info.annotation)
    default = None if info.default is PydanticUndefined else info.default
    help_text = overrides.pop("help", None) or info.description or field.replace("_", " ")
    options: dict[str, Any] = {"dest": dest or field}
    if info.is_required():  # no default to fall back on
        options["required"] = True
    if annotation is bool:
        options["action"] = "store_false" if negate else "store_true"
        options["default"] = default
    else:
        origin = typing.get_origin(annotation)
        if origin is typing.Literal:
            options["choices"] = typing.get_args(annotation)
        elif origin is tuple:
            options["action"] = "append"
            options["type"] = typing.get_args(annotation)[0]
        elif annotation is float:
            options["type"] = finite  # nan passes every range check of the field's, inf most
        elif annotation in (int, str, Path):
            options["type"] = annotation
        options["default"] = None if origin is tuple else default
        if default is not None and default != ():
            help_text += f" (default {default})"
        if "metavar" not in overrides and annotation in (int, float):
            options["metavar"] = "N"
    parser.add_argument(flag, help=help_text, **{**options, **overrides})


def values(args: argparse.Namespace, model: type[BaseModel]) -> dict[str, Any]:
    """The model's fields that were given on the command line (None: not given, keep the default)."""
    out: dict[str, Any] = {}
    for name in model.model_fields:
        value = getattr(args, name, None)
        if value is None:
            continue
        out[name] = tuple(value) if isinstance(value, list) else value
    return out


def flag_error(exc: ValidationError, flags: dict[str, str] | None = None) -> str:
    """One line for a refused setting, naming the flag (``flags``: field -> flag, else --field-name).
    A check across fields (no location) has the fields it names in ``flags`` spelled as flags."""
    first = exc.errors(include_url=False)[0]
    field = str(first["loc"][0]) if first["loc"] else ""
    flag = (flags or {}).get(field, "--" + field.replace("_", "-"))
    if field:
        return f"{flag}: {first['msg']}"
    message = str(first["msg"]).removeprefix("Value error, ")
    for name, spelled in (flags or {}).items():
        if "_" in name:  # a field's name, not an English word that happens to be one
            message = re.sub(rf"(?<![-\w]){re.escape(name)}\b", spelled, message)
    return message


class FlagError(ValueError):
    """A flag's value that cannot be used; the message starts with the flag as the user typed it."""


# --- zenoh endpoints -----------------------------------------------------------------------------

ENDPOINT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream")
"""The link protocols a pickgraph endpoint may name (zenoh has a few more, serial and vsock among
them, that no pickgraph deployment uses: naming one is taken for a typo)."""
_HOST = re.compile(r"^[A-Za-z0-9_.\-]+$")
_FORM = (
    "an endpoint is PROTOCOL/HOST:PORT, e.g. tcp/127.0.0.1:7447 or tls/[::1]:7447, or unixsock-stream/PATH"
)


@dataclass(frozen=True)
class Endpoint:
    """A zenoh locator as pickgraph reads it: ``host`` and ``port`` are None for a unix socket."""

    protocol: str
    host: str | None
    port: int | None

    @property
    def loopback(self) -> bool:
        """Reachable from this machine only: a unix socket, localhost, 127.0.0.0/8 or ::1."""
        if self.host is None or self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:  # a host name: it may resolve to anything
            return False


def parse_endpoint(text: str, *, listen: bool = False) -> Endpoint:
    """``text`` as an endpoint, or ValueError saying what is wrong with it. Port 0 (any free port)
    only for a listener: a connection needs a port something listens on."""
    locator = re.split(r"[?#]", text, maxsplit=1)[0]  # zenoh's ?metadata and #config are passed through
    protocol, slash, address = locator.partition("/")
    if not slash:
        hint = f": write tcp/{text}" if re.match(r"^[^/]*:\d+$", text) else ""
        raise ValueError(f"{text!r} names no protocol{hint} ({_FORM})")
    if protocol not in ENDPOINT_PROTOCOLS:
        raise ValueError(f"{text!r}: unknown protocol {protocol!r}; one of {', '.join(ENDPOINT_PROTOCOLS)}")
    if protocol == "unixsock-stream":
        if not address:
            raise ValueError(f"{text!r} names no socket path ({_FORM})")
        return Endpoint(protocol, None, None)
    host, colon, port_text = address.rpartition(":")
    if not colon or not port_text.isdigit():
        raise ValueError(f"{text!r} names no port ({_FORM})")
    if host.startswith("[") and host.endswith("]"):
        try:
            ipaddress.IPv6Address(host[1:-1])
        except ValueError:
            raise ValueError(f"{text!r}: {host} is no IPv6 address") from None
        host = host[1:-1]
    elif ":" in host:
        raise ValueError(f"{text!r}: an IPv6 address goes in brackets, {protocol}/[{host}]:{port_text}")
    elif not _HOST.match(host):
        raise ValueError(f"{text!r} names no host ({_FORM})")
    port, lowest = int(port_text), 0 if listen else 1
    if not lowest <= port <= 65535:
        allowed = "0 (any free port) to 65535" if listen else "1 to 65535"
        raise ValueError(f"{text!r}: port {port} is out of range ({allowed})")
    return Endpoint(protocol, host, port)


def listen_endpoint(text: str) -> str:
    """argparse type of a --listen flag (port 0 allowed); the text is passed on unchanged."""
    try:
        parse_endpoint(text, listen=True)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def connect_endpoint(text: str) -> str:
    """argparse type of a --connect flag; the text is passed on unchanged."""
    try:
        parse_endpoint(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


# --- numbers -------------------------------------------------------------------------------------

MAX_SECONDS = 3600.0
"""The longest wait a flag takes: longer is a typo, and zenoh's timers overflow on huge values."""


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def finite(text: str) -> float:
    """argparse type of a float setting: any finite number (its field checks the range)."""
    return _number(text)


def seconds(text: str) -> float:
    """argparse type of a timeout: seconds above 0, at most MAX_SECONDS."""
    value = _number(text)
    if not 0 < value <= MAX_SECONDS:
        raise argparse.ArgumentTypeError(f"{text} s: give seconds above 0, at most {MAX_SECONDS:.0f}")
    return value


def wait_seconds(text: str) -> float:
    """argparse type of a wait: 0 (do not wait) to MAX_SECONDS seconds."""
    value = _number(text)
    if not 0 <= value <= MAX_SECONDS:
        raise argparse.ArgumentTypeError(f"{text} s: give 0 to {MAX_SECONDS:.0f} seconds")
    return value


def fraction(text: str) -> float:
    """argparse type of a share: 0 to 1."""
    value = _number(text)
    if not 0 <= value <= 1:
        raise argparse.ArgumentTypeError(f"{text}: give a fraction from 0 to 1")
    return value


# --- outputs -------------------------------------------------------------------------------------


def writable(path: Path, flag: str, *, folder: bool = False) -> Path:
    """Make sure ``path`` can be written before the work that fills it starts: its folder (``path``
    itself with ``folder``) is created, and a file is created and removed in it. FlagError names
    ``flag`` otherwise (an output that fails after an hour of training is worse than none)."""
    where = path if folder else path.parent
    if not folder and path.is_dir():
        raise FlagError(f"{flag} {path}: is a directory; give a file path")
    if folder and path.exists() and not path.is_dir():
        raise FlagError(f"{flag} {path}: is a file; give a directory")
    try:
        where.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=where, prefix=".pickgraph-probe-"):
            pass
        if not folder and path.exists() and not os.access(path, os.W_OK):
            raise PermissionError(13, "Permission denied", str(path))
    except OSError as exc:
        what = exc.strerror or str(exc)
        raise FlagError(f"{flag} {path}: cannot write there ({what})") from None
    return path
