"""`heli-lab`: the lab network's certificates and router (docs/lab.md).

heli-lab certs  --out DIR [--rig NAME ...] [--station NAME ...] [--operator NAME ...]
heli-lab router --config lab.yaml   (eclipse-zenoh's router, mutual TLS, access control)
heli-lab acl    [--config lab.yaml] [--table] (the access control the router applies)
heli-lab estop  --rig NAME --operator-key KEY --cert CERT  (a signed E-stop, docs/estop.md)
"""

from __future__ import annotations

import argparse
import json
import signal
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from heli_hil.commandline import (
    Parser,
    add_config_argument,
    config_from,
    console_script,
    positive,
    summary,
)
from heli_hil.console import fail
from heli_hil.errors import EXIT_FAULT, HeliError

if TYPE_CHECKING:
    from heli_hil.lab.router import RouterPlan

PROG = "heli-lab"
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"  # the local service's, as heli-telemetry's


def cmd_certs(args: argparse.Namespace) -> int:
    from heli_hil.lab.certs import make_lab

    people = [("rig", n) for n in args.rig or []]
    people += [("station", n) for n in args.station or []]
    people += [("operator", n) for n in args.operator or []]
    try:
        written = make_lab(args.out, people, args.router_host or [])
    except OSError as exc:
        why = f"{exc.strerror}: {exc.filename}"
        return fail(PROG, HeliError(f"--out {args.out}: cannot write ({why})"))
    for path in written:  # certificates only: a key is never printed
        print(f"{PROG}: wrote {path} (key {path.with_suffix('.key').name}, 0600)")
    if not written:
        print(f"{PROG}: {args.out} is up to date (nothing asked for)")
    return 0


def _router_config(args: argparse.Namespace) -> RouterPlan:
    from heli_hil.lab.router import plan

    return plan(config_from(args.config, {"lab.router": args.listen}))


def cmd_router(args: argparse.Namespace) -> int:
    from heli_hil.lab.router import open_router

    p = _router_config(args)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    session = open_router(p)
    who = ", ".join(f"{r}s {len(n)}" for r, n in p.members.items())
    print(f"{PROG}: router listening on {p.endpoint} (mutual TLS, CA {p.ca}; {who}); "
          "Ctrl-C to stop", flush=True)  # fmt: skip
    try:
        stop.wait()
    finally:
        session.close()
    print(f"{PROG}: router stopped", flush=True)
    return 0


def cmd_acl(args: argparse.Namespace) -> int:
    if args.table:  # the roles' permissions, as docs/lab.md shows them
        from heli_hil.lab.acl import load_acl, table

        cfg = config_from(args.config)
        print(table(load_acl(cfg.resolve(cfg.lab.acl) if cfg.lab.acl is not None else None)))
        return 0
    print(json.dumps(_router_config(args).access_control, indent=2))
    return 0


def operator_message(rig: str, key_path: Path, cert_path: Path) -> tuple[str, bytes]:
    """(operator, the signed E-stop for `rig`); EstopError naming what does not fit."""
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey
    from cryptography.hazmat.primitives.serialization import Encoding, PublicFormat
    from cryptography.x509.oid import NameOID

    from heli_hil.lab.estop import (
        NAME,
        OPERATOR_OU,
        Estop,
        EstopError,
        load_certificate,
        load_signing_key,
        sign,
        timestamp_now,
    )  # fmt: skip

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


def cmd_estop(args: argparse.Namespace) -> int:
    from heli_hil.lab.client import lab_client
    from heli_hil.lab.estop import send
    from heli_hil.telemetry import key, open_session

    operator, message = operator_message(args.rig, args.operator_key, args.cert)
    cfg = config_from(args.config, {
        "telemetry.listen": [], "telemetry.connect": args.connect or [DEFAULT_CONNECT],
    })  # fmt: skip
    # in the lab, it joins the router as the operator who signs (operators/<CN of --cert>),
    # never as lab.name: a station's certificate may not put an E-stop (configs/lab/acl.yaml)
    client = lab_client(cfg, operator, "--cert's operator", dirs=("operators",))
    session = open_session(cfg.telemetry, client)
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


def parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description=summary(__doc__))
    sub = p.add_subparsers(dest="command", required=True)
    c = sub.add_parser(
        "certs", help="Make the lab CA (once) and certificates.",
        description="Make the lab CA (once, with the router's certificate) and a key and "
        "certificate for each rig, station and operator named.",
    )  # fmt: skip
    c.add_argument("--out", type=Path, required=True, help="the lab directory")
    c.add_argument("--rig", action="append", metavar="NAME", help="a rig's certificate")
    c.add_argument("--station", action="append", metavar="NAME", help="a station's certificate")
    c.add_argument("--operator", action="append", metavar="NAME",
                   help="an operator's certificate")  # fmt: skip
    c.add_argument("--router-host", action="append", metavar="HOST",
                   help="a name or address clients dial the router at, besides localhost and "
                   "127.0.0.1 (only when the CA is made)")  # fmt: skip
    for name, text in (
        ("router", "Run the lab router: Zenoh's router mode, mutual TLS, access control."),
        ("acl", "Print the access control the router applies (Zenoh JSON), or the table."),
    ):
        s = sub.add_parser(name, help=text, description=text)
        add_config_argument(s)
        s.add_argument("--listen", help="the router's endpoint (default: lab.router)")
    sub.choices["acl"].add_argument(
        "--table", action="store_true", help="the roles' permissions as a markdown table"
    )
    e = sub.add_parser("estop", help="Send a signed E-stop to a rig.",
                       description="Send a signed E-stop to a rig (docs/estop.md).")  # fmt: skip
    e.add_argument("--rig", required=True, help="the rig to stop (its service.rig)")
    e.add_argument("--operator-key", type=Path, required=True,
                   help="the operator's Ed25519 private key (PEM)")  # fmt: skip
    e.add_argument("--cert", type=Path, required=True,
                   help="the operator's certificate (OU=operator, its Ed25519 key)")  # fmt: skip
    e.add_argument("--connect", action="append",
                   help=f"Zenoh endpoint without the lab (default {DEFAULT_CONNECT})")  # fmt: skip
    e.add_argument("--wait", type=positive, default=5.0,
                   help="seconds to wait for the rig's intake (default 5)")  # fmt: skip
    add_config_argument(e)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        commands = {"certs": cmd_certs, "router": cmd_router, "acl": cmd_acl, "estop": cmd_estop}
        return commands[args.command](args)
    except HeliError as exc:
        return fail(PROG, exc)


script = console_script(main, PROG)  # [project.scripts]

if __name__ == "__main__":
    script()
