"""numba for the batch kernels (docs/campaigns.md, *Batches*), with a machine-code cache
that cannot go stale. numba checks a cached function against the stamp of its own file
only, but a kernel compiles functions of other files into itself (the plant's RK4 into
device_sim/kernel.py's, the laws into controllers/kernel.py's): an edit there would
leave the old code running in every batch, silently. So the cache lives in a folder
named by a hash of the package's sources (`numba.config.CACHE_DIR`, read as each kernel
is decorated): any edit compiles afresh, once. The folder is in the user's cache
(XDG_CACHE_HOME, else ~/.cache; under NUMBA_CACHE_DIR when that is set), writable
whoever installed the package; the newest
KEEP folders are kept. Import numba from here, before any `njit(cache=True)`."""

from __future__ import annotations

import hashlib
import importlib.util
import os
import shutil
from pathlib import Path

import numba

KEEP = 4  # cache folders kept: a few checkouts' kernels side by side
PACKAGES = ("heli_hil", "heli_hil.controllers", "heli_hil.device_sim")  # where kernels' code is


def roots() -> list[Path]:
    """The folders of PACKAGES (an editable install maps them apart)."""
    found = []
    for name in PACKAGES:
        spec = importlib.util.find_spec(name)
        assert spec is not None and spec.submodule_search_locations
        found.append(Path(next(iter(spec.submodule_search_locations))).resolve())
    return found


def sources_hash(folders: list[Path]) -> str:
    """A hash of numba's version and every Python source under `folders`, in a fixed
    order: what a kernel may have compiled into it (about 10 ms)."""
    h = hashlib.sha256(numba.__version__.encode())
    for root in folders:
        for path in sorted(root.rglob("*.py")):
            h.update(str(path.relative_to(root)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


def cache_dir() -> Path:
    """NUMBA_CACHE_DIR/heli_hil/HASH when that is set, else the user's cache's."""
    numba_dir = os.environ.get("NUMBA_CACHE_DIR")
    if numba_dir:
        return Path(numba_dir) / "heli_hil" / sources_hash(roots())
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "heli_hil" / "numba" / sources_hash(roots())


def _age(p: Path) -> float:
    """When a cache folder was last used; another process may have just removed it."""
    try:
        return p.stat().st_mtime
    except OSError:
        return 0.0


def _use(folder: Path) -> None:
    """Compile into `folder`; one that cannot be made (a read-only home) leaves numba
    its own cache beside the sources, where a stale kernel is possible again."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        os.utime(folder)  # its age: when it was last used
    except OSError:
        return
    for stale in sorted(folder.parent.iterdir(), key=_age, reverse=True)[KEEP:]:
        shutil.rmtree(stale, ignore_errors=True)
    numba.config.CACHE_DIR = str(folder)


_use(cache_dir())

__all__ = ["numba"]
