# Who may do what through the lab router (heli-lab router; docs/lab.md, "Access control").
# Each role lists key expressions per permission; {name} is the participant's own name
# (its certificate's common name). Anything not allowed here is denied.
#   publish:   put samples on these keys
#   subscribe: declare a subscriber on these keys and receive their samples
#   token:     declare a liveliness token on these keys
#   watch:     see the liveliness tokens on these keys (subscribe, query)
roles:
  rig:
    publish: ["heli/{name}/state", "heli/{name}/status", "heli/{name}/timing"]
    token: ["heli/{name}/alive"]
    subscribe: ["heli/{name}/estop"]
    watch: ["lab/station/*"]
  station:
    subscribe: ["heli/*/state", "heli/*/status", "heli/*/timing"]
    watch: ["heli/*/alive"]
    token: ["lab/station/{name}"]
  operator:
    subscribe: ["heli/*/state", "heli/*/status", "heli/*/timing"]
    watch: ["heli/*/alive", "lab/station/*"]
    token: ["lab/station/{name}"]
    publish: ["heli/*/estop"]
