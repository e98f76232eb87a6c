"""A lab's certificates for the tests and the E-stop benchmark, made with `cryptography`
in the layout that `heli-lab certs --out DIR` writes (docs/estop.md): DIR/ca.pem|.key,
DIR/<role>s/<name>.pem|.key, Ed25519 keys (PKCS#8 PEM, 0600), subject CN=<name>,
OU=<role>, O=heli_hil lab, CA-signed; and what `heli-lab certs` never makes, for the
refusals' tests: an ECDSA certificate, an expired one."""

import datetime as dt
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from cryptography.x509.oid import NameOID


def _name(cn: str, ou: str | None) -> x509.Name:
    attrs = [x509.NameAttribute(NameOID.COMMON_NAME, cn)]
    if ou:
        attrs.append(x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, ou))
    return x509.Name([*attrs, x509.NameAttribute(NameOID.ORGANIZATION_NAME, "heli_hil lab")])


def _write_key(key, path: Path) -> None:
    path.write_bytes(key.private_bytes(serialization.Encoding.PEM,
                                       serialization.PrivateFormat.PKCS8,
                                       serialization.NoEncryption()))  # fmt: skip
    path.chmod(0o600)


class Lab:
    """A CA in `root`, and the certificates it issues."""

    def __init__(self, root: Path, ca_name: str = "heli_hil lab CA"):
        self.root = root
        root.mkdir(parents=True, exist_ok=True)
        self.key = Ed25519PrivateKey.generate()
        now = dt.datetime.now(dt.UTC)
        self.cert = (
            x509.CertificateBuilder().subject_name(_name(ca_name, None))
            .issuer_name(_name(ca_name, None)).public_key(self.key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=365))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .sign(self.key, None)
        )  # fmt: skip
        self.ca = root / "ca.pem"
        self.ca.write_bytes(self.cert.public_bytes(serialization.Encoding.PEM))
        _write_key(self.key, root / "ca.key")

    def issue(self, role: str, name: str, *, ecdsa: bool = False, suffix: str = "",
              expired: bool = False) -> tuple[Path, Path]:  # fmt: skip
        """(certificate, key) of `name` in role `role` (rig, station, operator)."""
        key = ec.generate_private_key(ec.SECP256R1()) if ecdsa else Ed25519PrivateKey.generate()
        now = dt.datetime.now(dt.UTC)
        start = now - dt.timedelta(days=10 if expired else 0, minutes=5)
        cert = (
            x509.CertificateBuilder().subject_name(_name(name, role))
            .issuer_name(self.cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(start)
            .not_valid_after(now - dt.timedelta(days=1) if expired else now + dt.timedelta(days=30))
            .add_extension(x509.SubjectAlternativeName([x509.DNSName(name)]), critical=False)
            .sign(self.key, None)  # an Ed25519 CA: no separate hash
        )  # fmt: skip
        folder = self.root / f"{role}s"
        folder.mkdir(exist_ok=True)
        pem, kp = folder / f"{name}{suffix}.pem", folder / f"{name}{suffix}.key"
        pem.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        _write_key(key, kp)
        return pem, kp
