"""`python -m device_sim` is `heli-devsim`."""

import sys

from device_sim.cli import main

sys.exit(main())
