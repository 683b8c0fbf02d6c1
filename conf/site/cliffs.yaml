# Arroyo's world on four times its relief, the trail still flattened: of the ground its LiDARs see,
# 50 % slopes at 10-20 degrees and 30 % at 20-30 (arroyo: 88 % under 10). See hills.yaml.
defaults:
  - arroyo
  - _self_
terrain:
  amplitudes_m: [28.0, 10.0, 2.0, 0.3, 0.1]
