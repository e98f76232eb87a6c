# The paper's compensator weights w_u^13 (Section V-B, eq. 58), as a preset.
# u_ddc,i = sum_j w_u[i][j] * phi_u[j] with phi_u of eq. (56) taken on the tracking
# error (see docs/design-choices.md).
format: heli_hil.mfdc_weights/1
basis: [e_theta, e_psi, de_theta, de_psi, int_e_theta, int_e_psi]
w_u:
  - [-4.24, -13.89, 0.25, -0.12, -1.21, -2.50]
  - [-0.87, -5.29, 0.43, -0.14, -1.10, -2.51]
provenance:
  source: "paper, Section V-B, w_u^13 after 13 iterations"
