# For end-to-end tests of tracking, recording and offline equivalence: limits that ride
# out the scheduling stalls of a shared 2-vCPU VM (seen here: up to 260 ms). The watchdogs
# themselves have their own tests at the default limits.
device:
  watchdog_timeout_s: 0.5
quanser:
  watchdog_s: 0.5
  buffer_s: 0.5
service:
  stale_limit_s: 0.4
