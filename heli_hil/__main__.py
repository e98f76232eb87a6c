"""`python -m heli_hil` is `heli-hil`."""

from heli_hil.cli import script

script()
