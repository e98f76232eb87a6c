"""`heli-lab`: the lab network's commands (docs/estop.md).

    heli-lab estop --rig NAME --operator-key KEY --cert CERT [--connect ENDPOINT]

`estop` signs an E-stop for rig NAME with the operator's Ed25519 key (KEY, whose
certificate CERT names the operator) and puts it on heli/NAME/estop, once the rig's
intake is there to take it. Exit codes: 0 sent, 2 a user mistake (one line), 1 no rig
took it within --wait seconds.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

import zenoh
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey
from cryptography.hazmat.primitives.serialization import Encoding, PublicFormat
from cryptography.x509.oid import NameOID

from heli_hil.commandline import (
    Parser,
    RawDescriptionHelpFormatter,
    add_config_argument,
    config_from,
    console_script,
    positive,
)
from heli_hil.config import ConfigError
from heli_hil.console import fail
from heli_hil.errors import EXIT_FAULT, HeliError
from heli_hil.lab.estop import (
    NAME,
    OPERATOR_OU,
    Estop,
    EstopError,
    load_certificate,
    load_signing_key,
    send,
    sign,
    timestamp_now,
)
from heli_hil.telemetry import key, open_session

PROG = "heli-lab"
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"  # the local service's, as heli-telemetry's


def parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description=__doc__, formatter_class=RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True, metavar="{estop}")
    e = sub.add_parser("estop", help="send a signed E-stop to a rig",
                       description="Send a signed E-stop to a rig (docs/estop.md).")  # fmt: skip
    e.add_argument("--rig", required=True, help="the rig to stop (its service.rig)")
    e.add_argument("--operator-key", type=Path, required=True,
                   help="the operator's Ed25519 private key (PEM)")  # fmt: skip
    e.add_argument("--cert", type=Path, required=True,
                   help="the operator's certificate (OU=operator, its Ed25519 key)")  # fmt: skip
    e.add_argument("--connect", action="append",
                   help=f"Zenoh endpoint (default {DEFAULT_CONNECT})")  # fmt: skip
    e.add_argument("--wait", type=positive, default=5.0,
                   help="seconds to wait for the rig's intake (default 5)")  # fmt: skip
    add_config_argument(e)
    return p


def operator_message(rig: str, key_path: Path, cert_path: Path) -> tuple[str, bytes]:
    """(operator, the signed E-stop for `rig`); EstopError naming what does not fit."""
    if not NAME.fullmatch(rig):
        raise EstopError(f"--rig {rig!r}: 1-63 of A-Z a-z 0-9 _ . -")
    cert = load_certificate(cert_path)
    signer = load_signing_key(key_path)
    ou = cert.subject.get_attributes_for_oid(NameOID.ORGANIZATIONAL_UNIT_NAME)
    if not ou or ou[0].value != OPERATOR_OU:
        raise EstopError(f"--cert {cert_path}: not an operator's certificate (OU=operator)")
    cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    operator = str(cn[0].value) if cn else ""
    public = cert.public_key()
    raw = (Encoding.Raw, PublicFormat.Raw)
    if not isinstance(public, Ed25519PublicKey) or (
        public.public_bytes(*raw) != signer.public_key().public_bytes(*raw)
    ):
        raise EstopError(f"--operator-key {key_path} is not the key of --cert {cert_path}")
    return operator, sign(Estop(rig, operator, timestamp_now(), 1), signer)


def estop(args: argparse.Namespace) -> int:
    operator, message = operator_message(args.rig, args.operator_key, args.cert)
    cfg = config_from(args.config, {
        "telemetry.listen": [], "telemetry.connect": args.connect or [DEFAULT_CONNECT],
    })  # fmt: skip
    session = open_session(cfg.telemetry)
    try:
        pub = session.declare_publisher(key(args.rig, "estop"))
        deadline = time.monotonic() + args.wait
        while not pub.matching_status.matching:  # the rig's intake must hear it
            if time.monotonic() >= deadline:
                print(f"{PROG}: no rig named {args.rig!r} takes E-stops within {args.wait:g} s "
                      "(is its service running with estop.enabled?)")  # fmt: skip
                return EXIT_FAULT
            time.sleep(0.005)
        send(session, message, args.rig)
        print(f"{PROG}: E-stop sent to {args.rig} by {operator}", flush=True)
    finally:
        session.close()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return estop(args)
    except (ConfigError, HeliError, zenoh.ZError) as exc:
        return fail(PROG, exc)


script = console_script(main, PROG)  # [project.scripts]

if __name__ == "__main__":
    script()
