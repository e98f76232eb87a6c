"""Shared fixtures."""

from pathlib import Path

import pytest

from heli_hil.config import Config, load_config

VCAN0 = Path("/sys/class/net/vcan0")
NO_VCAN0 = (
    "no vcan0 here (this kernel has no AF_CAN or no vcan0 was made): with HELI_KERNEL_VM=1 "
    "./run.sh test runs these in a qemu guest with a real kernel (tools/kernel_vm.py)"
)


def pytest_collection_modifyitems(items):
    """The timing-sensitive tests are marked `realtime` one by one, and `./run.sh test`
    runs them alone (-m realtime) after the rest ran in parallel: on 2 vCPUs a busy
    neighbour process stalls them by tens of milliseconds. The `kernel_can` tests share
    the one vcan0, so they run alone too, and skip without it."""
    for item in items:
        if item.get_closest_marker("kernel_can") is not None:
            item.add_marker(pytest.mark.realtime)
            if not VCAN0.exists():
                item.add_marker(pytest.mark.skip(reason=NO_VCAN0))


@pytest.fixture(scope="session")
def cfg() -> Config:
    return load_config()


@pytest.fixture(scope="session")
def netns():
    """This worker inside a network namespace of its own (udp_multicast on loopback)."""
    from heli_hil.tools.netns import network_namespace

    with network_namespace() as name:
        if name is None:
            pytest.skip("needs root and iproute2 to make a network namespace for udp_multicast")
        yield name


@pytest.fixture
def device(netns, tmp_path, request):
    """A real heli-devsim process on a fresh udp_multicast group; parametrise with
    @pytest.mark.device_args("--lockstep", ...)."""
    from tests.harness import Client, DeviceProcess, fresh_bus_spec

    marker = request.node.get_closest_marker("device_args")
    args = marker.args if marker else ()
    spec = fresh_bus_spec()
    dev = DeviceProcess(spec, tmp_path, *args)
    client = Client(spec)
    yield dev, client
    client.close()
    dev.stop()
