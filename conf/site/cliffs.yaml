# Arroyo's world on four times its relief: slopes of 40-50 degrees beside the flattened trail,
# steeper than a vehicle drives, but what a mountain track runs between. See hills.yaml.
defaults:
  - arroyo
  - _self_
terrain:
  amplitudes_m: [28.0, 10.0, 2.0, 0.3, 0.1]
