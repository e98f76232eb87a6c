# CI-size flights for tests/test_identify_tune.py: a 10 ms loop, one RK4 step a period,
# 0.5 s of settling and 1.5 s scored (the tuning's figures, not the plant's accuracy, are
# under test; docs/identify-and-tune.md gives the full-size commands)
run: {period_s: 0.01, duration_s: 1.5, substeps: 1}
experiment: {settle_s: 0.5}
