# For lockstep flights in the emulated qemu guest (tools/kernel_vm.py), where a process
# can stall for seconds (a lockstep watchdog of 1 s tripped there under CI's load). The
# limits on the host clock are loose; timing is checked on the host only (docs/protocol.md, "SocketCAN").
device:
  lockstep_watchdog_s: 30.0
  session_lease_s: 45.0
service:
  heartbeat_timeout_s: 30.0
  device_silence_s: 30.0
