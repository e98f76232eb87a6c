"""What every console script shares: reporting a user mistake in one line, and claiming
an output folder before any work is done."""

import sys
import tempfile
from pathlib import Path

from heli_hil.errors import EXIT_REFUSED, HeliError


class OutputError(HeliError, ValueError):
    """An output path that cannot be written, named with the flag that gave it."""


def fail(prog: str, error: Exception) -> int:
    """Print `prog: error: <message>` as one line on stderr; returns EXIT_REFUSED (2)."""
    message = " ".join(str(error).split())
    print(f"{prog}: error: {message}", file=sys.stderr)
    return EXIT_REFUSED


def output_dir(path: Path, flag: str = "--out") -> Path:
    """`path` as a folder that exists and can be written (made if needed), checked
    before the work whose results go there; OutputError otherwise."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        raise OutputError(f"{flag} {path}: cannot write ({exc.strerror or exc})") from None
    return path


def output_file(path: Path, flag: str = "--out", *, how: str) -> Path:
    """`path` as a new file in a folder that can be written, checked before the work
    that writes it and without touching it; OutputError otherwise (an existing file is
    never written over: `how` says what to do instead)."""
    if path.exists():
        raise OutputError(f"{flag} {path} exists, and is never written over: {how}")
    try:
        with tempfile.TemporaryFile(dir=path.parent):
            pass
    except OSError as exc:
        raise OutputError(f"{flag} {path}: cannot write ({exc.strerror or exc})") from None
    return path


def plural(n: int, noun: str) -> str:
    """`n` and the noun, plural unless `n` is 1 ("1 rig", "3 rows")."""
    return f"{n} {noun}{'' if n == 1 else 's'}"
