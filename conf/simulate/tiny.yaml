# The end-to-end test's preset (tests/test_e2e_repro.py; also handy for a first try: a 10 s drive,
# about 80 m, 12 test images). Same keys as conf/simulate/default.yaml.
defaults:
  - default
  - _self_
duration_s: 10.0
contact_sheet_frames: 2
testset:
  frames: 12
