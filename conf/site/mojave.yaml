# Mojave-like site: a sand trail over hardpack, sparse small grey-green shrubs, flatter terrain,
# harsh high sun. Every key is documented in src/terrainrisk/sim/config.py (SiteConfig).
seed: 23
world: {length_m: 0.0, width_m: 160.0, resolution_m: 0.5, start_margin_m: 40.0, texture_resolution_m: 0.1}
terrain:
  wavelengths_m: [200.0, 60.0, 15.0, 4.0, 1.5]
  amplitudes_m: [2.5, 1.0, 0.25, 0.06, 0.02]
  washes: 2
  wash_depth_m: 0.6
  trail_flatten_m: 4.0
  trail_depth_m: 0.08
  rim_height_m: 10.0
  materials: {sand: 1.0, hardpack: 0.5, gravel: 0.15}   # sand-dominant like the trail, hardpack patches
  material_scale_m: 25.0
trail: {material: sand, width_m: 3.6, curve_amplitude_m: 10.0, curve_wavelength_m: 140.0, edge_noise_m: 0.5, track_darkening: 0.12}
objects:
  bush: {density: 2.5, trail_density: 0.0, size_m: [0.5, 1.4], clearance_m: 2.6, patchiness: 0.3}
  grass: {density: 4.0, trail_density: 0.6, size_m: [0.15, 0.4], clearance_m: 1.2, patchiness: 0.4}
  rock: {density: 1.0, trail_density: 0.4, size_m: [0.1, 0.6], clearance_m: 2.0, patchiness: 0.6}
palette:
  sand: {color: [214, 190, 150], variation: 0.1, grain_m: 0.4, reflectivity: 0.4}
  hardpack: {color: [190, 164, 128], variation: 0.15, grain_m: 0.6, reflectivity: 0.35}
  gravel: {color: [160, 150, 134], variation: 0.25, grain_m: 0.08, reflectivity: 0.3}
  bush: {color: [118, 124, 94], variation: 0.15, grain_m: 0.15, reflectivity: 0.45}
  grass: {color: [152, 146, 102], variation: 0.2, grain_m: 0.1, reflectivity: 0.4}
  rock: {color: [132, 112, 96], variation: 0.2, grain_m: 0.2, reflectivity: 0.2}
sun: {azimuth_deg: 150.0, elevation_deg: 60.0, intensity: 1.25, ambient: 0.28, sky_zenith: [60, 115, 205], sky_horizon: [200, 215, 235]}
look: {noise_sigma: 2.0, exposure_variation: 0.06, gain: 1.0}
test_region_m: 120.0
