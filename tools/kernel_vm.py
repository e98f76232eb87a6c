"""`heli-kernel-vm`: run a command on a real Linux kernel with `vcan0`, for machines
whose own kernel has no AF_CAN. A stock Debian kernel boots under qemu (software
emulation, no network: `-nic none`) with this machine's root file system as its root
over 9p, creates `vcan0` (CAN FD, MTU 72, up), runs the command in the same folder and
powers off; the command's exit code is this program's.

    heli-kernel-vm [--timeout 900] -- .venv/bin/python -m pytest -m kernel_can

What it needs it gets with the ordinary package clients and caches
(~/.cache/heli_hil/kernel-vm): qemu-system-x86 (apt-get install, as root), the kernel
(`apt-get download linux-image-<version>-amd64-unsigned`, unpacked with dpkg -x) and
busybox-static (the initramfs's /init). Timing inside the guest means nothing: it is
emulated; real-time checks stay on the host (docs/protocol.md).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from heli_hil.commandline import Parser, console_script, positive, summary
from heli_hil.console import fail
from heli_hil.errors import HeliError

PROG = "heli-kernel-vm"
# what the guest needs (the order; init retries until every one is in)
MODULES = (
    "virtio", "virtio_ring", "virtio_pci_legacy_dev", "virtio_pci_modern_dev", "virtio_pci",
    "netfs", "fscache", "9pnet", "9pnet_virtio", "9p", "can", "can-raw", "can-dev", "vcan",
)  # fmt: skip
KERNEL_PACKAGE = re.compile(r"^linux-image-(\d+\.\d+\.\d+-\d+)-amd64-unsigned$")
INIT = """#!/bin/busybox sh
/bin/busybox --install -s /bin
mount -t proc proc /proc && mount -t sysfs sys /sys && mount -t devtmpfs dev /dev
left=$(cat /modules.order)
while [ -n "$left" ]; do  # passes until all are in: kernels differ in who needs whom
  next=
  for m in $left; do insmod /modules/$m.ko 2>/dev/null || next="$next $m"; done
  if [ "$(echo $next)" = "$(echo $left)" ]; then
    dmesg | tail -3; echo "heli-kernel-vm: cannot load$next"; poweroff -f
  fi
  left=$next
done
mount -t 9p -o trans=virtio,version=9p2000.L,msize=512000,cache=loose host /host || poweroff -f
for d in proc sys dev; do mount --bind /$d /host/$d; done
mkdir -p /host/dev/shm && mount -t tmpfs shm /host/dev/shm
mount -t tmpfs tmp "/host$HELI_VM_TMP"
chroot /host /bin/sh "$HELI_VM_SCRIPT" > /dev/ttyS0 2>&1
sync
poweroff -f
"""
# runs inside the guest, in the host's root: the bus, then the command
GUEST = """set -e
ip link set lo up
ip link add dev vcan0 type vcan
ip link set vcan0 mtu 72
ip link set vcan0 up
export TMPDIR={tmp} HOME={home} PATH={path} HELI_KERNEL_VM=guest HELI_READY_TIMEOUT_S=600
# the guest writes no bytecode: a .pyc written into the shared tree over 9p (cache=loose)
# can reach the host renamed but not yet filled ("marshal data too short")
export PYTHONDONTWRITEBYTECODE=1
cd {cwd}
set +e
{command}
echo $? > {rc}
"""


class VmError(HeliError, RuntimeError):
    """The guest could not be set up or did not finish, with the reason in one line."""


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "heli_hil" / "kernel-vm"


def _run(cmd: Sequence[str], what: str, cwd: Path | None = None) -> str:
    try:
        proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=900)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise VmError(f"{what}: {' '.join(cmd)} failed ({exc})") from None
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        raise VmError(f"{what}: {' '.join(cmd)} failed ({last})")
    return proc.stdout


def _apt_lists_ready() -> None:
    """apt knows no packages on a fresh machine until `apt-get update` ran once."""
    if not _run(["apt-cache", "search", "--names-only", "^busybox-static$"], "apt-cache"):
        _run(["apt-get", "update", "-qq"], "apt package lists")


def _apt(cmd: Sequence[str], what: str, cwd: Path | None = None) -> str:
    """An apt-get call, once more after `apt-get update` if it fails (stale lists name
    package versions the mirror no longer has)."""
    try:
        return _run(cmd, what, cwd)
    except VmError:
        _run(["apt-get", "update", "-qq"], "apt package lists")
        return _run(cmd, what, cwd)


def qemu() -> str:
    """qemu-system-x86_64, installed with apt-get when missing and allowed (root)."""
    found = shutil.which("qemu-system-x86_64")
    if found:
        return found
    if os.geteuid() != 0 or shutil.which("apt-get") is None:
        raise VmError("qemu-system-x86_64 is missing: install qemu-system-x86 (Debian/Ubuntu)")
    _apt_lists_ready()
    os.environ.setdefault("DEBIAN_FRONTEND", "noninteractive")
    _apt(["apt-get", "install", "-y", "-qq", "--no-install-recommends", "qemu-system-x86"],
         "installing qemu")  # fmt: skip
    return shutil.which("qemu-system-x86_64") or "qemu-system-x86_64"


def _download(package: str, into: Path) -> Path:
    """Unpack the .deb of `package` (apt-get download, dpkg -x) into `into`."""
    with tempfile.TemporaryDirectory() as tmp:
        os.chmod(tmp, 0o755)  # apt's sandbox user writes the file
        _apt(["apt-get", "download", "-qq", package], f"downloading {package}", cwd=Path(tmp))
        (deb,) = Path(tmp).glob("*.deb")
        _run(["dpkg", "-x", str(deb), str(into)], f"unpacking {package}")
    return into


def newest_kernel_package() -> str:
    out = _run(["apt-cache", "search", "--names-only", "^linux-image-.*-amd64-unsigned$"], "apt")
    names = [line.split(" - ")[0] for line in out.splitlines()]
    versions = [(m.group(1), n) for n in names if (m := KERNEL_PACKAGE.match(n))]
    if not versions:
        raise VmError("no linux-image-*-amd64-unsigned package in apt's lists")
    return max(versions, key=lambda v: tuple(int(x) for x in re.split(r"[.-]", v[0])))[1]


def assets(cache: Path) -> tuple[Path, Path]:
    """(kernel image, initramfs), fetched and built once into `cache` (again when this
    program's init or module list changes)."""
    build = hashlib.sha1((INIT + " ".join(MODULES)).encode()).hexdigest()[:12]
    kernel, initrd = cache / "vmlinuz", cache / f"initrd-{build}.cpio"
    if kernel.exists() and initrd.exists():
        return kernel, initrd
    if shutil.which("apt-get") is None or shutil.which("dpkg") is None:
        raise VmError("apt-get and dpkg are needed to fetch the kernel and busybox (Debian)")
    _apt_lists_ready()
    cache.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cache) as tmp:
        work = Path(tmp)
        pkg = _download(newest_kernel_package(), work / "kernel")
        (vmlinuz,) = (pkg / "boot").glob("vmlinuz-*")
        root = work / "initramfs"
        (root / "modules").mkdir(parents=True)
        for d in ("bin", "proc", "sys", "dev", "host"):
            (root / d).mkdir(exist_ok=True)
        for name in MODULES:
            found = list((pkg / "lib" / "modules").glob(f"*/kernel/**/{name}.ko"))
            if not found:
                raise VmError(f"the kernel package has no module {name}.ko")
            shutil.copy(found[0], root / "modules" / f"{name}.ko")
        (root / "modules.order").write_text("\n".join(MODULES) + "\n")
        bb = _download("busybox-static", work / "busybox") / "bin" / "busybox"
        shutil.copy(bb, root / "bin" / "busybox")
        (root / "init").write_text(INIT)
        (root / "init").chmod(0o755)
        files = sorted(str(p.relative_to(root)) for p in root.rglob("*"))
        with open(work / "initrd.cpio", "wb") as out:
            subprocess.run([str(bb), "cpio", "-o", "-H", "newc", "-R", "0:0"], cwd=root,
                           input="\n".join(files).encode(), stdout=out, check=True,
                           stderr=subprocess.DEVNULL)  # fmt: skip
        for old in cache.glob("initrd-*.cpio"):
            old.unlink()
        shutil.move(work / "initrd.cpio", initrd)
        shutil.move(vmlinuz, kernel)
    return kernel, initrd


def _idle() -> None:
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))


def run_in_vm(
    command: Sequence[str], *, timeout: float, cwd: Path, cache: Path, idle: bool = False
) -> int:
    """Boot the guest, run `command` in `cwd` with vcan0 up, and return its exit code;
    its output goes to this process's stdout as the guest prints it. With `idle` the
    guest gets only CPU time nothing else wants (SCHED_IDLE)."""
    qemu_bin = qemu()
    kernel, initrd = assets(cache)
    with tempfile.TemporaryDirectory(prefix="heli-vm-") as tmp:
        work = Path(tmp)
        (work / "tmp").mkdir()
        rc_file, script = work / "rc", work / "guest.sh"
        script.write_text(GUEST.format(
            tmp=work / "tmp", home=shlex.quote(str(Path.home())),
            path=shlex.quote(os.environ.get("PATH", "/usr/bin:/bin")),
            cwd=shlex.quote(str(cwd)), command=shlex.join(command), rc=rc_file,
        ))  # fmt: skip
        security = "passthrough" if os.geteuid() == 0 else "none"
        cmd = [
            qemu_bin, "-machine", "q35", "-cpu", "max", "-smp", "2", "-accel", "tcg,thread=multi",
            "-m", "3072", "-nic", "none", "-display", "none", "-monitor", "none",
            "-serial", "stdio", "-no-reboot", "-kernel", str(kernel), "-initrd", str(initrd),
            "-virtfs", f"local,path=/,mount_tag=host,security_model={security},multidevs=remap",
            "-append", f"console=ttyS0 quiet loglevel=1 panic=-1 HELI_VM_TMP={work / 'tmp'} "
            f"HELI_VM_SCRIPT={script}",
        ]  # fmt: skip
        try:
            subprocess.run(cmd, stdin=subprocess.DEVNULL, timeout=timeout, check=False,
                           preexec_fn=_idle if idle else None)  # fmt: skip
        except subprocess.TimeoutExpired:
            raise VmError(f"the guest did not finish within {timeout:g} s") from None
        if not rc_file.exists():
            raise VmError("the guest ended without running the command (see its output above)")
        return int(rc_file.read_text().strip() or 1)


def main(argv: Sequence[str] | None = None) -> int:
    p = Parser(prog=PROG, description=summary(__doc__))
    p.add_argument("--timeout", type=positive, default=900.0, help="seconds (default 900)")
    p.add_argument("--cache", type=Path, help=f"where the kernel is kept (default {cache_dir()})")
    p.add_argument(
        "--idle", action="store_true",
        help="run the guest on idle CPU time only (SCHED_IDLE), beside timing-sensitive work",
    )  # fmt: skip
    p.add_argument("command", nargs="+", help="the command (after --)")
    args = p.parse_args(argv)
    try:
        return run_in_vm(args.command, timeout=args.timeout, cwd=Path.cwd(),
                         cache=args.cache or cache_dir(), idle=args.idle)  # fmt: skip
    except HeliError as exc:
        return fail(PROG, exc)
    except KeyboardInterrupt:
        with contextlib.suppress(Exception):
            sys.stderr.write(f"{PROG}: interrupted\n")
        return 130


script = console_script(main, PROG)  # [project.scripts]

if __name__ == "__main__":
    script()
