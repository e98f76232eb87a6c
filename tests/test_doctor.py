"""`heli-hil doctor`: what this machine gives the real-time loop, as root here and as an
unprivileged user (setpriv: uid nobody, no capabilities but reading files, this
machine's RLIMIT_RTPRIO 0 and RLIMIT_MEMLOCK 8 MiB), as real processes."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from heli_hil import cli

DOCTOR = [sys.executable, "-m", "heli_hil", "doctor"]
# uid nobody, keeping only CAP_DAC_READ_SEARCH: it reads the venv under /root, and is
# refused everything the loop asks for (FIFO, mlockall, writing /dev/cpu_dma_latency)
NOBODY = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups",
          "--inh-caps=-all,+dac_read_search", "--ambient-caps=+dac_read_search"]  # fmt: skip
root = pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("setpriv"),
                          reason="needs root (and setpriv) to check both sides")  # fmt: skip


def doctor(*args: str, prefix: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    return subprocess.run([*prefix, *DOCTOR, *args], capture_output=True, text=True,
                          timeout=60, cwd="/")  # fmt: skip


def rt_kernel() -> bool:
    return Path("/sys/kernel/realtime").exists() or "PREEMPT_RT" in os.uname().version.split()


@root
def test_root_is_given_what_the_loop_asks_for():
    """As root (CAP_SYS_NICE, CAP_IPC_LOCK, owner of /dev/cpu_dma_latency) the three
    requests are granted though RLIMIT_RTPRIO is 0 here; the loop not pinned (and no
    CPU isolated, no PREEMPT_RT, where so) are warnings with their fix; nothing
    missing: exit 0."""
    run = doctor("--json")
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    got = {c["name"]: c for c in out["checks"]}
    assert out["ok"] is True
    verdicts = {n: c["verdict"] for n, c in got.items()}
    assert verdicts == {
        "kernel": "OK" if rt_kernel() else "WARN",
        "sched_fifo": "OK",
        "memlock": "OK",
        "cpu_dma_latency": "OK",
        "isolation": "WARN",  # service.realtime.cpu is not set by default
        "timer_slack": "OK",
    }
    assert "SCHED_FIFO 80 granted" in got["sched_fifo"]["detail"]
    assert "CAP_SYS_NICE" in got["sched_fifo"]["detail"]
    assert got["timer_slack"]["detail"].startswith("0 us")  # a real-time task has no slack
    if not rt_kernel():
        assert "PREEMPT_RT" in got["kernel"]["fix"]
    assert "service.realtime.cpu: " in got["isolation"]["fix"]
    if not Path("/sys/devices/system/cpu/isolated").read_text().strip():
        assert "isolcpus=" in got["isolation"]["fix"] and "nohz_full=" in got["isolation"]["fix"]
    assert all(c["fix"] is None for c in got.values() if c["verdict"] == "OK")


@root
def test_an_unprivileged_user_gets_each_refusal_and_its_fix(tmp_path):
    """As nobody, with a config that pins the loop to a CPU this machine lacks and a
    busy wait shorter than the timer slack: SCHED_FIFO, mlockall, the latency hold and
    the pin are MISSING, each with its one-line fix (limits.conf, a udev rule, the
    group, the CPUs there are); the slack is a WARN; exit 1."""
    cpu = max(os.sched_getaffinity(0)) + 1
    cfg = tmp_path / "rt.yaml"
    cfg.write_text(f"service:\n  realtime:\n    cpu: {cpu}\n    spin_s: 0.00001\n")
    run = doctor("--config", str(cfg), prefix=tuple(NOBODY))
    assert run.returncode == 1, run.stdout + run.stderr
    lines = run.stdout.splitlines()
    rows = {ln.split()[1]: (ln.split()[0], lines[i + 1].strip()) for i, ln in enumerate(lines)
            if ln.startswith("  ") and not ln.strip().startswith("fix:")}  # fmt: skip
    assert rows["sched_fifo"][0] == "MISSING"
    assert "'@realtime - rtprio 99' to /etc/security/limits.conf" in rows["sched_fifo"][1]
    assert "usermod -aG realtime" in rows["sched_fifo"][1]
    assert rows["memlock"][0] == "MISSING"
    assert "'@realtime - memlock unlimited' to /etc/security/limits.conf" in rows["memlock"][1]
    assert rows["cpu_dma_latency"][0] == "MISSING"
    assert 'KERNEL=="cpu_dma_latency", GROUP="realtime", MODE="0660"' in rows["cpu_dma_latency"][1]
    assert rows["isolation"][0] == "MISSING"
    assert f"affinity to CPU {cpu} refused" in run.stdout
    assert rows["isolation"][1].startswith("fix: service.realtime.cpu: one of ")
    assert rows["timer_slack"][0] == "WARN"  # 50 us default slack, 10 us busy wait
    assert "service.realtime.spin_s above" in rows["timer_slack"][1]
    assert "RLIMIT_RTPRIO 0/0, no CAP_SYS_NICE" in run.stdout
    assert lines[-1] == ("heli-hil doctor: MISSING sched_fifo, memlock, cpu_dma_latency, "
                         "isolation (2 warnings)")  # fmt: skip


def test_bad_flags_and_config_are_one_line(capsys, tmp_path):
    """A bad flag or config for doctor is one line naming it, exit 2; a command line
    without `doctor` first is heli-hil's own, as before."""
    with pytest.raises(SystemExit) as exc:
        cli.main(["doctor", "--bogus"])
    err = capsys.readouterr().err
    assert exc.value.code == 2
    assert err.count("\n") == 1 and "heli-hil doctor: error:" in err and "--bogus" in err
    assert cli.main(["doctor", "--config", str(tmp_path / "none.yaml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "none.yaml" in err and "cannot read" in err
    bad = tmp_path / "bad.yaml"
    bad.write_text("service:\n  realtime:\n    spin_s: -1\n")
    assert cli.main(["doctor", "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "spin_s" in err
    with pytest.raises(SystemExit) as exc:
        cli.main(["--bogus"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("heli-hil: error:") and "--bogus" in err
