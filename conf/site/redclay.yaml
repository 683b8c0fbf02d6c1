# A third synthetic site, unlike arroyo and mojave, for choosing model settings without touching
# their test sets: reddish clay with pale gravel, dry olive grass, dense dark bushes and trees,
# terraced ground cut by ditches, a low side sun with long shadows. Not in the default run:
# `conf/dataset/three_sites.yaml` adds it (see README "Risk models").
# Every key is documented in src/terrainrisk/sim/config.py (SiteConfig).
seed: 37
world: {length_m: 0.0, width_m: 160.0, resolution_m: 0.5, start_margin_m: 40.0, texture_resolution_m: 0.1}
terrain:
  wavelengths_m: [120.0, 40.0, 10.0, 3.0, 1.0]
  amplitudes_m: [5.0, 2.0, 0.6, 0.1, 0.03]
  washes: 6
  wash_depth_m: 1.0
  trail_flatten_m: 5.0
  trail_depth_m: 0.1
  rim_height_m: 12.0
  materials: {hardpack: 1.0, gravel: 0.6, sand: 0.2}
  material_scale_m: 12.0
trail: {material: trail, width_m: 3.2, curve_amplitude_m: 14.0, curve_wavelength_m: 90.0, edge_noise_m: 0.5, track_darkening: 0.2}
objects:
  bush: {density: 5.0, trail_density: 0.0, size_m: [0.8, 2.2], clearance_m: 2.6, patchiness: 0.6}
  tree: {density: 1.0, trail_density: 0.0, size_m: [4.0, 8.0], clearance_m: 4.5, patchiness: 0.6}
  grass: {density: 10.0, trail_density: 1.0, size_m: [0.3, 0.8], clearance_m: 1.2, patchiness: 0.5}
  rock: {density: 1.5, trail_density: 0.6, size_m: [0.1, 0.7], clearance_m: 2.0, patchiness: 0.5}
palette:
  trail: {color: [164, 94, 66], variation: 0.15, grain_m: 0.3, reflectivity: 0.3}
  hardpack: {color: [146, 86, 62], variation: 0.18, grain_m: 0.5, reflectivity: 0.3}
  gravel: {color: [186, 178, 162], variation: 0.25, grain_m: 0.08, reflectivity: 0.35}
  sand: {color: [200, 150, 110], variation: 0.12, grain_m: 0.5, reflectivity: 0.35}
  bush: {color: [46, 74, 40], variation: 0.2, grain_m: 0.2, reflectivity: 0.5}
  tree: {color: [30, 54, 30], variation: 0.2, grain_m: 0.3, reflectivity: 0.45}
  grass: {color: [142, 136, 78], variation: 0.25, grain_m: 0.1, reflectivity: 0.4}
  rock: {color: [110, 96, 90], variation: 0.2, grain_m: 0.2, reflectivity: 0.2}
sun: {azimuth_deg: 260.0, elevation_deg: 18.0, intensity: 0.95, ambient: 0.3, sky_zenith: [80, 125, 195], sky_horizon: [215, 200, 190]}
look: {noise_sigma: 2.5, exposure_variation: 0.1, gain: 1.0}
test_region_m: 120.0
