# A fifth synthetic site, for choosing the risk model's shadow handling without touching the
# arroyo and mojave test sets: pale caliche flats with dark basalt gravel, silvery saltbush and
# straw grass, low dunes, a harsh high sun under a deep blue sky (dark, bluish cast shadows beside
# every shrub). Not in the default run: `conf/dataset/five_sites.yaml` adds it (README "Risk models").
# Every key is documented in src/terrainrisk/sim/config.py (SiteConfig).
seed: 53
world: {length_m: 0.0, width_m: 160.0, resolution_m: 0.5, start_margin_m: 40.0, texture_resolution_m: 0.1}
terrain:
  wavelengths_m: [180.0, 60.0, 20.0, 5.0, 1.5]
  amplitudes_m: [1.5, 0.8, 0.35, 0.05, 0.02]
  washes: 1
  wash_depth_m: 0.4
  trail_flatten_m: 4.0
  trail_depth_m: 0.06
  rim_height_m: 8.0
  materials: {sand: 1.0, gravel: 0.4, hardpack: 0.3}
  material_scale_m: 20.0
trail: {material: trail, width_m: 3.6, curve_amplitude_m: 12.0, curve_wavelength_m: 120.0, edge_noise_m: 0.5, track_darkening: 0.15}
objects:
  bush: {density: 6.0, trail_density: 0.0, size_m: [0.8, 2.0], clearance_m: 2.4, patchiness: 0.4}
  grass: {density: 3.0, trail_density: 0.5, size_m: [0.15, 0.45], clearance_m: 1.2, patchiness: 0.5}
  rock: {density: 1.5, trail_density: 0.5, size_m: [0.1, 0.5], clearance_m: 2.0, patchiness: 0.6}
palette:
  trail: {color: [168, 156, 136], variation: 0.12, grain_m: 0.3, reflectivity: 0.35}
  sand: {color: [184, 176, 158], variation: 0.1, grain_m: 0.5, reflectivity: 0.4}
  hardpack: {color: [160, 150, 132], variation: 0.15, grain_m: 0.6, reflectivity: 0.35}
  gravel: {color: [104, 98, 92], variation: 0.25, grain_m: 0.08, reflectivity: 0.25}
  bush: {color: [132, 142, 134], variation: 0.15, grain_m: 0.15, reflectivity: 0.45}
  grass: {color: [186, 166, 104], variation: 0.2, grain_m: 0.1, reflectivity: 0.4}
  rock: {color: [72, 66, 62], variation: 0.2, grain_m: 0.2, reflectivity: 0.2}
sun: {azimuth_deg: 80.0, elevation_deg: 50.0, intensity: 1.2, ambient: 0.2, sky_zenith: [40, 90, 200], sky_horizon: [180, 205, 235]}
look: {noise_sigma: 2.0, exposure_variation: 0.06, gain: 1.0}
test_region_m: 120.0
