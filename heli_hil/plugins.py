"""Plug-ins by name through installed entry points, as python-can finds its interfaces:
the one loader behind the backends (group `heli_hil.backends`, heli_hil.backends) and the
controllers (group `heli_hil.controllers`, heli_hil.controllers.registry)."""

from __future__ import annotations

from importlib.metadata import EntryPoint, entry_points

from heli_hil.errors import HeliError


def registered(group: str) -> dict[str, EntryPoint]:
    """Every entry point of `group` this installation has, by name (the first of a name)."""
    found: dict[str, EntryPoint] = {}
    for ep in entry_points(group=group):
        found.setdefault(ep.name, ep)
    return found


def load(ep: EntryPoint, what: str, error: type[HeliError], kind: type) -> type:
    """The class `ep` names, a subclass of `kind`; one that does not load or is of another
    kind is `error` in one line naming `what` (never a traceback: a broken plug-in is a
    user's mistake)."""
    try:
        obj = ep.load()
    except Exception as exc:
        raise error(f"{what}: the installed entry point {ep.value} does not load: "
                    f"{type(exc).__name__}: {exc}") from None  # fmt: skip
    if not (isinstance(obj, type) and issubclass(obj, kind)):
        raise error(f"{what}: the installed entry point {ep.value} is not a "
                    f"{kind.__module__}.{kind.__qualname__}")  # fmt: skip
    return obj
