# A sixth synthetic site, held out: no setting was chosen on it (README "A held-out site"). An
# upland moor under an overcast sky: a dark peat track through brown peat with pale granite grit,
# dense green tussock grass (also on the track's edges), purple-brown heather, a few birches,
# pale granite boulders, steep rolling ground with peat hags, a low, weak sun and a bright grey
# sky (soft shadows, low contrast). Not in the default run: `conf/dataset/held_out.yaml` adds it.
# Every key is documented in src/terrainrisk/sim/config.py (SiteConfig).
seed: 71
world: {length_m: 0.0, width_m: 160.0, resolution_m: 0.5, start_margin_m: 40.0, texture_resolution_m: 0.1}
terrain:
  wavelengths_m: [140.0, 45.0, 15.0, 4.0, 1.2]
  amplitudes_m: [4.0, 1.6, 0.5, 0.12, 0.04]
  washes: 4
  wash_depth_m: 0.8
  trail_flatten_m: 4.5
  trail_depth_m: 0.12
  rim_height_m: 10.0
  materials: {hardpack: 1.0, gravel: 0.35}
  material_scale_m: 15.0
trail: {material: trail, width_m: 3.0, curve_amplitude_m: 10.0, curve_wavelength_m: 100.0, edge_noise_m: 0.6, track_darkening: 0.1}
objects:
  bush: {density: 7.0, trail_density: 0.0, size_m: [0.5, 1.4], clearance_m: 2.2, patchiness: 0.5}
  tree: {density: 0.4, trail_density: 0.0, size_m: [3.0, 7.0], clearance_m: 4.0, patchiness: 0.7}
  grass: {density: 12.0, trail_density: 0.8, size_m: [0.2, 0.6], clearance_m: 1.1, patchiness: 0.4}
  rock: {density: 1.0, trail_density: 0.3, size_m: [0.2, 0.9], clearance_m: 2.2, patchiness: 0.6}
palette:
  trail: {color: [72, 60, 50], variation: 0.15, grain_m: 0.3, reflectivity: 0.2}
  hardpack: {color: [98, 82, 62], variation: 0.18, grain_m: 0.5, reflectivity: 0.25}
  gravel: {color: [150, 146, 138], variation: 0.2, grain_m: 0.08, reflectivity: 0.35}
  bush: {color: [92, 64, 78], variation: 0.2, grain_m: 0.15, reflectivity: 0.4}
  tree: {color: [72, 98, 58], variation: 0.2, grain_m: 0.3, reflectivity: 0.45}
  grass: {color: [112, 132, 72], variation: 0.25, grain_m: 0.1, reflectivity: 0.45}
  rock: {color: [156, 150, 142], variation: 0.15, grain_m: 0.25, reflectivity: 0.3}
sun: {azimuth_deg: 200.0, elevation_deg: 22.0, intensity: 0.6, ambient: 0.5, sky_zenith: [150, 160, 178], sky_horizon: [205, 205, 210]}
look: {noise_sigma: 2.5, exposure_variation: 0.08, gain: 1.0}
test_region_m: 120.0
