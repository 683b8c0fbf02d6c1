# An eighth synthetic site, held out (2026-12-24): nothing was chosen on it before it was run.
# A boreal forest track on a grey morning:
# - a pale sandy track through green-brown moss and crowberry (off-track ground is green, not soil);
# - dense dark spruce, lone ones 3 m from the track; fallen logs; low blueberry shrubs; sparse sedge;
# - granite stones; gentle moraine hummocks;
# - a weak low sun (18 deg) under a grey sky.
# Not in the default run: `conf/dataset/held_out_taiga.yaml` adds it. Every key is documented in
# src/terrainrisk/sim/config.py (SiteConfig).
seed: 97
world: {length_m: 0.0, width_m: 160.0, resolution_m: 0.5, start_margin_m: 40.0, texture_resolution_m: 0.1}
terrain:
  wavelengths_m: [180.0, 50.0, 12.0, 3.0, 1.0]
  amplitudes_m: [2.0, 0.8, 0.45, 0.15, 0.04]
  washes: 2
  wash_depth_m: 0.4
  trail_flatten_m: 3.5
  trail_depth_m: 0.1
  rim_height_m: 4.0
  materials: {hardpack: 1.0, sand: 0.2, gravel: 0.15}
  material_scale_m: 12.0
trail: {material: trail, width_m: 2.8, curve_amplitude_m: 8.0, curve_wavelength_m: 90.0, edge_noise_m: 0.5, track_darkening: 0.22}
objects:
  bush: {density: 9.0, trail_density: 0.0, size_m: [0.3, 0.8], clearance_m: 1.8, patchiness: 0.5}
  tree: {density: 1.2, trail_density: 0.0, size_m: [6.0, 14.0], clearance_m: 3.0, patchiness: 0.6}
  grass: {density: 5.0, trail_density: 0.6, size_m: [0.2, 0.5], clearance_m: 1.2, patchiness: 0.5}
  rock: {density: 0.6, trail_density: 0.1, size_m: [0.3, 1.0], clearance_m: 2.0, patchiness: 0.6}
  log: {density: 0.5, trail_density: 0.0, size_m: [3.0, 7.0], clearance_m: 1.6, patchiness: 0.5}
palette:
  trail: {color: [176, 158, 124], variation: 0.14, grain_m: 0.2, reflectivity: 0.35}
  hardpack: {color: [92, 96, 62], variation: 0.22, grain_m: 0.35, reflectivity: 0.3}
  sand: {color: [160, 146, 112], variation: 0.15, grain_m: 0.1, reflectivity: 0.35}
  gravel: {color: [128, 124, 118], variation: 0.18, grain_m: 0.07, reflectivity: 0.3}
  bush: {color: [58, 78, 44], variation: 0.22, grain_m: 0.1, reflectivity: 0.4}
  tree: {color: [34, 52, 36], variation: 0.2, grain_m: 0.3, reflectivity: 0.45}
  grass: {color: [120, 126, 70], variation: 0.22, grain_m: 0.08, reflectivity: 0.45}
  rock: {color: [140, 136, 132], variation: 0.15, grain_m: 0.25, reflectivity: 0.3}
  log: {color: [96, 82, 66], variation: 0.18, grain_m: 0.2, reflectivity: 0.35}
sun: {azimuth_deg: 110.0, elevation_deg: 18.0, intensity: 0.55, ambient: 0.5, sky_zenith: [160, 168, 180], sky_horizon: [210, 212, 214]}
look: {noise_sigma: 2.5, exposure_variation: 0.08, gain: 1.0}
test_region_m: 120.0
