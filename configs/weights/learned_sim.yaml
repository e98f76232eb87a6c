format: heli_hil.mfdc_weights/1
basis:
- e_theta
- e_psi
- de_theta
- de_psi
- int_e_theta
- int_e_psi
w_u:
- - -0.947723448012303
  - -0.04857404981931412
  - -0.153830121381443
  - -0.031289687675356864
  - 0.0
  - 0.0
- - 0.06513663125919238
  - -0.8880141790070736
  - -0.031344702944654065
  - -0.25150897331787136
  - 0.0
  - 0.0
provenance:
  data: results/mfdc/training_sim.npz
  data_meta:
    format: heli_hil.mfdc_data/2
    columns:
    - t
    - theta
    - psi
    - e_theta
    - e_psi
    - de_theta
    - de_psi
    - int_e_theta
    - int_e_psi
    - u_mfc_theta
    - u_mfc_psi
    - u_theta
    - u_psi
    source: simulation
    scenario: uncertain
    duration_s: 20.0
    hover_deg:
    - -10.0
    - -20.0
    probe: eq. (54) x 0.05
    initial_policy:
    - - 0.0
      - 0.0
      - 0.0
      - 0.0
      - 0.0
      - 0.0
    - - 0.0
      - 0.0
      - 0.0
      - 0.0
      - 0.0
      - 0.0
    seed: 7
    period_s: 0.005
  window_s:
  - 8.0
  - 20.0
  q:
  - 100.0
  - 100.0
  - 10.0
  - 10.0
  - 10.0
  - 10.0
  r:
  - 100.0
  - 100.0
  value_states:
  - e_theta
  - e_psi
  - de_theta
  - de_psi
  policy_states:
  - e_theta
  - e_psi
  - de_theta
  - de_psi
  derivative: zero_phase
  derivative_cutoff_hz: 5.0
  initial_policy:
  - - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 0.0
  - - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 0.0
  tolerance: 1.0e-08
  iterations: 29
  converged: true
  final_condition: 490.24013502245623
  gaps: []
  checks:
    exploration_pitch: 0.32902270733444555
    exploration_yaw: 0.7666377242577026
    min_damping: 0.6645261372741232
    holdout_residual: 0.05368655753895348
    window_residual: 0.040898621262847976
