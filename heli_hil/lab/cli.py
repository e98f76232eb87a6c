"""`heli-lab`: the lab network's certificates and router (docs/lab.md).

heli-lab certs  --out DIR [--rig NAME ...] [--station NAME ...] [--operator NAME ...]
heli-lab router --config lab.yaml   (eclipse-zenoh's router, mutual TLS, access control)
heli-lab acl    [--config lab.yaml] [--table] (the access control the router applies)
"""

from __future__ import annotations

import argparse
import json
import signal
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from heli_hil.commandline import Parser, add_config_argument, config_from, console_script, summary
from heli_hil.console import fail
from heli_hil.errors import HeliError

if TYPE_CHECKING:
    from heli_hil.lab.router import RouterPlan

PROG = "heli-lab"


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
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return {"certs": cmd_certs, "router": cmd_router, "acl": cmd_acl}[args.command](args)
    except HeliError as exc:
        return fail(PROG, exc)


script = console_script(main, PROG)  # [project.scripts]

if __name__ == "__main__":
    script()
