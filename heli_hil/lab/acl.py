"""Access control as data (docs/lab.md, "Access control"): a YAML of roles and their
permissions over key expressions, turned into Zenoh's `access_control` config for the
router, with one subject per participant (its certificate's common name), as SROS2 turns
a permissions file into DDS-Security's governance. Default: deny."""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ConfigDict, ValidationError, field_validator

from heli_hil.config import describe
from heli_hil.errors import HeliError
from heli_hil.lab.certs import ROLES

# each permission as Zenoh messages, (message, flow) seen from the router: ingress is
# what the participant sends, egress what the router sends it
PERMISSIONS: dict[str, tuple[tuple[str, str], ...]] = {
    # a publisher also learns of the subscribers (its matching status)
    "publish": (("put", "ingress"), ("declare_subscriber", "egress")),
    "subscribe": (("declare_subscriber", "ingress"), ("put", "egress")),
    "token": (("liveliness_token", "ingress"),),
    "watch": (
        ("declare_liveliness_subscriber", "ingress"), ("liveliness_token", "egress"),
        ("liveliness_query", "ingress"), ("reply", "egress"),
    ),
}  # fmt: skip


class AclError(HeliError, ValueError):
    """An access-control file that is not valid, naming what is wrong."""


class RolePermissions(BaseModel):
    model_config = ConfigDict(extra="forbid")
    publish: list[str] = []
    subscribe: list[str] = []
    token: list[str] = []
    watch: list[str] = []

    @field_validator("publish", "subscribe", "token", "watch")
    @classmethod
    def _key_exprs(cls, keys: list[str]) -> list[str]:
        for k in keys:
            if not k or k.startswith("/") or k.endswith("/") or " " in k:
                raise ValueError(f"{k!r} is not a key expression")
        return keys


class Acl(BaseModel):
    model_config = ConfigDict(extra="forbid")
    roles: dict[str, RolePermissions]

    @field_validator("roles")
    @classmethod
    def _known_roles(cls, roles: dict[str, RolePermissions]) -> dict[str, RolePermissions]:
        for r in roles:
            if r not in ROLES:
                raise ValueError(f"unknown role {r!r} (one of {', '.join(ROLES)})")
        return roles


def shipped_acl() -> Path:
    return Path(str(resources.files("heli_hil.configs") / "lab" / "acl.yaml"))


def load_acl(path: Path | None = None) -> Acl:
    """The roles' permissions from `path` (default: the shipped configs/lab/acl.yaml)."""
    path = path or shipped_acl()
    try:
        data = yaml.safe_load(path.read_text())
        return Acl.model_validate(data)
    except OSError as exc:
        raise AclError(f"{path}: cannot read ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise AclError(f"{path}: not YAML ({' '.join(str(exc).split())})") from None
    except ValidationError as exc:
        raise AclError(f"{path}: {describe(exc, Acl)}") from None


def access_control(acl: Acl, members: dict[str, list[str]]) -> dict[str, Any]:
    """Zenoh's access_control section: for each role, permission and participant (role ->
    names), an allow rule on that participant's keys ({name} filled in), each bound to
    that participant's subject (its certificate's common name); everything else denied."""
    rules: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    names = [name for role in ROLES for name in members.get(role, [])]
    subjects = [{"id": name, "cert_common_names": [name]} for name in names]
    for role, perms in acl.roles.items():
        for name in members.get(role, []):
            for perm, messages in PERMISSIONS.items():
                own = getattr(perms, perm)
                if not own:
                    continue
                for flow in ("ingress", "egress"):
                    msgs = [m for m, f in messages if f == flow]
                    if not msgs:
                        continue
                    # what the router tells a publisher of the subscribers is theirs
                    # ({name} a wildcard): a station's `heli/*/state` matches a rig's key
                    fill = "*" if (perm, flow) == ("publish", "egress") else name
                    keys = [k.replace("{name}", fill) for k in own]
                    rid = f"{role}/{name}/{perm}/{flow}"
                    rules.append({
                        "id": rid, "messages": msgs, "flows": [flow],
                        "permission": "allow", "key_exprs": keys,
                    })  # fmt: skip
                    policies.append({"rules": [rid], "subjects": [name]})
    return {
        "enabled": True, "default_permission": "deny",
        "rules": rules, "subjects": subjects, "policies": policies,
    }  # fmt: skip


def table(acl: Acl) -> str:
    """The roles' permissions as a markdown table (what docs/lab.md shows)."""
    rows = ["| role | " + " | ".join(PERMISSIONS) + " |", "|---" * (len(PERMISSIONS) + 1) + "|"]
    for role, perms in acl.roles.items():
        cells = [", ".join(f"`{k}`" for k in getattr(perms, p)) or "-" for p in PERMISSIONS]
        rows.append(f"| {role} | " + " | ".join(cells) + " |")
    return "\n".join(rows)
