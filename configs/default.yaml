# heli_hil default configuration. SI units and radians, except keys ending in _deg
# (user-facing angles), which are converted to radians on load.
# A file passed with --config is merged over this one, key by key.

run:
  period_s: 0.005        # control period, Section V-B (Delta t = 0.005 s); 0.2 ms to 20 ms, and the watchdog must outlast 3
  duration_s: 80.0       # T in eq. (63)
  substeps: 5            # RK4 physics steps inside each control period
  seed: 2024             # seeds disturbance and sensor noise

rig:
  params:                # Table 1
    m_heli: 1.3872       # kg
    l_cm: 0.1860         # m
    j_eq_p: 0.0384       # kg m^2
    j_eq_y: 0.0432       # kg m^2
    k_pp: 0.2040         # N m / V
    k_py: 0.0068         # N m / V
    k_yp: 0.0219         # N m / V
    k_yy: 0.0720         # N m / V
    b_p: 0.800           # N m s / rad
    b_y: 0.318           # N m s / rad
    gravity: 9.81        # m / s^2
  amplifier:             # a named model (its rated volts come from heli_hil/rig.py) and the UPM gain cable (1, 3 or 5)
    pitch: {model: UPM-24-05, gain: 5}
    yaw: {model: UPM-15-03, gain: 3}
  encoder:               # Quanser 2-DOF Heli: pitch counts down as the nose rises
    pitch: {counts_per_rev: 4096, sign: -1}
    yaw: {counts_per_rev: 8192, sign: 1}
  pitch_stops_deg: [-40.5, 40.5]
  rest_pose_deg: [-40.5, 0.0]

safety:
  max_motor_volts: [24.0, 15.0]   # clamps (pitch, yaw); may be lowered, never above the amplifiers

scenarios:
  nominal: {}
  uncertain:             # Section V-C
    gain_error: {g11: -0.153, g12: 0.165, g21: 0.137, g22: -0.185}
    disturbance_mean: [0.14, 0.31]       # Delta f_i mean, rad/s^2
    disturbance_variance: [0.27, 0.23]   # Delta f_i variance, (rad/s^2)^2
    sensor_noise_variance_deg2: 0.0141   # on theta and psi; see docs/design-choices.md
  worn:                  # a rig off Table 1 by known amounts (identify's test, docs/identify-and-tune.md)
    plant: {j_eq_p: 0.0422, j_eq_y: 0.0410, k_pp: 0.1795, k_py: 0.0088, k_yp: 0.0164, k_yy: 0.0763, b_p: 0.96, b_y: 0.286}

derivative_filter:       # eqs. (6)-(7)
  omega_cf: 62.83185307179586   # 20 pi rad/s
  zeta: 0.85

controllers:
  lqr:                   # eqs. (44)-(46)
    k_ff: 1.0
    gain:
      - [18.94, 1.98, 7.49, 1.53, 7.03, 0.77]
      - [-2.2, 19.45, -0.45, 11.89, -0.77, 7.03]
  oflc:                  # eqs. (47)-(49)
    gain:
      - [19.02, 0.82, 11.74, 0.47, 7.07, -0.25]
      - [2.14, 19.11, -0.47, 11.75, 0.25, 7.07]
  ipd:                   # eqs. (50)-(51)
    alpha: [18.0, 16.0]
    kp: [3.1623, 3.1623]
    kd: [3.3652, 3.3652]
  ipd_mfsmc:             # eqs. (52)-(53) and Section V-B
    lam: [5.0, 3.0]
    eta: [2.0, 2.0]
    phi: [0.1, 0.1]
    e_bound: [2.0, 3.0]
    rho_hat: [0.0, 0.0]
  ipd_mfdc:              # eq. (43); path relative to this file's folder
    weights: weights/learned_sim.yaml   # from heli-train-mfdc (docs/mfdc.md); paper preset: weights/paper_w13.yaml

references:
  step:
    before_deg: [-40.5, 0.0]
    after_deg: [0.0, 30.0]
    at_s: 1.0
  circle:                # eq. (59)
    center_deg: [-10.0, -20.0]
    radius_deg: 20.0
    period_s: 20.0
  square:
    center_deg: [-10.0, -20.0]
    side_deg: 40.0
    period_s: 20.0
  harmonic:              # eqs. (60)-(61): offset + sum of amp * fn(omega_over_pi*pi*t + phase_over_pi*pi)
    pitch:
      offset_deg: -10.0
      terms:
        - {amp_deg: -8.0, fn: cos, omega_over_pi: 0.04, phase_over_pi: 0.0}
        - {amp_deg: 7.0, fn: sin, omega_over_pi: 0.08, phase_over_pi: 0.25}
        - {amp_deg: 4.0, fn: sin, omega_over_pi: 0.14, phase_over_pi: 0.3333333333333333}
    yaw:
      offset_deg: -20.0
      terms:
        - {amp_deg: 2.0, fn: sin, omega_over_pi: 0.1, phase_over_pi: 0.0}
        - {amp_deg: -6.0, fn: sin, omega_over_pi: 0.54, phase_over_pi: 0.1111111111111111}
        - {amp_deg: -4.0, fn: cos, omega_over_pi: 0.64, phase_over_pi: 0.3333333333333333}

experiment:              # heli-experiment run and paper: how runs start and are scored (docs/design-choices.md, "A fair comparison")
  start: reference       # reference: hold the reference's first point settle_s (not scored), then score from there; rest: on the pitch stop, scored from t = 0
  settle_s: 10.0         # lift-off and settling; MFSMC's surface has a 5 s time constant
  direction: forward     # forward | reverse: circle, square and harmonic traversed backwards, y_d(-t)
  seeds: [2024, 1, 2, 3, 4]   # noise and disturbance seeds of the paper report's bands (min-max); run uses run.seed

excite:                  # heli-experiment excite (docs/identify-and-tune.md): the identification flight
  duration_s: 60.0
  hover_deg: [-10.0, 0.0]      # the multisine reference's centre (pitch, yaw)
  amplitude_deg: [14.0, 30.0]  # its peak per axis
  band_hz: [0.05, 0.6]         # its lowest and highest frequency
  components: 8                # sines per axis, log-spaced over the band
  command_v: [1.5, 2.0]        # a random telegraph signal added to the command, V (pitch, yaw)
  hold_s: 0.2                  # the telegraph may switch sign once each hold
  start_s: 6.0                 # lift-off first; the excitation fades in from here
  controller: ipd              # the closed loop it excites
  seed: 1

montecarlo:              # heli-experiment montecarlo (docs/campaigns.md): the plant's uncertainty as data
  uncertainty:           # per parameter {uniform: [low, high]} or {normal: [mean, sd]}, in this file's units; the simulated rig only (the controllers keep rig.params, the nominal model)
    plant.m_heli: {uniform: [1.318, 1.457]}      # kg, Table 1 +-5 %
    plant.l_cm: {uniform: [0.1767, 0.1953]}      # m, +-5 %
    plant.j_eq_p: {uniform: [0.0346, 0.0422]}    # kg m^2, +-10 %
    plant.j_eq_y: {uniform: [0.0389, 0.0475]}    # kg m^2, +-10 %
    plant.k_pp: {uniform: [0.1734, 0.2346]}      # N m/V, +-15 % (thrust gains)
    plant.k_py: {uniform: [0.0048, 0.0088]}      # N m/V, +-30 % (cross-coupling)
    plant.k_yp: {uniform: [0.0153, 0.0285]}      # N m/V, +-30 %
    plant.k_yy: {uniform: [0.0612, 0.0828]}      # N m/V, +-15 %
    plant.b_p: {uniform: [0.64, 0.96]}           # N m s/rad, +-20 % (friction)
    plant.b_y: {uniform: [0.254, 0.382]}         # N m s/rad, +-20 %
    gain_error.g11: {uniform: [-0.1, 0.1]}       # input-gain deltas of Section V-C, beyond Table 1's thrust gains
    gain_error.g12: {uniform: [-0.2, 0.2]}
    gain_error.g21: {uniform: [-0.2, 0.2]}
    gain_error.g22: {uniform: [-0.1, 0.1]}
    disturbance_mean.pitch: {uniform: [-0.3, 0.3]}      # Delta f mean, rad/s^2 (Section V-C: 0.14)
    disturbance_mean.yaw: {uniform: [-0.4, 0.4]}        # (0.31)
    disturbance_variance.pitch: {uniform: [0.0, 0.4]}   # (rad/s^2)^2 (0.27)
    disturbance_variance.yaw: {uniform: [0.0, 0.4]}     # (0.23)
    sensor_noise_variance_deg2: {uniform: [0.0, 0.02]}  # deg^2 (0.0141)
    amplifier_error.pitch: {uniform: [-0.05, 0.05]}     # relative error of the amplifier's gain
    amplifier_error.yaw: {uniform: [-0.05, 0.05]}
    encoder_offset_deg.pitch: {uniform: [-0.1, 0.1]}    # deg the encoders read off the true angle (zeroed off the rest pose)
    encoder_offset_deg.yaw: {uniform: [-0.1, 0.1]}
    transport_delay_s: {uniform: [0.0, 0.001]}          # s from the sample to its command acting (HIL: compute and bus)
    transport_jitter_s: {uniform: [0.0, 0.0005]}        # s, plus a uniform draw in [0, this) each period

paper:                   # heli-experiment paper (docs/paper.md): the claims over the reference's speed
  sweep:                 # every point flies the same draws of montecarlo.uncertainty, every controller
    draws: 11            # plants per point (0: no sweep); 11 fly one by one (a batch costs ~13 s whatever its size): ./run.sh paper in ~9 min quiet (1087 s CPU, 2 jobs); 40 (CI +-15 %) gave docs/paper.md's findings
    seed: 36             # the draws' campaign seed
    circle_lap_s: [10.0, 20.0, 40.0, 80.0]   # s per lap (references.circle.period_s is the default speed)
    square_lap_s: [10.0, 20.0, 40.0, 80.0]
    harmonic_scale: [0.5, 1.0, 2.0]          # eqs. (60)-(61) as y_d(t / scale): 2 is half as fast
    step: true           # Figs. 6-7's claim over the same draws (a step has no speed)

mfdc:                    # Section IV / V-B: data collection and off-policy IRL training
  collect:
    scenario: uncertain  # the "real" plant the compensator is learned on
    duration_s: 20.0     # T_run, 4001 samples at 5 ms
    hover_deg: [-10.0, -20.0]   # setpoint held while probing: the centre of the paper's trajectories
    probe_scale: 0.05    # times eq. (54); see docs/mfdc.md for why not 1
    seed: 7
  train:
    window_s: [8.0, 20.0]       # 2400 intervals; the paper's [12, 15.5] fails 1 seed in 10 (docs/mfdc.md)
    # phi_V: quadratic monomials of value_states (eq. 55 by default); phi_u: policy_states,
    # a subset of them (eq. 56 without the integrals, see docs/mfdc.md)
    value_states: [e_theta, e_psi, de_theta, de_psi]
    policy_states: [e_theta, e_psi, de_theta, de_psi]
    derivative: zero_phase      # e' for training: zero_phase (recomputed offline) or recorded
    derivative_cutoff_hz: 5.0   # of the zero-phase low-pass (Butterworth, filtfilt)
    q: [100.0, 100.0, 10.0, 10.0, 10.0, 10.0]    # diagonal of Q over the six error states (unused states ignored)
    r: [100.0, 100.0]                            # diagonal of R
    initial_policy:      # w_u0 over the six error states; zero is admissible for (e, e')
      - [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
      - [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    tolerance: 1.0e-8    # on ||W_{k+1} - W_k||
    max_iterations: 100
    max_condition: 1.0e+12
    checks:              # before weights are written; a failed check writes nothing (docs/mfdc.md)
      min_exploration: 0.1        # share of u' (rms) that the policy basis must NOT explain: closed-loop-only data has 0
      contact_margin_deg: 1.0     # pitch this close to a stop, or a volt at 98 % of its clamp, in the window: refused
      min_damping: 0.3            # of the error dynamics the weights give on the ultra-local model (eq. 12 with the compensator)
      holdout_s: [4.0, 8.0]       # held-out data (not in window_s) for the prediction check
      holdout_block_s: 0.1        # interval of the integral Bellman equation (35) in that check
      max_holdout_residual: 0.2   # relative residual of eq. (35) on held-out data; good data: 0.05-0.06

device:                  # heli-devsim: the rig on the bus (docs/protocol.md, docs/faults.md)
  scenario: nominal      # plant scenario the device simulates
  encoder_rate_hz: 1000.0
  status_rate_hz: 10.0   # and on every change
  heartbeat_rate_hz: 10.0
  watchdog_timeout_s: 0.05      # Quanser semantics: expire -> 0 V, latched until CLEAR
  lockstep_watchdog_s: 1.0      # in lockstep the watchdog runs on the host clock (docs/protocol.md)
  session_lease_s: 1.5          # a session silent this long may be replaced by a new OPEN
  device_id: null               # 1-65535 in STATUS and HEARTBEAT; null: random per start
  max_substep_s: 0.001          # physics step bound when integrating real held intervals
  encoder_index_deg: [-20.0, -10.0]  # where each encoder's index pulse fires, once a revolution (HELI_ENC latches the count there)
  timing:
    latency_s: 0.0              # sample-to-send delay added on top of the OS
    jitter: none                # none | normal | uniform | exponential
    jitter_scale_s: 0.0         # std (normal), half-width (uniform) or mean (exponential)
    clock_drift_ppm: 0.0        # device clock runs fast (+) or slow (-)
    seed: 11
  faults: []                    # started with the device; see docs/faults.md
  realtime:                     # a board has hard timing: the simulator asks for it too
    sched_fifo_priority: 70     # below the service's 80; 0 to not ask
    cpu: null
    mlockall: false
    hold_cpu_latency: true      # /dev/cpu_dma_latency held at 0 while running (docs/service.md)
    spin_s: 0.0

service:                 # heli-hil: the 5 ms loop (period: run.period_s)
  rig: sim               # name in telemetry keys heli/<rig>/...
  heartbeat_timeout_s: 2.0      # refuse to start without the device's heartbeat
  device_silence_s: 0.5         # fault when the device's status or heartbeat stops this long
  stale_limit_s: 0.04    # hold the last sample while younger (from when the device took it); fault past it
  slew_rate_v_per_s: null       # optional limit on dV/dt per channel
  overrun_policy: skip   # skip: drop missed cycles, stay on the grid; fault: stop safely
  controller_budget_s: 0.001    # a controller step longer than this overruns its budget (docs/controllers.md)
  controller_overruns: 5        # this many budget overruns in a row are a FAULT
  controller_timeout_s: 2.0     # a step this long is interrupted (main thread) and a FAULT; a step longer than the rig's watchdog is a FAULT when it returns
  frames_while_waiting: true    # take the bus's frames once while waiting, a tenth of a period before the deadline, and as they come in the last spin_s: little is left to read then (docs/protocol.md)
  sample_lead_s: null           # s: lock the deadlines this long after the samples a rig streams on its own clock (e.g. 0.00015), so the sample read is that old, not 0-1 encoder interval by the chance of the start; off by default: it raised wake-up lateness p99 here (docs/service.md)
  realtime:
    sched_fifo_priority: 80     # used when permitted; 0 to not ask
    cpu: null                   # pin the loop to this CPU, when permitted
    mlockall: true
    hold_cpu_latency: true      # /dev/cpu_dma_latency held at 0 while flying, when permitted
    spin_s: 0.0002              # busy-wait the last part of each sleep (lateness vs CPU)

supervision:             # health checks below every controller (docs/faults.md); each fault ends in FAULT, 0 V, disarmed
  pitch_range: true
  pitch_margin_deg: 3.0  # pitch outside the stops by more than this: a sensor fault
  jump: true
  max_rate_deg_s: [400.0, 400.0]   # fastest the arm can move (pitch, yaw), far above any flight (~60 deg/s)
  jump_margin_deg: 2.0   # plus this per sample (noise, quantisation): healthy flights jump < 0.9 deg
  frozen: true
  frozen_s: [0.2, 0.2]   # a channel exactly constant this long (pitch, yaw) ...
  frozen_volts: [3.0, 3.0]    # ... while its own volts swing this much; healthy flights: < 1.9 V
  frozen_chance: 1.0e-12 # ... or constant longer than the channel's own noise makes this likely (0: off); 1e-9 gave 1 false alarm in 5000 Monte Carlo flights (docs/campaigns.md)
  rest_margin_deg: 5.0   # ... with the pitch this far off its rest stop (resting or lifting: constant is right)
  coast: true            # a noiseless channel moving steadily that stops dead sooner than its volts could stop it ...
  coast_margin: [8.0, 2.0]    # ... with this much braking (rad/s^2, pitch, yaw) beyond eq. (2)'s nominal model allowed
  actuator: true
  actuator_tolerance_v: 0.25       # reported applied volts vs commanded: this ...
  actuator_tolerance_rel: 0.02     # ... plus 2 % of the command (the wire resolves 10 mV)
  saturated_still: true
  saturated_s: 0.5       # at the clamp this long (healthy flights: 35 ms at most) ...
  still_deg: 2.0         # ... having moved less than this the way it is pushed (noise at a stop: 0.6 deg)
  index: true            # where the rig latches its encoders' index pulses: each pulse must read where the rig's index is ...
  index_deg: [-20.0, -10.0]   # ... here, as the encoders count from the rig's zero (the simulated rig: device.encoder_index_deg); null: where this run's first pulse read
  index_tolerance_deg: 0.5    # ... within this (a healthy latch is exact to a count: 0.09 deg pitch, 0.04 deg yaw)
  residual: false        # the plant-level residual of eq. (10) less eq. (2)'s nominal model (docs/faults.md) ...
  residual_limit: [10.0, 6.0]   # ... a step of its fast mean from its slow one this big, rad/s^2 (pitch, yaw) ...
  residual_fast_s: 0.05  # ... the fast mean's time constant
  residual_slow_s: 2.0   # ... the slow one's (and how long off the stops before it counts)
  residual_hold_s: 0.05  # ... held this long
  balance: true          # the pitch's gravity balance, eq. (2) at quasi-steady state: k_pp V_theta + k_py V_psi against m_h g l_cm cos(theta) (+ b_p theta' + Lambda_1 theta'') of the measured pitch ...
  balance_filter_s: 1.0  # ... both through this low-pass (two lags of half this each) ...
  balance_slow_s: 20.0   # ... their ratio (the thrust gain the flight shows) against its mean over this long ...
  balance_settle_s: 3.0  # ... from this long after the pitch left the stops (lift-off is no baseline) ...
  balance_limit: 0.02    # ... off it by more than this share ...
  balance_hold_s: 0.2    # ... this long: the pitch encoder reads an angle the volts do not hold (a drift)
  balance_dynamic_share: 0.1  # judged only where eq. (2)'s damping and inertia torques are under this share of gravity's (quasi-steady)
  envelope: false        # after lift-off, end the run near a stop or at a clamp (heli-hil --probe turns it on)
  envelope_margin_deg: 5.0    # "near": the pitch this close to a stop

quanser:                 # heli-hil --backend quanser: a Quanser HIL board (docs/hardware.md)
  board: q2_usb:0        # TYPE:ID as hil_open takes them (--board); q8_usb:0 for a Q8-USB
  encoder_channels: [0, 1]    # pitch, yaw encoder inputs
  analog_channels: [0, 1]     # analog outputs into the pitch and yaw amplifiers
  dac_range_v: 10.0      # the board's analog outputs: motor volts / gain must stay inside
  watchdog_s: 0.05       # board watchdog, 10 periods at 5 ms (a stall of this VM reaches 260 ms: tests/data/tolerant.yaml rides those out); expiry sets 0 V where the board can
  buffer_s: 0.1          # task buffer (the vendor's examples: 0.1 s); falling further behind is a fault
  rest_check_s: 0.3      # before arming, the arm must lie still this long ...
  rest_tolerance_deg: 1.0     # ... its pitch spanning no more than this (encoder noise of the uncertain scenario: ~0.8 deg)
  monitor: null          # a voltage monitor, if wired: {channels: [AI_pitch, AI_yaw], gain: AI volts per motor volt}; the actuator check then runs

telemetry:               # Zenoh (docs/telemetry.md)
  enabled: true
  mode: peer
  listen: ["tcp/127.0.0.1:7447"]
  connect: []
  config_file: null      # a Zenoh JSON5 config file replaces the settings above
  status_rate_hz: 10.0
  timing_rate_hz: 1.0
  wait_for_subscriber_s: 0.0   # before arming, wait up to this long for a state subscriber
  lease_s: 1.0           # a silent Zenoh link is closed after this (Zenoh's own default: 10 s): a frozen peer, router or station is seen gone (docs/estop.md)
  ros2:                  # the telemetry as ROS 2 topics, rmw_zenoh's wire format (docs/ros2.md)
    enabled: false
    domain_id: 0         # ROS_DOMAIN_ID, 0-232
    namespace: null      # null: /<service.rig>

estop:                   # the remote E-stop on heli/<rig>/estop (docs/estop.md); needs telemetry
  enabled: false
  ca: null               # the lab CA (PEM) the operators' certificates must be issued by
  operators: []          # operators' certificates (OU=operator, Ed25519): files or folders of *.pem
  max_age_s: 5.0         # refuse an E-stop older (or further ahead) than this, by the wall clock
  rate_hz: 20.0          # check at most this many messages a second (a token bucket) ...
  burst: 5               # ... and this many at once; the rest are refused as a flood, unread

deadman:                 # stop safe when no station's token lab/station/* is seen (docs/estop.md)
  enabled: false
  timeout_s: 2.0         # with no station this long (from the run's first cycle, too)

lab:                     # the lab network: TLS clients of one router (docs/lab.md); off: telemetry: above
  enabled: false
  router: tls/127.0.0.1:7447   # the router's endpoint (heli-lab router listens here)
  dir: null              # the lab directory of heli-lab certs --out DIR (ca.pem, rigs/, stations/, operators/)
  name: null             # this station's (or operator's) name, for heli-telemetry; heli-hil is the rig service.rig
  ca: null               # or explicit files instead of the lab directory's
  cert: null
  key: null
  acl: null              # the router's roles and permissions (default: the shipped configs/lab/acl.yaml)
