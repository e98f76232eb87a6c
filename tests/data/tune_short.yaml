# CI-size flights for tests/test_identify_tune.py: 2 s of settling, 3 s scored, one RK4
# step a period (the tuning's figures, not the plant's accuracy, are under test)
run: {duration_s: 3.0, substeps: 1}
experiment: {settle_s: 2.0}
