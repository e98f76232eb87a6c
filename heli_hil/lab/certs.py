"""The lab's certificates (`heli-lab certs`, docs/lab.md): one lab CA, and a certificate
for each rig, station and operator, as SROS2's keystore gives each participant its own.

Layout of a lab directory: `ca.pem`, `ca.key`, `router.pem|.key`, and
`rigs/<name>.pem|.key`, `stations/<name>.pem|.key`, `operators/<name>.pem|.key`. Every key
is Ed25519 (PKCS#8 PEM, unencrypted), created 0600 and never printed. A certificate's
subject is `CN=<name>, OU=<role>, O=heli_hil lab`; Zenoh's access control knows a client
by its certificate's common name, so a name is one participant across all roles."""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric import ed25519
from cryptography.x509.oid import NameOID

from heli_hil.errors import HeliError

ROLES = ("rig", "station", "operator")
ROUTER = "router"  # the router's own certificate (server side of every TLS link)
ORGANIZATION = "heli_hil lab"
NAME_RE = re.compile(r"^[A-Za-z0-9_-]+$")  # as service.rig: a key-expression chunk
CA_DAYS = 3650
LEAF_DAYS = 825


class CertError(HeliError, ValueError):
    """A lab directory, name or certificate that is not what it must be."""


def role_dir(role: str) -> str:
    """The folder of a role's certificates in the lab directory: rigs, stations, ..."""
    return f"{role}s"


def cert_path(lab: Path, role: str, name: str) -> Path:
    return lab / role_dir(role) / f"{name}.pem"


def key_path(lab: Path, role: str, name: str) -> Path:
    return lab / role_dir(role) / f"{name}.key"


def _write_key(path: Path, key: ed25519.Ed25519PrivateKey) -> None:
    """The key as PKCS#8 PEM in a file created 0600 (never world-readable, not even for
    a moment: the mode is given to open(2), not set afterwards)."""
    pem = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(pem)


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def _name(cn: str, role: str) -> x509.Name:
    return x509.Name([
        x509.NameAttribute(NameOID.COMMON_NAME, cn),
        x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, role),
        x509.NameAttribute(NameOID.ORGANIZATION_NAME, ORGANIZATION),
    ])  # fmt: skip


def _validity(builder: x509.CertificateBuilder, days: int) -> x509.CertificateBuilder:
    now = dt.datetime.now(dt.UTC)
    return builder.not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(
        now + dt.timedelta(days=days)
    )


@dataclass(frozen=True)
class CA:
    """The lab CA: its certificate and its signing key."""

    cert: x509.Certificate
    key: ed25519.Ed25519PrivateKey

    @classmethod
    def create(cls, lab: Path) -> CA:
        """A new CA in `lab` (ca.pem, ca.key); refused if the directory has one."""
        if (lab / "ca.key").exists() or (lab / "ca.pem").exists():
            raise CertError(f"{lab} already has a lab CA (ca.pem): use it, or a new directory")
        key = ed25519.Ed25519PrivateKey.generate()
        name = x509.Name([
            x509.NameAttribute(NameOID.COMMON_NAME, "heli_hil lab CA"),
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, ORGANIZATION),
        ])  # fmt: skip
        builder = _validity(x509.CertificateBuilder(), CA_DAYS)
        cert = (
            builder.subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(
                digital_signature=False, content_commitment=False, key_encipherment=False,
                data_encipherment=False, key_agreement=False, key_cert_sign=True,
                crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), False)
            .sign(key, None)
        )  # fmt: skip
        _write_key(lab / "ca.key", key)
        _write_cert(lab / "ca.pem", cert)
        return cls(cert, key)

    @classmethod
    def load(cls, lab: Path) -> CA:
        try:
            cert = x509.load_pem_x509_certificate((lab / "ca.pem").read_bytes())
            key = serialization.load_pem_private_key((lab / "ca.key").read_bytes(), None)
        except OSError as exc:
            raise CertError(f"{lab}: no lab CA there ({exc.strerror}: {exc.filename})") from None
        except ValueError as exc:
            raise CertError(f"{lab}: the lab CA cannot be read ({exc})") from None
        if not isinstance(key, ed25519.Ed25519PrivateKey):
            raise CertError(f"{lab}/ca.key: not an Ed25519 key")
        return cls(cert, key)

    def issue(self, lab: Path, role: str, name: str, hosts: Iterable[str] = ()) -> Path:
        """A key and a certificate for `name` in `role`, signed by this CA; returns the
        certificate's path. Refused if the name is taken, in any role (the router's
        access control knows a client only by its common name). The router's names
        localhost and 127.0.0.1, and `hosts` (names or addresses clients dial)."""
        if role not in (*ROLES, ROUTER):
            raise CertError(f"unknown role {role!r} (one of {', '.join(ROLES)})")
        if not NAME_RE.match(name):
            raise CertError(f"{role} name {name!r}: use letters, digits, '_' and '-' only")
        taken = [r for r, n, _ in members(lab) if n == name]
        if role != ROUTER and (taken or name == ROUTER):
            raise CertError(f"the name {name!r} is taken ({taken[0] if taken else ROUTER})")
        key = ed25519.Ed25519PrivateKey.generate()
        alt: list[x509.GeneralName] = [x509.DNSName(name)]
        if role == ROUTER:
            alt = [_alt_name(h) for h in ("localhost", "127.0.0.1", *hosts)]
        builder = _validity(x509.CertificateBuilder(), LEAF_DAYS)
        cert = (
            builder.subject_name(_name(name, role)).issuer_name(self.cert.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName(alt), critical=False)
            .add_extension(x509.ExtendedKeyUsage([
                x509.ExtendedKeyUsageOID.SERVER_AUTH, x509.ExtendedKeyUsageOID.CLIENT_AUTH,
            ]), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                self.key.public_key()), critical=False)
            .sign(self.key, None)
        )  # fmt: skip
        if role == ROUTER:
            kp, cp = lab / "router.key", lab / "router.pem"
        else:
            kp, cp = key_path(lab, role, name), cert_path(lab, role, name)
        if kp.exists():
            raise CertError(f"{kp} exists: remove it first to issue a new key")
        _write_key(kp, key)
        _write_cert(cp, cert)
        return cp


def _alt_name(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        if not re.match(r"^[A-Za-z0-9.-]+$", host):
            raise CertError(f"router host {host!r}: not a host name or IP address") from None
        return x509.DNSName(host)


def read_cert(path: Path) -> x509.Certificate:
    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except OSError as exc:
        raise CertError(f"{path}: cannot read ({exc.strerror})") from None
    except ValueError as exc:
        raise CertError(f"{path}: not a PEM certificate ({exc})") from None


def common_name(cert: x509.Certificate) -> str:
    attrs = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(attrs[0].value) if attrs else ""


def signed_by(cert: x509.Certificate, ca: x509.Certificate) -> bool:
    """Whether `ca` issued `cert` (the signature checks out with its key)."""
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        return False
    return True


def members(lab: Path) -> Iterator[tuple[str, str, Path]]:
    """(role, name, certificate path) of every participant's certificate in `lab`."""
    for role in ROLES:
        folder = lab / role_dir(role)
        if folder.is_dir():
            for pem in sorted(folder.glob("*.pem")):
                yield role, pem.stem, pem


def verified_members(lab: Path) -> dict[str, list[str]]:
    """Role -> names of the participants in `lab` whose certificates the lab CA signed
    with the common name and role of their file; CertError naming the first that is not."""
    ca = read_cert(lab / "ca.pem")
    out: dict[str, list[str]] = {r: [] for r in ROLES}
    for role, name, pem in members(lab):
        cert = read_cert(pem)
        ou = cert.subject.get_attributes_for_oid(NameOID.ORGANIZATIONAL_UNIT_NAME)
        if not signed_by(cert, ca):
            raise CertError(f"{pem}: not signed by the lab CA {lab / 'ca.pem'}")
        if common_name(cert) != name or not ou or ou[0].value != role:
            raise CertError(f"{pem}: its subject is not CN={name}, OU={role}")
        out[role].append(name)
    return out


def make_lab(
    lab: Path, participants: Iterable[tuple[str, str]], router_hosts: Iterable[str] = ()
) -> list[Path]:
    """The lab directory: a CA and the router's certificate when there is none yet, and
    a certificate for each (role, name); returns the certificates written."""
    lab.mkdir(parents=True, exist_ok=True)
    written = []
    if (lab / "ca.pem").exists():
        ca = CA.load(lab)
    else:
        ca = CA.create(lab)
        written.append(lab / "ca.pem")
    if not (lab / "router.pem").exists():
        written.append(ca.issue(lab, ROUTER, ROUTER, router_hosts))
    for role, name in participants:
        written.append(ca.issue(lab, role, name))
    return written
