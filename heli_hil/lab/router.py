"""The lab router (`heli-lab router`, docs/lab.md): eclipse-zenoh's router mode in a
process of its own, listening on `lab.router` over TLS with client certificates required
(mutual TLS against the lab CA), and access control from the roles' permissions
(heli_hil.lab.acl) for the participants whose certificates are in the lab directory.
A client without a certificate from the lab CA is refused at the TLS handshake; one
with a certificate but not in the directory may connect and do nothing (deny)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import zenoh

from heli_hil.config import Config, ConfigError
from heli_hil.lab.acl import access_control, load_acl
from heli_hil.lab.certs import verified_members
from heli_hil.telemetry import TelemetryError, lease, zenoh_reason


@dataclass(frozen=True)
class RouterPlan:
    """What the router is told: its endpoint, its files, and its access control."""

    endpoint: str
    ca: Path
    cert: Path
    key: Path
    members: dict[str, list[str]]
    access_control: dict
    lease_s: float  # telemetry.lease_s: a frozen router is seen gone by its clients then

    def zenoh_config(self) -> zenoh.Config:
        c = zenoh.Config()
        c.insert_json5("mode", '"router"')
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("scouting/gossip/enabled", "false")
        c.insert_json5("listen/endpoints", json.dumps([self.endpoint]))
        c.insert_json5("connect/endpoints", "[]")
        tls = {
            "root_ca_certificate": str(self.ca), "listen_certificate": str(self.cert),
            "listen_private_key": str(self.key), "enable_mtls": True,
        }  # fmt: skip
        for k, v in tls.items():
            c.insert_json5(f"transport/link/tls/{k}", json.dumps(v))
        c.insert_json5("access_control", json.dumps(self.access_control))
        lease(c, self.lease_s)
        return c


def plan(cfg: Config) -> RouterPlan:
    """The router of this config's lab; ConfigError naming what is missing."""
    if cfg.lab.dir is None:
        raise ConfigError("lab.dir: the router needs the lab directory (heli-lab certs --out DIR)")
    lab = cfg.resolve(cfg.lab.dir)
    for f in ("ca.pem", "router.pem", "router.key"):
        if not (lab / f).is_file():
            raise ConfigError(f"lab.dir {lab}: no {f} (make the lab: heli-lab certs --out {lab})")
    members = verified_members(lab)
    acl = load_acl(cfg.resolve(cfg.lab.acl) if cfg.lab.acl is not None else None)
    return RouterPlan(
        endpoint=cfg.lab.router, ca=lab / "ca.pem", cert=lab / "router.pem",
        key=lab / "router.key", members=members, access_control=access_control(acl, members),
        lease_s=cfg.telemetry.lease_s,
    )  # fmt: skip


def open_router(p: RouterPlan) -> zenoh.Session:
    """The router, listening once this returns (close the session to stop it)."""
    try:
        return zenoh.open(p.zenoh_config())
    except Exception as exc:
        why = zenoh_reason(exc)
        raise TelemetryError(f"cannot start the lab router on {p.endpoint}: {why}") from None
