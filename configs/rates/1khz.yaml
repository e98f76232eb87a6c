# A 1 kHz loop (the vendor's HIL SDK examples' rate), for every backend. Give the same file
# to the device and the service:
#   heli-devsim --bus udp_multicast --config rates/1khz.yaml &
#   heli-hil --bus udp_multicast --controller ipd_mfdc --config rates/1khz.yaml
# (`rates/1khz.yaml` is found among the shipped configs when no such file is here.)
run:
  period_s: 0.001        # 1 kHz; the controllers' discrete filters follow the period
  substeps: 1            # offline physics: one RK4 step a period is 1 ms, as the device's max_substep_s
device:
  encoder_rate_hz: 2000.0     # two samples a cycle: the newest is at most 0.5 ms old when the loop wakes
  watchdog_timeout_s: 0.05    # 50 periods: a stall of this VM (tens of ms) is ridden out, a dead loop is not
service:
  stale_limit_s: 0.04    # as at 200 Hz: a time, below the 50 ms watchdog (at 20 ms, 1 in 6 healthy 30 s flights here faulted on a 21 ms stall)
  controller_budget_s: 0.0003   # 30 % of the period for a controller step (the shipped ones take under 3 %)
  realtime:
    spin_s: 0.0001       # busy-wait the last 100 us of each sleep (10 % of a period)
quanser:
  watchdog_s: 0.05       # the board's watchdog, as the device's
  buffer_s: 0.1          # 100 samples of the board's task buffer
