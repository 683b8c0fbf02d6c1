# Arroyo-like site: a gravel wash with a soil trail, logs and rocks, dense tall green vegetation,
# rolling terrain. Every key is documented in src/terrainrisk/sim/config.py (SiteConfig).
seed: 11
world: {length_m: 0.0, width_m: 160.0, resolution_m: 0.5, start_margin_m: 40.0, texture_resolution_m: 0.1}
terrain:
  wavelengths_m: [150.0, 50.0, 15.0, 4.0, 1.5]
  amplitudes_m: [7.0, 2.5, 0.5, 0.08, 0.025]
  washes: 4
  wash_depth_m: 1.2
  trail_flatten_m: 5.0
  trail_depth_m: 0.12
  rim_height_m: 14.0
  materials: {gravel: 1.0, sand: 0.45, hardpack: 0.35}
  material_scale_m: 18.0
trail: {material: trail, width_m: 3.4, curve_amplitude_m: 16.0, curve_wavelength_m: 110.0, edge_noise_m: 0.4, track_darkening: 0.18}
objects:
  bush: {density: 6.0, trail_density: 0.0, size_m: [1.0, 2.8], clearance_m: 2.8, patchiness: 0.4}
  tree: {density: 0.5, trail_density: 0.0, size_m: [4.0, 9.0], clearance_m: 5.0, patchiness: 0.5}
  grass: {density: 12.0, trail_density: 1.5, size_m: [0.2, 0.55], clearance_m: 1.2, patchiness: 0.5}
  rock: {density: 2.0, trail_density: 0.8, size_m: [0.15, 0.9], clearance_m: 2.0, patchiness: 0.5}
  log: {density: 0.15, trail_density: 0.0, size_m: [1.5, 4.0], clearance_m: 3.0, patchiness: 0.3}
palette:
  trail: {color: [150, 118, 88], variation: 0.15, grain_m: 0.3, reflectivity: 0.25}
  gravel: {color: [140, 134, 124], variation: 0.3, grain_m: 0.08, reflectivity: 0.3}
  sand: {color: [188, 168, 134], variation: 0.12, grain_m: 0.5, reflectivity: 0.35}
  hardpack: {color: [158, 134, 104], variation: 0.15, grain_m: 0.6, reflectivity: 0.3}
  bush: {color: [58, 96, 40], variation: 0.2, grain_m: 0.2, reflectivity: 0.5}
  tree: {color: [44, 82, 34], variation: 0.2, grain_m: 0.3, reflectivity: 0.45}
  grass: {color: [112, 132, 62], variation: 0.25, grain_m: 0.1, reflectivity: 0.4}
  rock: {color: [122, 116, 110], variation: 0.2, grain_m: 0.2, reflectivity: 0.2}
  log: {color: [96, 76, 56], variation: 0.15, grain_m: 0.2, reflectivity: 0.2}
sun: {azimuth_deg: 200.0, elevation_deg: 35.0, intensity: 1.0, ambient: 0.35, sky_zenith: [70, 120, 200], sky_horizon: [185, 205, 228]}
look: {noise_sigma: 2.5, exposure_variation: 0.08, gain: 1.0}
test_region_m: 120.0
