"""Frame codecs generated from a DBC at import: one `struct` call and a few shifts per
frame instead of cantools' general bit packing, with cantools' own semantics.

cantools stays the DBC's reader (and the reference the tests hold these codecs to, frame
by frame); this module turns each message it loaded into Python source that unpacks the
byte-aligned signals with one precompiled `struct.Struct`, takes the others out with
shifts and masks, scales them as cantools' conversion does, and checks only the ranges
the raw field can exceed. Little-endian (Intel) integer and float signals, without
multiplexing: what heli.dbc uses; anything else is refused at import.
"""

from __future__ import annotations

import math
import struct
from collections import namedtuple
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from cantools.database.can import Message
from cantools.database.conversion import (
    BaseConversion,
    IdentityConversion,
    LinearIntegerConversion,
)

DECODE_TOLERANCE = 1e-9  # a decoded value this far past its declared range still passes
_ALIGNED = {8: "b", 16: "h", 32: "i", 64: "q"}


class CodecError(ValueError):
    """A value that cannot be encoded (out of its declared range, missing or unknown)."""


@dataclass(frozen=True)
class FrameCodec:
    """The generated codec of one message: `decode(data)` gives a named tuple of its
    signals (DBC order, scaled) and raises ValueError for values outside their declared
    range; `encode(**signals)`, every signal by name (or all in DBC order), gives the
    payload and raises CodecError (TypeError for a missing or unknown signal)."""

    name: str
    frame_id: int
    length: int
    is_fd: bool
    names: tuple[str, ...]
    decode: Callable[[bytes], Any]
    encode: Callable[..., bytes]


def _conversion(sig: Any) -> BaseConversion:
    """The numeric conversion of a signal, its value table left out (as cantools decodes
    with decode_choices=False)."""
    return BaseConversion.factory(scale=sig.scale, offset=sig.offset, is_float=sig.is_float)


def _scaled_expr(sig: Any, raw: str) -> str:
    conv = _conversion(sig)
    if isinstance(conv, IdentityConversion):
        return raw
    if isinstance(conv, LinearIntegerConversion):
        return f"({raw} * {conv.scale} + {conv.offset})"
    return f"({raw} * {conv.scale!r} + {conv.offset!r})"


def _raw_expr(sig: Any, value: str) -> str:
    """cantools' numeric_scaled_to_raw, inlined."""
    conv = _conversion(sig)
    if isinstance(conv, IdentityConversion):
        return value if sig.is_float else f"round({value})"
    if isinstance(conv, LinearIntegerConversion):
        return f"_lin_int({value}, {conv.scale}, {conv.offset})"
    inner = f"(({value}) - {conv.offset!r}) / {conv.scale!r}"
    return inner if sig.is_float else f"round({inner})"


def _lin_int(value: float, scale: int, offset: int) -> int:
    """cantools' LinearIntegerConversion.numeric_scaled_to_raw."""
    raw = value - offset
    quotient, remainder = divmod(raw, scale)
    return round(quotient if remainder == 0 else raw / scale)


def _raw_limits(sig: Any) -> tuple[float, float]:
    if sig.is_float:
        return -math.inf, math.inf
    if sig.is_signed:
        return -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    return 0, (1 << sig.length) - 1


def _scaled_limits(sig: Any) -> tuple[float, float]:
    lo, hi = _raw_limits(sig)
    a, b = lo * sig.scale + sig.offset, hi * sig.scale + sig.offset
    return min(a, b), max(a, b)


def compile_message(m: Message) -> FrameCodec:
    """The codec of one cantools message, generated as source and compiled once."""
    if m.is_multiplexed() or m.is_container:
        raise ValueError(f"{m.name}: multiplexed and container frames are not generated")
    sigs = list(m.signals)
    for s in sigs:
        if s.byte_order != "little_endian":
            raise ValueError(f"{m.name}.{s.name}: only little-endian signals are generated")
        if s.is_float and not (s.start % 8 == 0 and s.length in (32, 64)):
            raise ValueError(f"{m.name}.{s.name}: a float signal must be byte-aligned")
        if not s.name.isidentifier() or s.name.startswith("_"):
            raise ValueError(f"{m.name}.{s.name}: a signal's name must be an identifier")
    aligned = sorted(
        (i for i, s in enumerate(sigs) if s.start % 8 == 0 and s.length in _ALIGNED),
        key=lambda i: sigs[i].start,
    )
    fmt, pos = "<", 0
    for i in aligned:
        s = sigs[i]
        fmt += "x" * (s.start // 8 - pos)
        code = {32: "f", 64: "d"}[s.length] if s.is_float else _ALIGNED[s.length]
        fmt += code if s.is_signed or s.is_float else code.upper()
        pos = s.start // 8 + s.length // 8
    fmt += "x" * (m.length - pos)
    layout = struct.Struct(fmt)
    if layout.size != m.length:
        raise ValueError(f"{m.name}: overlapping signals")
    others = [i for i in range(len(sigs)) if i not in aligned]
    names = tuple(s.name for s in sigs)
    env: dict[str, Any] = {
        "_S": layout, "_T": namedtuple(m.name, names), "_lin_int": _lin_int,
        "CodecError": CodecError, "_pack_error": struct.error,
    }  # fmt: skip

    # -- decode: raw fields, scaling, the range checks the raw field can break --------
    dec = ["def decode(data):"]
    if aligned:
        dec.append("    " + "".join(f"r{i}, " for i in aligned) + "= _S.unpack(data)")
    if others:
        dec.append("    x = int.from_bytes(data, 'little')")
    for i in others:
        s = sigs[i]
        dec.append(f"    r{i} = (x >> {s.start}) & {(1 << s.length) - 1}")
        if s.is_signed:
            sb = 1 << (s.length - 1)
            dec.append(f"    r{i} = (r{i} ^ {sb}) - {sb}")
    for i, s in enumerate(sigs):
        dec.append(f"    v{i} = {_scaled_expr(s, f'r{i}')}")
        lo, hi = _scaled_limits(s)
        checks = []
        if s.minimum is not None and lo < s.minimum - DECODE_TOLERANCE:
            checks.append(f"v{i} < {s.minimum - DECODE_TOLERANCE!r}")
        if s.maximum is not None and hi > s.maximum + DECODE_TOLERANCE:
            checks.append(f"v{i} > {s.maximum + DECODE_TOLERANCE!r}")
        if checks:
            dec.append(f"    if {' or '.join(checks)}:")
            dec.append(
                f"        raise ValueError(f'{m.name}.{s.name} = {{v{i}}} outside "
                f"[{s.minimum}, {s.maximum}]')"
            )
    dec.append("    return _T(" + ", ".join(f"v{i}" for i in range(len(sigs))) + ")")

    # -- encode: by signal name; cantools' strict range check, scaled to raw, packed --
    enc = ["def encode(" + ", ".join(names) + "):"]
    for i, s in enumerate(sigs):
        enc.append(f"    _v{i} = {s.name}")
        enc.append(f"    _r{i} = {_raw_expr(s, f'_v{i}')}")
        tol = abs(s.scale) * 1e-6
        checks = []
        if s.minimum is not None:
            checks.append(f"_v{i} < {s.minimum - tol!r}")
        if s.maximum is not None:
            checks.append(f"_v{i} > {s.maximum + tol!r}")
        if i in others:
            lo, hi = _raw_limits(s)
            checks += [f"_r{i} < {lo}", f"_r{i} > {hi}"]
        if not checks:
            continue
        test = " or ".join(checks)
        choices = s.conversion.choices
        if choices:  # cantools skips the range check for a raw value in the value table
            env[f"_C{i}"] = frozenset(int(k) for k in choices)
            test = f"_r{i} not in _C{i} and ({test})"
        enc.append(f"    if {test}:")
        enc.append(
            f"        raise CodecError(f'{m.name}.{s.name}: {{_v{i}!r}} outside "
            f"[{s.minimum}, {s.maximum}]')"
        )
    enc.append("    try:")
    enc.append("        _data = _S.pack(" + ", ".join(f"_r{i}" for i in aligned) + ")")
    enc.append("    except _pack_error as _e:")
    enc.append(f"        raise CodecError(f'{m.name}: {{_e}}') from None")
    if others:
        bits = " | ".join(
            f"((_r{i} & {(1 << sigs[i].length) - 1}) << {sigs[i].start})" for i in others
        )
        enc.append("    _x = int.from_bytes(_data, 'little') | " + bits)
        enc.append(f"    _data = _x.to_bytes({m.length}, 'little')")
    enc.append("    return _data")

    source = "\n".join(dec + enc) + "\n"
    exec(compile(source, f"<{m.name} codec generated from the DBC>", "exec"), env)
    return FrameCodec(m.name, m.frame_id, m.length, m.is_fd, names, env["decode"], env["encode"])
