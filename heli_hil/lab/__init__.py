"""The lab network (docs/estop.md): the remote E-stop, the dead-man, `heli-lab`."""
