format: heli_hil.mfdc_weights/1
basis:
- e_theta
- e_psi
- de_theta
- de_psi
- int_e_theta
- int_e_psi
w_u:
- - -0.9180886920665963
  - 0.3268667536036841
  - -0.23087771413253938
  - 0.07410118975191546
  - 0.0
  - 0.0
- - -0.2328795951879445
  - -0.6861115106566097
  - -0.4617904549483332
  - -0.26973576351183376
  - 0.0
  - 0.0
provenance:
  data: results/mfdc/training_sim.npz
  data_meta:
    format: heli_hil.mfdc_data/1
    columns:
    - t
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
  - 12.0
  - 15.5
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
  iterations: 27
  converged: true
  final_condition: 2260.9407392981484
