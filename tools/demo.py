"""`heli-demo`: the HIL demo on this machine's default bus. Starts heli-devsim (uncertain
plant, real time) and the heli-hil service together on python-can's udp_multicast (hop
limit 0: the frames never leave the host), tracks the circle for 80 s with iPD-MFDDC,
prints the J_IAE and the timing summary, and stops the device.

    heli-demo [--controller ipd_mfdc] [--reference circle] [--duration 80] [heli-hil options]

Any other option is heli-hil's (heli-hil --help), checked before anything starts.
"""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from pathlib import Path

from heli_hil import cli as hil
from heli_hil.bus import DEFAULT_GROUP
from heli_hil.commandline import Parser, add_bus_argument, console_script, positive, summary
from heli_hil.config import ConfigError
from heli_hil.console import fail
from heli_hil.tools.devclient import DeviceProcess

DEMO_BUS = f"udp_multicast:{DEFAULT_GROUP}"


def main(argv: Sequence[str] | None = None) -> int:
    p = Parser(
        prog="heli-demo",
        description=summary(__doc__),
        epilog="Any other option goes to heli-hil (heli-hil --help).",
    )
    p.add_argument("--controller", default="ipd_mfdc", help="default ipd_mfdc")
    p.add_argument("--reference", default="circle", help="default circle")
    p.add_argument("--duration", type=positive, default=80.0, help="seconds (default 80)")
    p.add_argument("--scenario", default="uncertain", help="the simulated plant's scenario")
    add_bus_argument(p, f"default {DEMO_BUS}", default=DEMO_BUS)
    args, rest = p.parse_known_args(argv)
    service_argv = ["--bus", args.bus, "--controller", args.controller, "--reference",
                    args.reference, "--duration", str(args.duration), *rest]  # fmt: skip
    service = hil.parser()
    service.prog = "heli-demo"
    flags = service.parse_args(service_argv)  # a flag neither knows: exit 2, nothing started
    try:  # what heli-hil would refuse, and the device's plant: before anything starts
        cfg = hil.planned(flags)[2]
        cfg.scenario(args.scenario)
    except ConfigError as exc:
        return fail("heli-demo", exc)
    with tempfile.TemporaryDirectory() as tmp:
        print(f"heli-demo: starting heli-devsim on {args.bus} ({args.scenario} plant)", flush=True)
        try:
            # the device outlives the service's way out: a Ctrl-C in the terminal reaches
            # heli-hil only, which makes the rig safe; the device is stopped after that.
            # It takes the service's --config too (its plant, scenarios and watchdog).
            dev = DeviceProcess(args.bus, Path(tmp), "--scenario", args.scenario,
                                own_session=True, config=flags.config)  # fmt: skip
        except RuntimeError as exc:
            return fail("heli-demo", exc)
        try:
            print(
                f"heli-demo: heli-hil flies {args.controller} on the {args.reference} for "
                f"{args.duration:g} s; watch it with: heli-telemetry echo",
                flush=True,
            )
            return hil.main(service_argv)
        finally:
            dev.stop()


script = console_script(main, "heli-demo")  # [project.scripts]

if __name__ == "__main__":
    script()
