"""What every console script shares, as python-can's scripts share can/cli.py: the
--config and --rig arguments, and one path from flags into the config with one
precedence: configs/default.yaml < the --config file < flags. A flag names the config
key it sets ("run.period_s"); a flag not given (None) leaves the key alone. Exit codes,
the same for every script: 0 done (and SAFE), 1 a run that ended in FAULT (or a result
that is not what was asked, e.g. a campaign with detections missed), 2 a user mistake
(nothing armed, nothing written), 3 an internal error, 4 a rig still driven after the
service disarmed it."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import textwrap
import threading
import time
import traceback
import warnings
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NoReturn

from heli_hil.config import Config, load_config
from heli_hil.errors import EXIT_INTERNAL, EXIT_REFUSED

CONFIG_HELP = "YAML merged over configs/default.yaml, key by key (flags override it)"
BUS_HELP = "python-can channel: vcan0, can0, udp_multicast[:GROUP], virtual (docs/protocol.md)"


def summary(doc: str | None) -> str:
    """The first paragraph of a module's docstring as one line: what a console script's
    --help says it does (whole sentences, never its first line cut mid-sentence)."""
    return " ".join((doc or "").strip().split("\n\n")[0].replace("`", "").split())


class HelpFormatter(argparse.HelpFormatter):
    """argparse's help, its lines broken at spaces only, never at a hyphen: a subcommand
    or an option (`clear-faults`, `--wait-for-subscriber`) stays whole on one line,
    where a search of the help finds it."""

    def _split_lines(self, text: str, width: int) -> list[str]:
        return textwrap.wrap(" ".join(text.split()), width, break_on_hyphens=False)

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        return textwrap.fill(" ".join(text.split()), width, initial_indent=indent,
                             subsequent_indent=indent, break_on_hyphens=False)  # fmt: skip


class RawDescriptionHelpFormatter(argparse.RawDescriptionHelpFormatter, HelpFormatter):
    """The description and epilog as written, the arguments' help as HelpFormatter's."""


class Parser(argparse.ArgumentParser):
    """argparse with a command-line mistake in one line (exit 2), pointing at --help,
    and HelpFormatter's lines (its subparsers' too) unless told otherwise. Parsing also
    silences library warnings for the rest of the run (a user of a console script reads
    one line per problem, not numpy's source lines), unless Python's own -W or
    PYTHONWARNINGS asked for them."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def parse_known_args(self, *args: Any, **kwargs: Any) -> Any:
        if not sys.warnoptions:
            warnings.simplefilter("ignore")
        return super().parse_known_args(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message} (see {self.prog} --help)\n")
        sys.exit(EXIT_REFUSED)


def add_config_argument(p: argparse.ArgumentParser, **kw: Any) -> None:
    p.add_argument("--config", type=Path, help=CONFIG_HELP, **kw)


def add_bus_argument(p: argparse.ArgumentParser, note: str = "", **kw: Any) -> None:
    """--bus, the CAN channel, with the script's own `note` (whose bus, its default)."""
    p.add_argument("--bus", help=f"{BUS_HELP}; {note}" if note else BUS_HELP, **kw)


def positive(text: str) -> float:
    """An argparse type: a positive, finite number of seconds (or a scale)."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0.0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, not {text!r}")
    return value


def existing_file(text: str) -> Path:
    """An argparse type: a file that exists (--weights: refused when missing, whichever
    controller flies, not found missing only by the one that reads it)."""
    path = Path(text)
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{text}: no such file")
    return path


def path_flag(path: Path | None) -> str | None:
    """A path flag as a config value: absolute, so that it means the caller's folder and
    not the folder of the config file it overrides."""
    return None if path is None else str(path.resolve())


def add_rig_argument(p: argparse.ArgumentParser, **kw: Any) -> None:
    p.add_argument("--rig", help="rig name in telemetry keys (default: service.rig)", **kw)


def flag_overrides(flags: Mapping[str, Any]) -> dict[str, Any]:
    """Nested config overrides from dotted keys; None values are flags not given."""
    out: dict[str, Any] = {}
    for dotted, value in flags.items():
        if value is None:
            continue
        *parents, leaf = dotted.split(".")
        node = out
        for name in parents:
            node = node.setdefault(name, {})
        node[leaf] = value
    return out


def config_from(path: Path | None, flags: Mapping[str, Any] | None = None) -> Config:
    """The run's config: defaults, then the --config file, then the flags."""
    over = flag_overrides(flags or {})
    return load_config(path, over or None)


Main = Callable[[Sequence[str] | None], int]
EXIT_INTERRUPTED = 130  # a Ctrl-C that ended the script, as the shell reports it


def console_script(main: Main, prog: str) -> Callable[[Sequence[str] | None], NoReturn]:
    """The console script of `main` (what pyproject.toml's [project.scripts] names):
    `main`'s exit code, however it ends (a return, sys.exit, argparse), through `leave`."""

    def script(argv: Sequence[str] | None = None) -> NoReturn:
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code  # type: ignore[assignment]
        except BaseException as exc:  # a Ctrl-C or a bug: Python's own end, if it can
            if not leftover_threads():
                raise
            traceback.print_exc()
            code = EXIT_INTERRUPTED if isinstance(exc, KeyboardInterrupt) else EXIT_INTERNAL
        leave(prog, code)

    return script


# how long `leave` waits for threads that are ending anyway: a Zenoh subscriber's
# callback thread ('pyo3-closure') busy in a callback when its session closed ends
# about 0.28 s later, whatever its queue held (300 or 5000 samples)
GRACE_S = 1.0


def leftover_threads(grace_s: float = 0.0) -> list[threading.Thread]:
    """The threads still alive that Python would wait for at exit (not daemons), after
    waiting up to `grace_s` in all for them to end. heli_hil starts none it does not
    join: past the grace, these are a controller's (or a plugin's) left over."""
    main = threading.main_thread()
    deadline = time.monotonic() + grace_s
    left = [t for t in threading.enumerate() if t is not main and not t.daemon]
    for t in left:
        t.join(max(0.0, deadline - time.monotonic()))
    return [t for t in left if t.is_alive()]


def leave(prog: str, code: int | str | None) -> NoReturn:
    """End the process with `code` (as sys.exit takes it). Where threads are left over
    (`leftover_threads`, past GRACE_S), which would keep it alive for ever after the rig
    was made safe and the log written, even past SIGTERM, name them in one line and end
    then (os._exit, after flushing)."""
    left = leftover_threads(GRACE_S)
    if not left:
        sys.exit(code)
    if isinstance(code, str):  # sys.exit's message
        print(code, file=sys.stderr)
    status = code if isinstance(code, int) else 0 if code is None else 1  # as sys.exit
    counts = Counter(t.name for t in left)
    names = ", ".join(f"{n!r}" + (f" (x{k})" if k > 1 else "") for n, k in counts.items())
    print(f"{prog}: ending without waiting for {len(left)} thread(s) still running that "
          f"{prog} did not start: {names}", file=sys.stderr)  # fmt: skip
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):  # a reader gone (| head), or closed
            stream.flush()
    os._exit(status)
