# arroyo's world at dusk (same seed, terrain, objects and palette: the same places, other light).
# The sun 7 deg up in the west, a warm sky, a noisier camera. A test set only: a model trained on
# arroyo's noon drive, scored on the evening (conf/dataset/other_light.yaml).
defaults:
  - arroyo
  - _self_
sun: {azimuth_deg: 255.0, elevation_deg: 7.0, intensity: 0.75, ambient: 0.3, sky_zenith: [80, 100, 150], sky_horizon: [235, 180, 140]}
look: {noise_sigma: 4.0, exposure_variation: 0.08, gain: 1.0}
