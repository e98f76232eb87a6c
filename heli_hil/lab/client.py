"""A lab client's Zenoh settings (docs/lab.md): with `lab.enabled`, the service and the
tools are clients of the lab router over TLS, presenting their certificate from the lab
CA (mutual TLS) and checking the router's against it. This module finds the files; it
needs no cryptography (the service imports it)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import zenoh

from heli_hil.config import Config, ConfigError

RIG_DIRS = ("rigs",)  # heli_hil.lab.certs.role_dir of the roles: a service is a rig,
STATION_DIRS = ("stations", "operators")  # a tool a station or an operator
STATION_TOKEN = "lab/station/{name}"  # what a station's tool declares while it runs


@dataclass(frozen=True)
class LabClient:
    """Who joins the lab router, where, and with which files."""

    name: str
    router: str
    ca: Path
    cert: Path
    key: Path

    def apply(self, c: zenoh.Config) -> None:
        """Make `c` a TLS client of the router (no listening, no scouting)."""
        c.insert_json5("mode", '"client"')
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("listen/endpoints", "[]")
        c.insert_json5("connect/endpoints", json.dumps([self.router]))
        tls = {
            "root_ca_certificate": str(self.ca), "connect_certificate": str(self.cert),
            "connect_private_key": str(self.key), "enable_mtls": True,
            "verify_name_on_connect": True,
        }  # fmt: skip
        for k, v in tls.items():
            c.insert_json5(f"transport/link/tls/{k}", json.dumps(v))

    @property
    def token(self) -> str:
        return STATION_TOKEN.format(name=self.name)


def lab_client(
    cfg: Config, name: str | None, what: str = "lab.name", dirs: tuple[str, ...] = STATION_DIRS
) -> LabClient | None:
    """The lab client `name` (a rig: service.rig, in `rigs/`; a station or operator:
    lab.name, in `dirs`) of this config, or None when the lab is off; ConfigError naming
    a missing file."""
    lab = cfg.lab
    if not lab.enabled:
        return None
    if name is None:
        raise ConfigError(f"{what}: the lab needs this participant's name (its certificate's)")
    found = None
    if lab.dir is not None:
        base = cfg.resolve(lab.dir)
        found = next((base / d for d in dirs if (base / d / f"{name}.pem").exists()), None)
        if found is None and None in (lab.cert, lab.key):
            flags = "--rig" if dirs == RIG_DIRS else "--station|--operator"
            raise ConfigError(
                f"{what} {name!r}: no certificate {name}.pem in {base}/{{{','.join(dirs)}}}"
                f" (make one: heli-lab certs --out {base} {flags} {name})"
            )

    def pick(explicit: Path | None, default: Path | None) -> Path:
        path = cfg.resolve(explicit) if explicit is not None else default
        assert path is not None  # LabConfig: a lab directory, or all three files
        if not path.is_file():
            raise ConfigError(f"lab: {path} does not exist")
        return path

    base = cfg.resolve(lab.dir) if lab.dir is not None else None
    return LabClient(
        name=name, router=lab.router,
        ca=pick(lab.ca, base / "ca.pem" if base else None),
        cert=pick(lab.cert, found / f"{name}.pem" if found else None),
        key=pick(lab.key, found / f"{name}.key" if found else None),
    )  # fmt: skip
