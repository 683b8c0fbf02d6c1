# taiga's world on a clear day (same seed, terrain, objects and palette: the same places, other
# light). A 40 deg sun from the south under a blue sky, where taiga's own drive had a weak low sun
# under a grey one. A test set only, for taiga's model (README "Same place, other light").
defaults:
  - taiga
  - _self_
sun: {azimuth_deg: 180.0, elevation_deg: 40.0, intensity: 1.1, ambient: 0.3, sky_zenith: [70, 120, 200], sky_horizon: [185, 205, 228]}
