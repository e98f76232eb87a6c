"""heli-kernel-vm's refusals, on the host (the guest itself runs the kernel_can tests)."""

import subprocess
import sys

import pytest


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--", "true"], "qemu-system-x86_64 is missing: install qemu-system-x86"),
        (["--timeout", "-5", "--", "true"], "argument --timeout: must be a positive number"),
    ],
)
def test_what_is_missing_or_wrong_is_one_line(argv, message, tmp_path):
    """With no qemu and no apt-get on PATH it says what to install; nothing is fetched."""
    env = {"PATH": str(tmp_path), "HOME": str(tmp_path), "XDG_CACHE_HOME": str(tmp_path)}
    proc = subprocess.run([sys.executable, "-m", "heli_hil.tools.kernel_vm", *argv],
                          capture_output=True, text=True, timeout=60, env=env)  # fmt: skip
    assert proc.returncode == 2
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert list(tmp_path.iterdir()) == []  # no cache made
