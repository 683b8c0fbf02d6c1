# arroyo's world under an overcast sky (same seed, terrain, objects and palette: the same places,
# other light). Hardly any direct sun, so no hard shadows; a grey sky. A test set only
# (conf/dataset/other_light.yaml).
defaults:
  - arroyo
  - _self_
sun: {azimuth_deg: 200.0, elevation_deg: 35.0, intensity: 0.12, ambient: 0.8, sky_zenith: [175, 178, 184], sky_horizon: [205, 207, 210]}
