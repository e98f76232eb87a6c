"""`python -m heli_hil.device_sim` is `heli-devsim`."""

import sys

from heli_hil.device_sim.cli import main

sys.exit(main())
