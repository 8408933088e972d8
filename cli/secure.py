"""``kobo secure init DIR``: Kobo's secure profile, one command away.

As rmw_zenoh's ``zenoh_security_tools`` does for ROS 2, one command writes everything a
stack needs to run over TLS with authenticated clients and a router that enforces an
access-control list (ACL), with absolute paths so that the files work from any directory::

    DIR/ca.pem                        the CA certificate every party trusts
    DIR/private/ca.key.pem            the CA's key (0600): keep it off the robot
    DIR/router.json5                  the router's session config: TLS listener, mutual TLS,
                                      user/password dictionary, ACL
    DIR/router.cert.pem, .key.pem     the router's certificate (SANs: loopback + --host)
    DIR/users.txt                     the user/password dictionary (0600)
    DIR/acl.json5                     the ACL alone, for review (router.json5 holds it too)
    DIR/clients/<name>.json5          a client session config per principal (0600)
    DIR/clients/<name>.cert.pem/.key.pem  its client certificate (CN = <name>)

Principals: one per service of the graph (``sim``, ``bridge``, ``perception``, ``skills``,
``adaptation``, ``learner``, ``teach``), ``mocap`` (the wrist-stream injectors),
``operator`` (a person with tools: may command) and ``observer`` (may watch only), one per
group of services ``kobo up --colocate`` runs in one process (they share a session, so a
principal: ``perception+adaptation`` by default, the members' rights together), and
``router`` (another stack's router, for meshing hosts).

Authentication is two factors per client: the TLS client certificate (mutual TLS) and the
user/password; an ACL subject is the pair (username, certificate common name), so a stolen
password without its key, or a key without its password, matches no subject. Routers match
by certificate only: zenoh's user/password is presented by the side that opens a link, so on
a router-to-router link only one side would see a username (measured with zenoh 1.10).

The ACL (default deny) is derived from the declarations of :mod:`kobo.common.keys`, never
written by hand: each topic's ``producers`` name who may ``put`` it (mapped to principals by
:data:`PRODUCER_ALIASES`), each queryable's ``server`` who may serve it. Everyone
authenticated may subscribe to ``kobo/**`` and watch liveliness; only the producers of
``sim/command`` and the operator may query (a query can reset the robot or switch a mode);
each service may declare only its own liveliness token. Measured with zenoh 1.10 here: a put
that its sender may not make is dropped at the router's ingress, and a session whose
credentials do not match is refused at ``zenoh.open``.

Errors: :class:`SecureProfileError` (a producer that names no principal, an existing
profile without ``--force``, a profile directory that is incomplete).
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import re
import secrets
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click

from kobo.common.errors import KoboError
from kobo.common.keys import EVERYTHING, QUERYABLES, ROOT, SIM_COMMAND, TOPICS, TopicSpec
from kobo.common.persist import atomic_write_text
from kobo.services.graph import GRAPH

__all__ = [
    "DEFAULT_GROUPS",
    "DEFAULT_SECURE_ENDPOINT",
    "HUMANS",
    "PRODUCER_ALIASES",
    "SecureProfile",
    "SecureProfileError",
    "acl",
    "client_names",
    "group_name",
    "init_profile",
    "principal_for",
    "publishers",
    "secure",
]

DEFAULT_SECURE_ENDPOINT = "tls/127.0.0.1:7447"
ROUTER = "router"
MOCAP = "mocap"
RECORDER = "record"  # `kobo record` (and `kobo up --mcap`): watches everything, puts nothing
HUMANS = ("operator", "observer")
OPERATOR, OBSERVER = HUMANS

# The producers' words of keys.py that are not service names, and the principal that puts
# for them. A new word must be added here: the test of this module fails until it is.
PRODUCER_ALIASES: dict[str, str | None] = {
    "injector": MOCAP,
    "console": "teach",
    "teacher console": "teach",
    "tools": OPERATOR,
    "users": OPERATOR,
    "oracles": OPERATOR,
    "task drivers": OPERATOR,
    "operator": OPERATOR,
    "everything": None,  # the subscription pattern: nobody publishes on it
}

_ALL_MESSAGES = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]
_CA_DAYS = 3650
_LEAF_DAYS = 825


class SecureProfileError(KoboError, ValueError):
    """The secure profile cannot be written or read (one line naming what and where)."""


# Services that `kobo up --colocate` may run in one process share one session, and so one
# principal: the union of the members' rights. The profile holds these groups' principals.
DEFAULT_GROUPS: tuple[tuple[str, ...], ...] = (("perception", "adaptation"),)


def group_name(members: Iterable[str]) -> str:
    """The principal (and supervisord program) of colocated services, in graph order."""
    order = [n.name for n in GRAPH]
    chosen = set(members)
    return "+".join(n for n in order if n in chosen)


def client_names(groups: Iterable[Iterable[str]] = DEFAULT_GROUPS) -> tuple[str, ...]:
    """Every client principal: the graph's services, the injectors, operator, observer,
    and one per group of colocated services."""
    services = [n.name for n in GRAPH if n.name != ROUTER]
    return (*services, MOCAP, RECORDER, *HUMANS, *(group_name(g) for g in groups))


def principal_for(node_name: str) -> str:
    """The principal a node of ``kobo up`` runs as (``inject-alice`` -> ``mocap``)."""
    if node_name.startswith("inject-"):
        return MOCAP
    return node_name


def _producer_words(spec: TopicSpec[Any]) -> list[str]:
    words = []
    for part in spec.producers.split(","):
        word = re.sub(r"\(.*?\)", "", part).replace("`", "").strip().lower()
        if word:
            words.append(word)
    return words


def publishers(spec: TopicSpec[Any]) -> set[str]:
    """The principals that may put ``spec``, read from its declared ``producers``."""
    services = set(client_names())
    out: set[str] = set()
    for word in _producer_words(spec):
        if word in services:
            out.add(word)
        elif word in PRODUCER_ALIASES:
            principal = PRODUCER_ALIASES[word]
            if principal is not None:
                out.add(principal)
        else:
            raise SecureProfileError(
                f"topic {spec.path!r}: producer {word!r} is neither a service nor an alias "
                "in kobo.cli.secure.PRODUCER_ALIASES"
            )
    return out


def _key(path: str) -> str:
    # Every cell: the policy is the same in each, and the cell stays a run-time choice.
    return f"{ROOT}/*/{path.replace('{subject}', '*')}"


def _rule(rule_id: str, messages: list[str], keys: Iterable[str], flows: list[str]) -> Any:
    return {
        "id": rule_id,
        "messages": messages,
        "flows": flows,
        "permission": "allow",
        "key_exprs": sorted(set(keys)),
    }


def acl(groups: Iterable[Iterable[str]] = DEFAULT_GROUPS) -> dict[str, Any]:
    """The router's ``access_control`` block, derived from keys.py (see the module doc)."""
    members = {group_name(g): group_name(g).split("+") for g in groups}
    names = client_names(members.values())
    puts: dict[str, set[str]] = {name: set() for name in names}
    for spec in TOPICS:
        if spec is EVERYTHING:
            continue
        for principal in publishers(spec):
            puts[principal].add(_key(spec.path))
    # The operator commands the robot too (a person at a terminal: `kobo sim` tools, stops).
    puts[OPERATOR].add(_key(SIM_COMMAND.path))
    commanders = publishers(SIM_COMMAND) | {OPERATOR}
    serves: dict[str, set[str]] = {name: set() for name in names}
    for q in QUERYABLES:
        serves[q.server].add(_key(q.path))
    for group, parts in members.items():
        for part in parts:
            puts[group] |= puts[part]
            serves[group] |= serves[part]
    commanders |= {g for g, parts in members.items() if commanders & set(parts)}
    all_queryables = {_key(q.path) for q in QUERYABLES}
    # ``**`` never matches the verbatim ``@alive`` chunk: the tokens are named on their own.
    everything = [f"{ROOT}/**", f"{ROOT}/*/@alive/*"]
    rules = [
        _rule(
            "watch-in",
            ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
            everything,
            ["ingress"],
        ),
        _rule(
            "watch-out",
            ["put", "liveliness_token", "declare_subscriber", "declare_queryable"],
            everything,
            ["egress"],
        ),
        _rule("router", _ALL_MESSAGES, ["**"], ["ingress", "egress"]),
        _rule("query-in", ["query"], all_queryables, ["ingress"]),
        _rule("query-out", ["reply"], all_queryables, ["egress"]),
    ]
    policies: list[dict[str, Any]] = [{"id": ROUTER, "rules": [ROUTER], "subjects": [ROUTER]}]
    subjects: list[dict[str, Any]] = [{"id": ROUTER, "cert_common_names": [ROUTER]}]
    for name in names:
        own = ["watch-in", "watch-out"]
        if puts[name]:
            rules.append(_rule(f"put-{name}", ["put"], puts[name], ["ingress"]))
            own.append(f"put-{name}")
        if serves[name]:
            rules.append(
                _rule(f"serve-{name}-in", ["declare_queryable", "reply"], serves[name], ["ingress"])
            )
            rules.append(_rule(f"serve-{name}-out", ["query"], serves[name], ["egress"]))
            own += [f"serve-{name}-in", f"serve-{name}-out"]
        if name in commanders:
            own += ["query-in", "query-out"]
        if name != OBSERVER:
            tokens = members.get(name, ["inject-$*" if name == MOCAP else name])
            rules.append(
                _rule(
                    f"alive-{name}",
                    ["liveliness_token"],
                    [f"{ROOT}/*/@alive/{token}" for token in tokens],
                    ["ingress"],
                )
            )
            own.append(f"alive-{name}")
        subjects.append({"id": name, "usernames": [name], "cert_common_names": [name]})
        policies.append({"id": name, "rules": own, "subjects": [name]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


# --- certificates ------------------------------------------------------------------------------
def _certificates() -> Any:
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ModuleNotFoundError as exc:
        raise SecureProfileError(
            "kobo secure needs the 'cryptography' package (pip install 'kobo[secure]')"
        ) from exc
    return x509, hashes, serialization, ec, ExtendedKeyUsageOID, NameOID


def _san(host: str) -> Any:
    x509 = _certificates()[0]
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


@dataclass(frozen=True)
class _Issued:
    key_pem: bytes
    cert_pem: bytes


class _Authority:
    """A self-signed CA (EC P-256) that issues router and client certificates."""

    def __init__(self) -> None:
        x509, hashes, serialization, ec, _, NameOID = _certificates()
        self._key = ec.generate_private_key(ec.SECP256R1())
        name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "kobo-ca")])
        now = datetime.datetime.now(datetime.UTC)
        self._cert = (
            x509.CertificateBuilder()
            .subject_name(name)
            .issuer_name(name)
            .public_key(self._key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=_CA_DAYS))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(
                x509.KeyUsage(
                    digital_signature=True,
                    key_cert_sign=True,
                    crl_sign=True,
                    content_commitment=False,
                    key_encipherment=False,
                    data_encipherment=False,
                    key_agreement=False,
                    encipher_only=False,
                    decipher_only=False,
                ),
                critical=True,
            )
            .add_extension(
                x509.SubjectKeyIdentifier.from_public_key(self._key.public_key()), critical=False
            )
            .sign(self._key, hashes.SHA256())
        )
        self.cert_pem: bytes = self._cert.public_bytes(serialization.Encoding.PEM)
        self.key_pem: bytes = _key_pem(self._key)

    def issue(self, common_name: str, hosts: Iterable[str] = (), server: bool = False) -> _Issued:
        x509, hashes, serialization, ec, EKU, NameOID = _certificates()
        key = ec.generate_private_key(ec.SECP256R1())
        now = datetime.datetime.now(datetime.UTC)
        usages = [EKU.SERVER_AUTH, EKU.CLIENT_AUTH] if server else [EKU.CLIENT_AUTH]
        builder = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)]))
            .issuer_name(self._cert.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=_LEAF_DAYS))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(self._key.public_key()),
                critical=False,
            )
        )
        sans = [_san(h) for h in hosts]
        if sans:
            builder = builder.add_extension(x509.SubjectAlternativeName(sans), critical=False)
        cert = builder.sign(self._key, hashes.SHA256())
        return _Issued(_key_pem(key), cert.public_bytes(serialization.Encoding.PEM))


def _key_pem(key: Any) -> bytes:
    _, _, serialization, _, _, _ = _certificates()
    pem: bytes = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    return pem


# --- the profile on disk -----------------------------------------------------------------------
def _write(path: Path, data: str | bytes, *, private: bool = False) -> None:
    text = data.decode("ascii") if isinstance(data, bytes) else data
    atomic_write_text(path, text)
    os.chmod(path, 0o600 if private else 0o644)


def _dump(tree: dict[str, Any]) -> str:
    return json.dumps(tree, indent=2) + "\n"


@dataclass(frozen=True)
class SecureProfile:
    """A profile directory written by :func:`init_profile` (paths are absolute)."""

    root: Path

    @classmethod
    def open(cls, directory: Path | str) -> SecureProfile:
        """The profile at ``directory``; SecureProfileError naming what is missing."""
        profile = cls(Path(directory).resolve())
        needed = [profile.router_config, profile.ca, *map(profile.client_config, client_names(()))]
        missing = [p for p in needed if not p.is_file()]
        if missing:
            raise SecureProfileError(
                f"{profile.root}: not a secure profile (missing {missing[0].name}); "
                "run `kobo secure init DIR`"
            )
        return profile

    @property
    def ca(self) -> Path:
        return self.root / "ca.pem"

    @property
    def router_config(self) -> Path:
        return self.root / "router.json5"

    def client_config(self, name: str) -> Path:
        return self.root / "clients" / f"{name}.json5"


def _tls_files(prefix: Path) -> tuple[Path, Path]:
    return prefix.with_name(prefix.name + ".cert.pem"), prefix.with_name(prefix.name + ".key.pem")


def init_profile(
    directory: Path | str,
    hosts: Iterable[str] = (),
    endpoint: str = DEFAULT_SECURE_ENDPOINT,
    force: bool = False,
    groups: Iterable[Iterable[str]] = DEFAULT_GROUPS,
) -> SecureProfile:
    """Write a complete secure profile to ``directory`` (see the module docstring).

    ``hosts`` are extra names or addresses the router is reached at (its certificate's SANs
    always hold 127.0.0.1, ::1 and localhost); ``endpoint`` is the router the client configs
    connect to (the services' ``--connect`` flag wins over it).
    """
    root = Path(directory).resolve()
    if (root / "router.json5").exists() and not force:
        raise SecureProfileError(f"{root}: a secure profile exists already (use --force)")
    groups = [tuple(g) for g in groups]
    known = {n.name for n in GRAPH if n.name != ROUTER}
    for group in groups:
        if len(set(group)) < 2 or not set(group) <= known:
            raise SecureProfileError(f"--colocate {','.join(group)}: name two or more services")
    acl_block = acl(groups)  # first: an undeclared producer fails before anything is written
    authority = _Authority()
    (root / "private").mkdir(parents=True, exist_ok=True)
    (root / "clients").mkdir(exist_ok=True)
    os.chmod(root / "private", 0o700)
    os.chmod(root / "clients", 0o700)
    _write(root / "ca.pem", authority.cert_pem)
    _write(root / "private" / "ca.key.pem", authority.key_pem, private=True)
    clients = client_names(groups)
    passwords = {name: secrets.token_urlsafe(24) for name in (*clients, ROUTER)}
    _write(
        root / "users.txt",
        "".join(f"{name}:{pw}\n" for name, pw in passwords.items()),
        private=True,
    )
    router_cert, router_key = _tls_files(root / "router")
    names = ["127.0.0.1", "::1", "localhost", *hosts]
    issued = authority.issue(ROUTER, dict.fromkeys(names), server=True)
    _write(router_cert, issued.cert_pem)
    _write(router_key, issued.key_pem, private=True)
    ca = str(root / "ca.pem")
    router_tree = {
        "mode": "router",
        "listen": {"endpoints": [endpoint]},
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    "root_ca_certificate": ca,
                    "listen_private_key": str(router_key),
                    "listen_certificate": str(router_cert),
                    "connect_private_key": str(router_key),
                    "connect_certificate": str(router_cert),
                    "enable_mtls": True,
                },
            },
            "auth": {
                "usrpwd": {
                    "dictionary_file": str(root / "users.txt"),
                    # presented when this router opens a link to another stack's router
                    "user": ROUTER,
                    "password": passwords[ROUTER],
                }
            },
        },
        "access_control": acl_block,
    }
    _write(root / "router.json5", _dump(router_tree), private=True)
    _write(root / "acl.json5", _dump({"access_control": acl_block}))
    for name in clients:
        cert_path, key_path = _tls_files(root / "clients" / name)
        leaf = authority.issue(name)
        _write(cert_path, leaf.cert_pem)
        _write(key_path, leaf.key_pem, private=True)
        tree = {
            "mode": "client",
            "connect": {"endpoints": [endpoint]},
            "transport": {
                "link": {
                    "protocols": ["tls"],
                    "tls": {
                        "root_ca_certificate": ca,
                        "connect_private_key": str(key_path),
                        "connect_certificate": str(cert_path),
                        "enable_mtls": True,
                    },
                },
                "auth": {"usrpwd": {"user": name, "password": passwords[name]}},
            },
        }
        _write(root / "clients" / f"{name}.json5", _dump(tree), private=True)
    return SecureProfile(root)


# --- command line ------------------------------------------------------------------------------
@click.group()
def secure() -> None:
    """The secure profile: TLS, client certificates, users and the router's ACL."""


@secure.command()
@click.argument("directory", type=click.Path(file_okay=False, path_type=Path))
@click.option(
    "--host",
    "hosts",
    multiple=True,
    help="A name or address the router is reached at from other hosts (repeatable).",
)
@click.option(
    "--endpoint",
    default=DEFAULT_SECURE_ENDPOINT,
    show_default=True,
    help="The router endpoint written into the client configs.",
)
@click.option(
    "--colocate",
    "groups",
    multiple=True,
    default=[",".join(g) for g in DEFAULT_GROUPS],
    show_default=True,
    help="Services that `kobo up --colocate` runs in one process: one principal (repeatable).",
)
@click.option("--force", is_flag=True, help="Overwrite an existing profile (new keys).")
def init(
    directory: Path, hosts: tuple[str, ...], endpoint: str, groups: tuple[str, ...], force: bool
) -> None:
    """Write a CA, certificates, users, the router's ACL and client configs to DIRECTORY."""
    if not endpoint.startswith("tls/"):
        raise click.UsageError(f"--endpoint {endpoint!r}: the secure profile listens on tls/")
    try:
        profile = init_profile(
            directory, hosts, endpoint, force, [tuple(g.split(",")) for g in groups if g]
        )
    except SecureProfileError as exc:
        raise click.ClickException(str(exc)) from exc
    except OSError as exc:
        raise click.ClickException(f"{directory}: cannot write ({exc.strerror})") from exc
    click.echo(f"secure profile in {profile.root}")
    click.echo(f"  router:  {profile.router_config}")
    names = ", ".join(p.stem for p in sorted((profile.root / "clients").glob("*.json5")))
    click.echo(f"  clients: {profile.root / 'clients'} ({names})")
    click.echo(f"run it:    kobo up --secure {profile.root}")
