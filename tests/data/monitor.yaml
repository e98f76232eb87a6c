# A Quanser board with a voltage monitor wired (docs/hardware.md): the amplifier outputs
# through 5:1 dividers into analog inputs 0 and 1. Tolerant freshness, board watchdog
# and buffer (VM stalls, as tests/data/tolerant.yaml): the actuator check, not the
# timing, is under test.
quanser:
  monitor: {channels: [0, 1], gain: 0.2}
  watchdog_s: 0.5
  buffer_s: 0.5
service:
  stale_limit_s: 0.4
