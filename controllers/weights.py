"""Compensator weight files for iPD-MFDDC (eq. 43): read and written here only."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml

from heli_hil.config import ConfigError, read_yaml

WEIGHTS_FORMAT = "heli_hil.mfdc_weights/1"
BASIS = ("e_theta", "e_psi", "de_theta", "de_psi", "int_e_theta", "int_e_psi")

Weights = tuple[tuple[float, ...], tuple[float, ...]]


def load_weights(path: Path) -> Weights:
    """The 2 x 6 compensator gain w_u^T from a weights file, checked."""
    data = read_yaml(path)
    if data.get("format") != WEIGHTS_FORMAT:
        raise ConfigError(f"{path}: format must be '{WEIGHTS_FORMAT}', got {data.get('format')!r}")
    if tuple(data.get("basis", ())) != BASIS:
        raise ConfigError(f"{path}: basis must be {list(BASIS)}")
    w = data.get("w_u")
    ok = (
        isinstance(w, list)
        and len(w) == 2
        and all(isinstance(r, list) and len(r) == len(BASIS) for r in w)
        and all(isinstance(v, int | float) and math.isfinite(v) for r in w for v in r)
    )
    if not ok:
        raise ConfigError(f"{path}: w_u must be 2 rows of {len(BASIS)} finite numbers")
    return (tuple(map(float, w[0])), tuple(map(float, w[1])))


def save_weights(path: Path, w_u: Weights, provenance: dict[str, Any]) -> None:
    """Write a weights file that load_weights reads, with where the weights came from."""
    doc = {
        "format": WEIGHTS_FORMAT,
        "basis": list(BASIS),
        "w_u": [list(map(float, w_u[0])), list(map(float, w_u[1]))],
        "provenance": provenance,
    }
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
