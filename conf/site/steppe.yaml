# A seventh synthetic site, held out (2026-12-24). It was written after a finer frame cloud had been
# chosen on the six other sites, and was run once with the defaults and once with that candidate
# (bench/occlusion_methods.md). Nothing was chosen on it. It is a dry steppe in late afternoon:
# - a rutted orange-brown dirt track through pale ochre loess with dark basalt grit;
# - dense tall golden grass, also in the track's middle; low dark junipers;
# - a few dark basalt boulders and lone poplars;
# - long gentle swells cut by shallow gullies;
# - a sun at 35 deg and a hazy pale-blue sky.
# Not in the default run: `conf/dataset/held_out_steppe.yaml` adds it. Every key is documented in
# src/terrainrisk/sim/config.py (SiteConfig).
seed: 83
world: {length_m: 0.0, width_m: 160.0, resolution_m: 0.5, start_margin_m: 40.0, texture_resolution_m: 0.1}
terrain:
  wavelengths_m: [220.0, 70.0, 20.0, 5.0, 1.5]
  amplitudes_m: [3.0, 1.0, 0.35, 0.1, 0.035]
  washes: 6
  wash_depth_m: 0.6
  trail_flatten_m: 4.0
  trail_depth_m: 0.15
  rim_height_m: 6.0
  materials: {hardpack: 1.0, gravel: 0.25}
  material_scale_m: 25.0
trail: {material: trail, width_m: 3.2, curve_amplitude_m: 6.0, curve_wavelength_m: 140.0, edge_noise_m: 0.4, track_darkening: 0.18}
objects:
  bush: {density: 3.0, trail_density: 0.0, size_m: [0.6, 1.6], clearance_m: 2.4, patchiness: 0.6}
  tree: {density: 0.15, trail_density: 0.0, size_m: [5.0, 10.0], clearance_m: 5.0, patchiness: 0.8}
  grass: {density: 16.0, trail_density: 1.2, size_m: [0.3, 0.8], clearance_m: 1.0, patchiness: 0.35}
  rock: {density: 0.8, trail_density: 0.2, size_m: [0.3, 1.1], clearance_m: 2.4, patchiness: 0.5}
palette:
  trail: {color: [150, 100, 66], variation: 0.14, grain_m: 0.25, reflectivity: 0.3}
  hardpack: {color: [190, 170, 128], variation: 0.15, grain_m: 0.6, reflectivity: 0.35}
  gravel: {color: [70, 68, 66], variation: 0.18, grain_m: 0.06, reflectivity: 0.25}
  bush: {color: [46, 66, 48], variation: 0.2, grain_m: 0.12, reflectivity: 0.4}
  tree: {color: [90, 120, 60], variation: 0.22, grain_m: 0.35, reflectivity: 0.45}
  grass: {color: [196, 168, 96], variation: 0.22, grain_m: 0.08, reflectivity: 0.5}
  rock: {color: [60, 58, 58], variation: 0.15, grain_m: 0.3, reflectivity: 0.25}
sun: {azimuth_deg: 250.0, elevation_deg: 35.0, intensity: 0.95, ambient: 0.32, sky_zenith: [130, 160, 200], sky_horizon: [215, 220, 225]}
look: {noise_sigma: 2.0, exposure_variation: 0.06, gain: 1.0}
test_region_m: 120.0
