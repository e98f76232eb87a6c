"""Package data of heli_hil: the default configuration, compensator weights and the
Foxglove layout (read with importlib.resources, heli_hil.config)."""
