# mojave's world at dusk (same seed, terrain, objects and palette: the same places, other light).
# The sun 6 deg up in the west, a warm sky, a noisier camera. A test set only
# (conf/dataset/other_light.yaml).
defaults:
  - mojave
  - _self_
sun: {azimuth_deg: 260.0, elevation_deg: 6.0, intensity: 0.8, ambient: 0.28, sky_zenith: [70, 95, 155], sky_horizon: [240, 175, 130]}
look: {noise_sigma: 4.0, exposure_variation: 0.06, gain: 1.0}
