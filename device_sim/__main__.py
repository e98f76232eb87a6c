"""`python -m heli_hil.device_sim` is `heli-devsim`."""

from heli_hil.device_sim.cli import script

script()
