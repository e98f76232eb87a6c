# The example controller's parameters (docs/controllers.md): give this file with --config.
controllers:
  gravity_pd:
    kp: [19.0, 19.5]     # V/rad, pitch and yaw
    kd: [7.5, 11.9]      # V s/rad
