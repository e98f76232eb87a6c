"""FAKE `quanser` package (heli_hil's test double of Quanser's SDK; see
device_sim.fake_quanser). Only `quanser.hardware` exists."""
