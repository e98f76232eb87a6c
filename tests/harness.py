"""Multi-process test harness: the test run's own network namespace (tools.netns), the
device simulator as a process and the protocol client (tools.devclient)."""

from tools.devclient import Client, DeviceProcess, fresh_bus_spec
from tools.netns import network_namespace

__all__ = ["Client", "DeviceProcess", "fresh_bus_spec", "network_namespace"]
