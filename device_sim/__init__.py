"""Device simulator: physics of the 2-DOF helicopter and, on a bus, the rig's I/O."""
