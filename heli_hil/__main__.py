"""`python -m heli_hil` is `heli-hil`."""

import sys

from heli_hil.cli import main

sys.exit(main())
