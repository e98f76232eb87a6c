"""`heli-hil doctor`: what this machine gives the real-time loop, item by item, with the
one-line fix for each that falls short (as ros2_control documents for its real-time
nodes: a group `realtime`, its limits in /etc/security/limits.conf, a udev rule).

    heli-hil doctor [--config FILE] [--json]

It asks for what the service asks for at the start of a flight (`service.realtime`),
through heli_hil.rt's own calls, and gives it back. MISSING: the service asks for it
and this machine refuses it (the loop would fly without it, and say so). WARN: it would
help the loop and is not here (a PREEMPT_RT kernel, an isolated CPU). Exit codes: 0
nothing MISSING, 1 something MISSING, 2 a mistake on the command line or in the config.
"""

from __future__ import annotations

import json
import os
import platform
import resource
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from heli_hil.commandline import (
    Parser,
    RawDescriptionHelpFormatter,
    add_config_argument,
    config_from,
)
from heli_hil.config import RealtimeConfig
from heli_hil.console import fail, plural
from heli_hil.errors import EXIT_FAULT, EXIT_SAFE, HeliError
from heli_hil.rt import LATENCY, lock_memory, pin, set_fifo, undo_realtime, unlock_memory

PROG = "heli-hil doctor"
OK, WARN, MISSING = "OK", "WARN", "MISSING"
CAP_IPC_LOCK, CAP_SYS_NICE = 14, 23  # linux/capability.h
GROUP = "realtime"  # ros2_control's group for the real-time limits
JOIN = (f"(and the user in group {GROUP}: sudo groupadd -f {GROUP}; sudo usermod -aG "
        f"{GROUP} $USER), then log in again")  # fmt: skip
LIMITS = "/etc/security/limits.conf"
UDEV_RULE = f'KERNEL=="cpu_dma_latency", GROUP="{GROUP}", MODE="0660"'


@dataclass(frozen=True)
class Check:
    """One item: its verdict (OK, WARN, MISSING), what was found, and the fix if any."""

    name: str
    verdict: str
    detail: str
    fix: str | None = None


def _read(path: str) -> str:
    """A kernel file's text, stripped ('' where it does not exist)."""
    try:
        return Path(path).read_text().strip()
    except OSError:
        return ""


def _capable(bit: int) -> bool:
    """Whether this process holds capability `bit` (in its effective set)."""
    for line in _read("/proc/self/status").splitlines():
        if line.startswith("CapEff:"):
            return bool(int(line.split()[1], 16) >> bit & 1)
    return False


def _limit(which: int, unit: int = 1, suffix: str = "") -> str:
    """An rlimit as soft/hard, each in `unit`s or `unlimited`."""
    values = resource.getrlimit(which)
    return "/".join(
        "unlimited" if v == resource.RLIM_INFINITY else f"{v / unit:g}{suffix}" for v in values
    )


def _cpus(cpulist: str) -> set[int]:
    """The CPUs of a kernel cpulist ("1", "2-3,5"; "": none)."""
    out: set[int] = set()
    for part in filter(None, cpulist.split(",")):
        lo, _, hi = part.partition("-")
        out.update(range(int(lo), int(hi or lo) + 1))
    return out


def _slack_ns() -> int:
    return int(_read("/proc/self/timerslack_ns") or 0)


def kernel() -> Check:
    """PREEMPT_RT, as the kernel says (/sys/kernel/realtime, or its version string)."""
    words = platform.version().split()
    model = next((w for w in ("PREEMPT_RT", "PREEMPT_DYNAMIC", "PREEMPT") if w in words), None)
    detail = f"Linux {platform.release()}, {model or 'no preemption model in its version'}"
    if _read("/sys/kernel/realtime") == "1" or model == "PREEMPT_RT":
        return Check("kernel", OK, detail)
    fix = ("boot a PREEMPT_RT kernel (Ubuntu: sudo pro enable realtime-kernel; Debian: sudo "
           "apt install linux-image-rt-amd64)")  # fmt: skip
    return Check("kernel", WARN, f"{detail}: not PREEMPT_RT", fix)


def scheduling(cfg: RealtimeConfig) -> tuple[Check, int]:
    """SCHED_FIFO at the service's priority, asked for and given back; and the timer
    slack (ns) the loop sleeps with under it (a real-time task's is 0)."""
    prio = cfg.sched_fifo_priority
    if prio == 0:
        return Check("sched_fifo", OK, "not asked (service.realtime.sched_fifo_priority 0)"), (
            _slack_ns()
        )
    why = set_fifo(prio)
    slack = _slack_ns()
    undo_realtime()
    nice = "CAP_SYS_NICE" if _capable(CAP_SYS_NICE) else "no CAP_SYS_NICE"
    limits = f"RLIMIT_RTPRIO {_limit(resource.RLIMIT_RTPRIO)}, {nice}"
    if why is None:
        return Check("sched_fifo", OK, f"SCHED_FIFO {prio} granted ({limits})"), slack
    fix = f"add '@{GROUP} - rtprio 99' to {LIMITS} {JOIN}"
    return Check("sched_fifo", MISSING, f"{why} ({limits})", fix), slack


def memlock(cfg: RealtimeConfig) -> Check:
    """mlockall(MCL_CURRENT), asked for and given back. Granted under a finite limit is
    a WARN: the service (Zenoh, a controller, the log) locks more than this process."""
    if not cfg.mlockall:
        return Check("memlock", OK, "not asked (service.realtime.mlockall false)")
    why = lock_memory()
    unlock_memory()
    capable = _capable(CAP_IPC_LOCK)
    unlimited = resource.getrlimit(resource.RLIMIT_MEMLOCK)[0] == resource.RLIM_INFINITY
    lock = "CAP_IPC_LOCK" if capable else "no CAP_IPC_LOCK"
    limits = f"RLIMIT_MEMLOCK {_limit(resource.RLIMIT_MEMLOCK, 1 << 20, ' MiB')}, {lock}"
    fix = f"add '@{GROUP} - memlock unlimited' to {LIMITS} {JOIN}"
    if why is not None:
        return Check("memlock", MISSING, f"{why} ({limits})", fix)
    if capable or unlimited:
        return Check("memlock", OK, f"mlockall granted ({limits})")
    detail = f"mlockall granted here ({limits}); the service locks more than this process"
    return Check("memlock", WARN, detail, fix)


def cpu_latency(cfg: RealtimeConfig) -> Check:
    """/dev/cpu_dma_latency held at 0, as the service holds it, and let go."""
    if not cfg.hold_cpu_latency:
        return Check("cpu_dma_latency", OK, "not asked (service.realtime.hold_cpu_latency false)")
    why = LATENCY.hold()
    LATENCY.release()
    if why is None:
        return Check("cpu_dma_latency", OK, "/dev/cpu_dma_latency held at 0 us")
    fix = (f"put '{UDEV_RULE}' in /etc/udev/rules.d/99-cpu-dma-latency.rules and run sudo "
           f"udevadm trigger /sys/class/misc/cpu_dma_latency {JOIN}")  # fmt: skip
    return Check("cpu_dma_latency", MISSING, why, fix)


def isolation(cfg: RealtimeConfig) -> Check:
    """CPUs the kernel keeps other work off (isolcpus, nohz_full), and the one the loop
    is pinned to (`service.realtime.cpu`), pinned and let go."""
    isolated = _cpus(_read("/sys/devices/system/cpu/isolated"))
    params = [w for w in _read("/proc/cmdline").split()
              if w.split("=")[0] in ("isolcpus", "nohz_full", "rcu_nocbs")]  # fmt: skip
    where = f"isolated CPUs: {','.join(map(str, sorted(isolated))) or 'none'}"
    where += f" ({' '.join(params)})" if params else ""
    cpu = cfg.cpu if cfg.cpu is not None else max(isolated, default=(os.cpu_count() or 1) - 1)
    boot = (f"kernel parameters isolcpus={cpu} nohz_full={cpu} rcu_nocbs={cpu}, and "
            f"service.realtime.cpu: {cpu}")  # fmt: skip
    if cfg.cpu is None:
        detail = f"{where}; service.realtime.cpu not set: the loop shares every CPU"
        return Check(
            "isolation", WARN, detail, f"service.realtime.cpu: {cpu}" if isolated else boot
        )
    allowed = os.sched_getaffinity(0)
    why = pin(cfg.cpu)
    os.sched_setaffinity(0, allowed)
    if why is not None:
        fix = f"service.realtime.cpu: one of {','.join(map(str, sorted(allowed)))}"
        return Check("isolation", MISSING, f"{why}; {where}", fix)
    if cfg.cpu in isolated:
        return Check("isolation", OK, f"the loop pinned to CPU {cfg.cpu}; {where}")
    return Check(
        "isolation", WARN, f"the loop pinned to CPU {cfg.cpu}, not isolated; {where}", boot
    )


def timer_slack(cfg: RealtimeConfig, slack_ns: int) -> Check:
    """A sleep ends up to the timer slack late: does the busy wait (`spin_s`) cover it?"""
    detail = (f"{slack_ns / 1e3:g} us under the loop's scheduling (a sleep ends up to that "
              f"late); the busy wait covers the last {cfg.spin_s * 1e6:g} us")  # fmt: skip
    if slack_ns == 0 or slack_ns * 1e-9 < cfg.spin_s:
        return Check("timer_slack", OK, detail)
    fix = (f"service.realtime.spin_s above {slack_ns * 1e-9:g} s, or SCHED_FIFO granted (a "
           "real-time task sleeps with no slack)")  # fmt: skip
    return Check("timer_slack", WARN, detail, fix)


def checks(cfg: RealtimeConfig) -> list[Check]:
    """Every item, each asked for as the service asks and given back."""
    fifo, slack_ns = scheduling(cfg)
    return [kernel(), fifo, memlock(cfg), cpu_latency(cfg), isolation(cfg),
            timer_slack(cfg, slack_ns)]  # fmt: skip


def report(found: list[Check]) -> list[str]:
    """What a user reads: a line an item, its fix below it, then the verdict."""
    lines = [f"{PROG}: what this machine gives the real-time loop (service.realtime)"]
    for c in found:
        lines.append(f"  {c.verdict:<8} {c.name:<16} {c.detail}")
        if c.fix:
            lines.append(f"  {'':<8} {'':<16} fix: {c.fix}")
    missing = [c.name for c in found if c.verdict == MISSING]
    warned = sum(c.verdict == WARN for c in found)
    verdict = f"MISSING {', '.join(missing)}" if missing else "nothing missing"
    lines.append(f"{PROG}: {verdict} ({plural(warned, 'warning')})")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    p = Parser(prog=PROG, description=__doc__.replace("`", ""),
               formatter_class=RawDescriptionHelpFormatter)  # fmt: skip
    add_config_argument(p)
    p.add_argument("--json", action="store_true", help="the items as one JSON object")
    args = p.parse_args(argv)
    try:
        cfg = config_from(args.config).service.realtime
    except HeliError as exc:
        return fail(PROG, exc)
    found = checks(cfg)
    ok = all(c.verdict != MISSING for c in found)
    if args.json:
        print(json.dumps({"ok": ok, "checks": [asdict(c) for c in found]}, indent=2))
    else:
        print("\n".join(report(found)))
    return EXIT_SAFE if ok else EXIT_FAULT
