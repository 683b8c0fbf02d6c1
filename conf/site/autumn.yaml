# A ninth synthetic site, held out (2026-12-24): written after the density features had been chosen
# on the eight others, run once to check that choice; nothing was chosen on it. A deciduous wood
# in autumn:
# - a dark brown earth track through orange-brown leaf litter with grey flint (ground and
#   vegetation in the same warm hues);
# - yellow-orange birches and oaks, red-brown bramble and hazel shrubs, pale dry grass tufts;
# - fallen branches and logs, a few flint boulders; rolling ground with a few ditches;
# - a 28 deg sun through a pale hazy sky.
# Not in the default run: `conf/dataset/held_out_autumn.yaml` adds it. Every key is documented in
# src/terrainrisk/sim/config.py (SiteConfig).
seed: 113
world: {length_m: 0.0, width_m: 160.0, resolution_m: 0.5, start_margin_m: 40.0, texture_resolution_m: 0.1}
terrain:
  wavelengths_m: [160.0, 60.0, 18.0, 4.0, 1.2]
  amplitudes_m: [2.5, 1.2, 0.4, 0.12, 0.035]
  washes: 3
  wash_depth_m: 0.5
  trail_flatten_m: 4.0
  trail_depth_m: 0.12
  rim_height_m: 5.0
  materials: {hardpack: 1.0, gravel: 0.2}
  material_scale_m: 14.0
trail: {material: trail, width_m: 3.0, curve_amplitude_m: 7.0, curve_wavelength_m: 110.0, edge_noise_m: 0.5, track_darkening: 0.2}
objects:
  bush: {density: 6.0, trail_density: 0.0, size_m: [0.5, 1.5], clearance_m: 2.0, patchiness: 0.6}
  tree: {density: 0.8, trail_density: 0.0, size_m: [5.0, 12.0], clearance_m: 3.5, patchiness: 0.6}
  grass: {density: 6.0, trail_density: 0.5, size_m: [0.2, 0.6], clearance_m: 1.2, patchiness: 0.5}
  rock: {density: 0.5, trail_density: 0.1, size_m: [0.3, 0.9], clearance_m: 2.0, patchiness: 0.6}
  log: {density: 0.4, trail_density: 0.0, size_m: [2.0, 6.0], clearance_m: 1.6, patchiness: 0.5}
palette:
  trail: {color: [96, 72, 54], variation: 0.15, grain_m: 0.25, reflectivity: 0.3}
  hardpack: {color: [150, 96, 52], variation: 0.22, grain_m: 0.12, reflectivity: 0.35}
  gravel: {color: [150, 148, 140], variation: 0.18, grain_m: 0.07, reflectivity: 0.3}
  bush: {color: [130, 60, 40], variation: 0.22, grain_m: 0.1, reflectivity: 0.4}
  tree: {color: [196, 150, 50], variation: 0.22, grain_m: 0.3, reflectivity: 0.45}
  grass: {color: [200, 180, 120], variation: 0.2, grain_m: 0.08, reflectivity: 0.45}
  rock: {color: [160, 158, 150], variation: 0.15, grain_m: 0.25, reflectivity: 0.3}
  log: {color: [84, 66, 50], variation: 0.18, grain_m: 0.2, reflectivity: 0.35}
sun: {azimuth_deg: 160.0, elevation_deg: 28.0, intensity: 0.8, ambient: 0.4, sky_zenith: [150, 175, 205], sky_horizon: [215, 215, 210]}
look: {noise_sigma: 2.0, exposure_variation: 0.07, gain: 1.0}
test_region_m: 120.0
