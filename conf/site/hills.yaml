# Arroyo's world on twice its relief: the same seed, objects, palette and light, every terrain
# amplitude doubled, the trail still flattened (of the ground its LiDARs see, 59 % under 10 degrees
# of slope and 34 % at 10-20; arroyo: 88 % under 10). With
# cliffs.yaml, a check of the label goals on steep ground (README "Steep ground"), not a site any
# default was chosen on.
defaults:
  - arroyo
  - _self_
terrain:
  amplitudes_m: [14.0, 5.0, 1.0, 0.16, 0.05]
