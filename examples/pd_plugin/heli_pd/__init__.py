"""An example controller plugin for heli_hil (docs/controllers.md)."""
