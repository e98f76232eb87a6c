"""The eq. (6)-(7) differentiators the shipped controllers use: heli_hil.filters, the
core's (the health checks filter with them too), re-exported here."""

from heli_hil.filters import DerivativeFilter, tustin

__all__ = ["DerivativeFilter", "tustin"]
