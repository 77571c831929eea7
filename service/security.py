"""A secure default for a fleet: TLS, user/password authentication and access control, generated.

``pickgraph serve --init-security DIR`` writes everything a fleet behind routers needs:

- ``ca.pem`` / ``ca.key``: a private certificate authority (keep ``ca.key`` off the fleet);
- ``router.pem`` / ``router.key``: the routers' TLS certificate, signed by the CA, valid for the
  router hosts (and localhost);
- ``users.txt``: the routers' ``user:password`` dictionary, one random password per role;
- ``router.json5``: TLS only (no plain TCP), the dictionary, and access control, default deny;
- ``instance.json5`` (user ``service``): may serve every endpoint of the namespace and put load
  reports (``<ns>/<fleet>/<instance>/load``; instances share the user, so any instance's key);
- ``robot.json5`` (user ``robot``): may decide, perceive, ask info, see the fleet and hear the load
  reports (``--balance least_loaded``), not push models;
- ``operator.json5`` (user ``operator``): as robot, and may push models (``pickgraph rollout``) and
  read each instance's metrics key.

Instances and clients are in client mode: they verify the routers' certificate against the CA and
log in with their password; the routers check it and enforce the access rules. A peer without a
password, with a wrong one, or without TLS is refused at the handshake; a query the rules deny gets
zero replies (zenoh says nothing to the denied side). Secret files are written mode 0600.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import secrets
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from pickgraph.cmdline.flags import parse_endpoint, writable
from pickgraph.proto.transport import DEFAULT_NAMESPACE, DEFAULT_PORT, Keys

if TYPE_CHECKING:
    from pickgraph.service.settings import ServiceSettings

DEFAULT_ROUTER_ENDPOINT = f"tls/localhost:{DEFAULT_PORT}"
CERT_DAYS = 825
"""The longest validity that mainstream TLS clients still accept for a server certificate."""

ROLES = ("router", "service", "robot", "operator")
"""One zenoh user per role; ``router`` is how routers of a redundant pair log in to each other."""

_SERVICE_MESSAGES = ["declare_queryable", "query", "reply", "liveliness_token"]
_CLIENT_MESSAGES = [
    "query",
    "reply",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
]


@dataclass(frozen=True)
class SecurityFiles:
    """Where ``write_security`` put each file (the configs name the others by absolute path)."""

    directory: Path
    router_config: Path
    instance_config: Path
    robot_config: Path
    operator_config: Path


def _hosts_of(endpoints: list[str]) -> list[str]:
    """The host part of ``tls/HOST:PORT`` endpoints (``[v6]`` brackets removed)."""
    hosts = []
    for ep in endpoints:
        try:
            endpoint = parse_endpoint(ep)
        except ValueError as exc:
            raise ValueError(f"--router-endpoint {exc}") from None
        if endpoint.protocol != "tls" or endpoint.host is None:
            raise ValueError(f"--router-endpoint {ep!r} must be tls/HOST:PORT (the routers take TLS only)")
        hosts.append(endpoint.host)
    return hosts


def _write_secret(path: Path, data: bytes) -> None:
    """Create ``path`` readable by its owner only (keys, passwords), replacing what was there."""
    path.unlink(missing_ok=True)
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(descriptor, "wb") as out:
        out.write(data)


def _ca_key_usage():  # -> x509.KeyUsage (cryptography loads only when certificates are made)
    from cryptography import x509

    return x509.KeyUsage(
        digital_signature=True,
        key_cert_sign=True,
        crl_sign=True,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        encipher_only=False,
        decipher_only=False,
    )


def _certificates(hosts: list[str]) -> tuple[bytes, bytes, bytes, bytes]:
    """(ca.pem, ca.key, router.pem, router.key): an EC P-256 CA and a router certificate it signs."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "pickgraph fleet CA")])
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=CERT_DAYS))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_ca_key_usage(), critical=True)
        .sign(ca_key, hashes.SHA256())
    )
    names: list[x509.GeneralName] = []
    for host in dict.fromkeys([*hosts, "localhost", "127.0.0.1"]):
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    router_key = ec.generate_private_key(ec.SECP256R1())
    router = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "pickgraph router")]))
        .issuer_name(ca_name)
        .public_key(router_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=CERT_DAYS))
        .add_extension(x509.SubjectAlternativeName(names), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
            critical=False,
        )
        .sign(ca_key, hashes.SHA256())
    )

    def key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
        return key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )

    pem = serialization.Encoding.PEM
    return ca.public_bytes(pem), key_pem(ca_key), router.public_bytes(pem), key_pem(router_key)


def _access_control(namespace: str) -> dict:
    """Default deny; each role's subject (by username) allowed what it needs on the namespace's keys."""
    ns = namespace
    queries = [
        f"{ns}/*/decide",
        f"{ns}/*/perceive",
        f"{ns}/*/*/decide",
        f"{ns}/*/*/perceive",
        f"{ns}/*/*/info",
    ]
    alive = [f"{ns}/*/*/alive"]
    load = [f"{ns}/*/*/load"]
    both = ["ingress", "egress"]
    everything = ["put", "delete", "declare_subscriber", "declare_queryable", *_CLIENT_MESSAGES]
    rules = [
        {"id": "routers", "messages": everything, "key_exprs": ["**"]},
        {"id": "serve", "messages": _SERVICE_MESSAGES, "key_exprs": [f"{ns}/**"]},
        # Load reports, one way: instances put them (and must hear that someone subscribes, or they
        # send nothing); a least_loaded client subscribes and receives, but cannot put one.
        {"id": "report_load", "messages": ["put"], "key_exprs": load, "flows": ["ingress"]},
        {"id": "load_listeners", "messages": ["declare_subscriber"], "key_exprs": load, "flows": ["egress"]},
        {"id": "hear_load", "messages": ["declare_subscriber"], "key_exprs": load, "flows": ["ingress"]},
        {"id": "receive_load", "messages": ["put"], "key_exprs": load, "flows": ["egress"]},
        {"id": "ask", "messages": _CLIENT_MESSAGES, "key_exprs": queries + alive},
        {"id": "push_models", "messages": ["query", "reply"], "key_exprs": [f"{ns}/*/*/model"]},
        {"id": "watch", "messages": ["query", "reply"], "key_exprs": [f"{ns}/*/*/metrics"]},
    ]
    for rule in rules:
        rule.setdefault("flows", both)
        rule["permission"] = "allow"
    subjects = [{"id": role, "usernames": [role]} for role in ROLES]
    asking = ["ask", "hear_load", "receive_load"]
    policies = [
        {"id": "routers", "subjects": ["router"], "rules": ["routers"]},
        {"id": "service", "subjects": ["service"], "rules": ["serve", "report_load", "load_listeners"]},
        {"id": "robot", "subjects": ["robot"], "rules": asking},
        {"id": "operator", "subjects": ["operator"], "rules": [*asking, "push_models", "watch"]},
    ]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _json5(path: Path, heading: str, config: dict) -> None:
    """A zenoh config (JSON is JSON5) with a comment saying what it is for; it holds a password."""
    _write_secret(path, f"// {heading}\n{json.dumps(config, indent=2)}\n".encode())


def write_security(
    directory: str | Path,
    router_endpoints: list[str] | None = None,
    namespace: str = DEFAULT_NAMESPACE,
) -> SecurityFiles:
    """Write CA, router certificate, users and the four zenoh configs into ``directory``.

    ``router_endpoints`` (``tls/HOST:PORT``, default tls/localhost:7447) are where instances and
    clients connect; the router certificate is valid for their hosts. Each router listens on every
    interface at the first endpoint's port (``pickgraph router --listen`` overrides it)."""
    Keys(namespace)  # a namespace that is no key expression fails here, not in the router's config
    endpoints = list(router_endpoints or [DEFAULT_ROUTER_ENDPOINT])
    hosts = _hosts_of(endpoints)
    out = Path(directory).resolve()
    out.mkdir(parents=True, exist_ok=True)
    ca_pem, ca_key, router_pem, router_key = _certificates(hosts)
    (out / "ca.pem").write_bytes(ca_pem)
    (out / "router.pem").write_bytes(router_pem)
    _write_secret(out / "ca.key", ca_key)
    _write_secret(out / "router.key", router_key)
    passwords = {role: secrets.token_urlsafe(24) for role in ROLES}
    _write_secret(out / "users.txt", "".join(f"{u}:{p}\n" for u, p in passwords.items()).encode())

    tls_common = {"root_ca_certificate": str(out / "ca.pem"), "verify_name_on_connect": True}
    port = endpoints[0].rsplit(":", 1)[1]
    router = {
        "mode": "router",
        "listen": {"endpoints": [f"tls/[::]:{port}"]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    **tls_common,
                    "listen_certificate": str(out / "router.pem"),
                    "listen_private_key": str(out / "router.key"),
                },
            },
            "auth": {
                "usrpwd": {
                    "user": "router",
                    "password": passwords["router"],
                    "dictionary_file": str(out / "users.txt"),
                }
            },
        },
        "access_control": _access_control(namespace),
    }

    def member(role: str) -> dict:
        return {
            "mode": "client",
            "connect": {"endpoints": endpoints},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {
                "link": {"protocols": ["tls"], "tls": tls_common},
                "auth": {"usrpwd": {"user": role, "password": passwords[role]}},
            },
        }

    files = SecurityFiles(
        out, out / "router.json5", out / "instance.json5", out / "robot.json5", out / "operator.json5"
    )
    _json5(files.router_config, "pickgraph router --zenoh-config router.json5", router)
    _json5(files.instance_config, "pickgraph serve --zenoh-config instance.json5", member("service"))
    _json5(files.robot_config, "a robot: decide/perceive/info --zenoh-config robot.json5", member("robot"))
    _json5(files.operator_config, "pickgraph rollout --zenoh-config operator.json5", member("operator"))
    return files


def init_security(directory: Path, router_endpoints: list[str] | None, namespace: str) -> int:
    """``pickgraph serve --init-security DIR``: write the files, say how to use them; an exit code."""
    try:  # the flags, before any file is written
        _hosts_of(list(router_endpoints or [DEFAULT_ROUTER_ENDPOINT]))
        writable(directory, "--init-security", folder=True)
    except ValueError as exc:  # a FlagError too
        print(f"pickgraph serve: {exc}", file=sys.stderr)
        return 2
    try:
        files = write_security(directory, router_endpoints, namespace)
    except (OSError, ValueError) as exc:
        print(f"pickgraph serve: cannot write the security files: {exc}", file=sys.stderr)
        return 2
    d = files.directory
    print(
        f"pickgraph serve: wrote a CA, the router certificate, users and zenoh configs to {d}\n"
        f"  routers:   pickgraph router --zenoh-config {files.router_config}\n"
        f"  instances: pickgraph serve --zenoh-config {files.instance_config}\n"
        f"  robots:    pickgraph decide --zenoh-config {files.robot_config} ...\n"
        f"  roll-out:  pickgraph rollout --zenoh-config {files.operator_config} --model ...\n"
        f"Copy each config with ca.pem to its machine only; {d / 'ca.key'} stays off the fleet."
    )
    return 0


def open_to_model_pushes(settings: ServiceSettings) -> str | None:
    """Why an instance with ``accept_models`` must not start as configured, or None.

    Whoever reaches an accepting instance can replace its model. Loopback reaches this machine
    only; any other listener (an address, 0.0.0.0, [::], a host name, or zenoh's own default of
    every interface when a config file names none) is open to the network unless the session's
    zenoh config enforces access control. A client-mode instance listens on nothing: its routers'
    access control (``--init-security``) decides who may push."""
    import zenoh

    from pickgraph.service.zenoh_adapter import zenoh_config

    try:
        config = zenoh_config(settings)
    except (zenoh.ZError, OSError, ValueError):
        return None  # a config zenoh refuses: the session's own opening says why
    if json.loads(config.get_json("access_control")).get("enabled") is True:
        return None
    mode = json.loads(config.get_json("mode")) or "peer"
    listen = json.loads(config.get_json("listen/endpoints"))
    if isinstance(listen, dict):  # zenoh's default: one list per mode
        listen = listen.get(mode, [])
    exposed = [str(ep) for ep in listen if not _loopback(str(ep))]
    if not exposed:
        return None
    return (
        f"--accept-models on {', '.join(exposed)} (not loopback) without access control lets anyone "
        "who reaches it replace the model: write TLS, passwords and access control with "
        "--init-security DIR and start with --zenoh-config DIR/instance.json5, listen on loopback "
        "(--listen tcp/127.0.0.1:PORT), or give --insecure-accept-models to take that risk"
    )


def _loopback(endpoint: str) -> bool:
    try:
        return parse_endpoint(endpoint, listen=True).loopback
    except ValueError:  # a locator pickgraph does not read: count it as open
        return False
