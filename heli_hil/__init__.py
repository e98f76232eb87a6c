"""heli_hil: hardware-in-the-loop control of a Quanser-style 2-DOF helicopter."""

__version__ = "0.1.0"
