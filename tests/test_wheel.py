"""The wheel works anywhere (issue 13): built from this tree, installed into a fresh venv
outside the repository, and run from another directory: the configs and weights come as
package data, every import name is under heli_hil."""

import fcntl
import shutil
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from heli_hil.tools.devclient import DeviceProcess, fresh_bus_spec

ROOT = Path(__file__).parents[1]


def build_and_install(tmp: Path) -> tuple[Path, Path]:
    """The wheel, and a venv holding it (dependencies from this environment, by path:
    the wheel is installed with --no-deps, nothing comes from the repository), in `tmp`."""
    src = tmp / "src"  # a copy: the build leaves nothing in (nor takes stale files from) the tree
    skip = shutil.ignore_patterns(".venv", "build", "results", "*.egg-info", "__pycache__", ".*")
    shutil.copytree(ROOT, src, ignore=skip)
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "-q", "-w", str(tmp)],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert build.returncode == 0, build.stderr
    wheel = next(tmp.glob("heli_hil-*.whl"))
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    vpy = venv / "bin" / "python"
    purelib = subprocess.run(
        [vpy, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip
    # the dependencies: this environment's site-packages, as a plain path (its .pth
    # files, among them the editable install of this tree, are not run)
    deps = [p for p in site.getsitepackages() if p.endswith("site-packages")]
    (Path(purelib) / "deps.pth").write_text("\n".join(deps) + "\n")
    inst = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(vpy), "install", "--no-deps", "-q",
         str(wheel)], capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert inst.returncode == 0, inst.stderr
    return wheel, venv


@pytest.fixture(scope="module")
def installed(tmp_path_factory, worker_id):
    """build_and_install, once for the whole run: pytest-xdist's workers take this
    module's tests apart, and each would build its own (the run's temporary folder,
    above each worker's, holds the one build, under a lock, as pytest-xdist documents)."""
    if worker_id == "master":  # not distributed
        return build_and_install(tmp_path_factory.mktemp("wheel"))
    run_tmp = tmp_path_factory.getbasetemp().parent
    with (run_tmp / "wheel.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when closed, or when a worker dies
        tmp, done = run_tmp / "wheel", run_tmp / "wheel" / "installed"
        if done.exists():
            return next(tmp.glob("heli_hil-*.whl")), tmp / "venv"
        shutil.rmtree(tmp, ignore_errors=True)  # a build that failed in another worker
        tmp.mkdir()
        built = build_and_install(tmp)
        done.touch()
        return built


def run(venv, tmp_path, *cmd, timeout=300):
    return subprocess.run(
        [str(venv / "bin" / cmd[0]), *cmd[1:]], cwd=tmp_path, capture_output=True, text=True,
        timeout=timeout, check=False,
    )  # fmt: skip


def test_the_wheel_holds_one_namespace_and_its_data(installed):
    wheel, _ = installed
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert top == {"heli_hil"}
    for data in ("heli_hil/configs/default.yaml", "heli_hil/configs/weights/learned_sim.yaml",
                 "heli_hil/protocol/heli.dbc", "heli_hil/telemetry_schema.json",
                 "heli_hil/configs/foxglove/heli_hil.json"):  # fmt: skip
        assert data in names, data


def test_installed_commands_run_from_another_directory(installed, tmp_path):
    _, venv = installed
    where = run(venv, tmp_path, "python", "-c", "import heli_hil.config as c; print(c.CONFIG_DIR)")
    assert where.returncode == 0 and str(ROOT) not in where.stdout, where.stdout + where.stderr
    exp = run(venv, tmp_path, "heli-experiment", "run", "--controller", "ipd_mfdc",
              "--duration", "2", "--jobs", "1")  # fmt: skip
    assert exp.returncode == 0, exp.stderr
    assert "iPD-MFDDC" in exp.stdout
    tel = run(venv, tmp_path, "heli-telemetry", "--help")
    assert tel.returncode == 0 and "foxglove" in tel.stdout
    lab = run(venv, tmp_path, "heli-lab", "estop", "--help")
    assert lab.returncode == 0 and "--operator-key" in lab.stdout, lab.stderr


def test_installed_device_and_service_fly_in_lockstep(installed, tmp_path, netns):
    _, venv = installed
    bus = fresh_bus_spec()
    dev = DeviceProcess(bus, tmp_path, "--lockstep", program=[str(venv / "bin" / "heli-devsim")])
    try:
        hil = run(venv, tmp_path, "heli-hil", "--bus", bus, "--lockstep", "--controller", "ipd",
                  "--duration", "5", "--no-telemetry")  # fmt: skip
    finally:
        dev.stop()
    assert hil.returncode == 0, hil.stdout + hil.stderr
    assert "ipd on circle: SAFE" in hil.stdout
