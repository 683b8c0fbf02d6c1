dataset:
  bags:
    arroyo_train:
      path: data/raw/arroyo_train.bag
      site: arroyo
      overrides: {}
      poses: {}
    mojave_train:
      path: data/raw/mojave_train.bag
      site: mojave
      overrides: {}
      poses: {}
  train_sites:
    arroyo: {}
    mojave: {}
  testsets:
    arroyo:
      path: data/testsets/arroyo
    mojave:
      path: data/testsets/mojave
  adaptation:
    arroyo_to_mojave:
      source: arroyo
      target: mojave
      testset: mojave
    mojave_to_arroyo:
      source: mojave
      target: arroyo
      testset: arroyo
  truth:
    arroyo_train:
      path: data/truth/arroyo_train
      site: arroyo
    mojave_train:
      path: data/truth/mojave_train
      site: mojave
sites:
  arroyo:
    seed: 11
    world:
      length_m: 0.0
      width_m: 160.0
      resolution_m: 0.5
      start_margin_m: 40.0
      texture_resolution_m: 0.1
    terrain:
      wavelengths_m:
      - 150.0
      - 50.0
      - 15.0
      - 4.0
      - 1.5
      amplitudes_m:
      - 7.0
      - 2.5
      - 0.5
      - 0.08
      - 0.025
      washes: 4
      wash_depth_m: 1.2
      trail_flatten_m: 5.0
      trail_depth_m: 0.12
      rim_height_m: 14.0
      materials:
        gravel: 1.0
        sand: 0.45
        hardpack: 0.35
      material_scale_m: 18.0
    trail:
      material: trail
      width_m: 3.4
      curve_amplitude_m: 16.0
      curve_wavelength_m: 110.0
      edge_noise_m: 0.4
      track_darkening: 0.18
    objects:
      bush:
        density: 6.0
        trail_density: 0.0
        size_m:
        - 1.0
        - 2.8
        clearance_m: 2.8
        patchiness: 0.4
      tree:
        density: 0.5
        trail_density: 0.0
        size_m:
        - 4.0
        - 9.0
        clearance_m: 5.0
        patchiness: 0.5
      grass:
        density: 12.0
        trail_density: 1.5
        size_m:
        - 0.2
        - 0.55
        clearance_m: 1.2
        patchiness: 0.5
      rock:
        density: 2.0
        trail_density: 0.8
        size_m:
        - 0.15
        - 0.9
        clearance_m: 2.0
        patchiness: 0.5
      log:
        density: 0.15
        trail_density: 0.0
        size_m:
        - 1.5
        - 4.0
        clearance_m: 3.0
        patchiness: 0.3
    palette:
      trail:
        color:
        - 150
        - 118
        - 88
        variation: 0.15
        grain_m: 0.3
        reflectivity: 0.25
      gravel:
        color:
        - 140
        - 134
        - 124
        variation: 0.3
        grain_m: 0.08
        reflectivity: 0.3
      sand:
        color:
        - 188
        - 168
        - 134
        variation: 0.12
        grain_m: 0.5
        reflectivity: 0.35
      hardpack:
        color:
        - 158
        - 134
        - 104
        variation: 0.15
        grain_m: 0.6
        reflectivity: 0.3
      bush:
        color:
        - 58
        - 96
        - 40
        variation: 0.2
        grain_m: 0.2
        reflectivity: 0.5
      tree:
        color:
        - 44
        - 82
        - 34
        variation: 0.2
        grain_m: 0.3
        reflectivity: 0.45
      grass:
        color:
        - 112
        - 132
        - 62
        variation: 0.25
        grain_m: 0.1
        reflectivity: 0.4
      rock:
        color:
        - 122
        - 116
        - 110
        variation: 0.2
        grain_m: 0.2
        reflectivity: 0.2
      log:
        color:
        - 96
        - 76
        - 56
        variation: 0.15
        grain_m: 0.2
        reflectivity: 0.2
    sun:
      azimuth_deg: 200.0
      elevation_deg: 35.0
      intensity: 1.0
      ambient: 0.35
      sky_zenith:
      - 70
      - 120
      - 200
      sky_horizon:
      - 185
      - 205
      - 228
    look:
      noise_sigma: 2.5
      exposure_variation: 0.08
      gain: 1.0
    test_region_m: 120.0
  mojave:
    seed: 23
    world:
      length_m: 0.0
      width_m: 160.0
      resolution_m: 0.5
      start_margin_m: 40.0
      texture_resolution_m: 0.1
    terrain:
      wavelengths_m:
      - 200.0
      - 60.0
      - 15.0
      - 4.0
      - 1.5
      amplitudes_m:
      - 2.5
      - 1.0
      - 0.25
      - 0.06
      - 0.02
      washes: 2
      wash_depth_m: 0.6
      trail_flatten_m: 4.0
      trail_depth_m: 0.08
      rim_height_m: 10.0
      materials:
        sand: 1.0
        hardpack: 0.5
        gravel: 0.15
      material_scale_m: 25.0
    trail:
      material: sand
      width_m: 3.6
      curve_amplitude_m: 10.0
      curve_wavelength_m: 140.0
      edge_noise_m: 0.5
      track_darkening: 0.12
    objects:
      bush:
        density: 2.5
        trail_density: 0.0
        size_m:
        - 0.5
        - 1.4
        clearance_m: 2.6
        patchiness: 0.3
      grass:
        density: 4.0
        trail_density: 0.6
        size_m:
        - 0.15
        - 0.4
        clearance_m: 1.2
        patchiness: 0.4
      rock:
        density: 1.0
        trail_density: 0.4
        size_m:
        - 0.1
        - 0.6
        clearance_m: 2.0
        patchiness: 0.6
    palette:
      sand:
        color:
        - 214
        - 190
        - 150
        variation: 0.1
        grain_m: 0.4
        reflectivity: 0.4
      hardpack:
        color:
        - 190
        - 164
        - 128
        variation: 0.15
        grain_m: 0.6
        reflectivity: 0.35
      gravel:
        color:
        - 160
        - 150
        - 134
        variation: 0.25
        grain_m: 0.08
        reflectivity: 0.3
      bush:
        color:
        - 118
        - 124
        - 94
        variation: 0.15
        grain_m: 0.15
        reflectivity: 0.45
      grass:
        color:
        - 152
        - 146
        - 102
        variation: 0.2
        grain_m: 0.1
        reflectivity: 0.4
      rock:
        color:
        - 132
        - 112
        - 96
        variation: 0.2
        grain_m: 0.2
        reflectivity: 0.2
    sun:
      azimuth_deg: 150.0
      elevation_deg: 60.0
      intensity: 1.25
      ambient: 0.28
      sky_zenith:
      - 60
      - 115
      - 205
      sky_horizon:
      - 200
      - 215
      - 235
    look:
      noise_sigma: 2.0
      exposure_variation: 0.06
      gain: 1.0
    test_region_m: 120.0
sensors:
  base_frame: base_link
  odom_frame: odom
  tf_static_topic: /tf_static
  tf_topic: /tf
  camera:
    image_topic: /camera/front/image_raw/compressed
    info_topic: /camera/front/camera_info
    frame: camera_front_optical
    mount:
      xyz:
      - 1.2
      - 0.0
      - 1.75
      rpy:
      - 0.0
      - 0.2
      - 0.0
    model:
      width: 480
      height: 297
      hfov_deg: 80.0
      D:
      - -0.05
      - 0.01
      - 0.0005
      - -0.0003
      - 0.0
    hood_polygon:
    - - 0.0
      - 1.0
    - - 0.0
      - 0.93
    - - 0.2
      - 0.87
    - - 0.8
      - 0.87
    - - 1.0
      - 0.93
    - - 1.0
      - 1.0
  lidars:
    front:
      topic: /velodyne_front/velodyne_points
      frame: velodyne_front
      mount:
        xyz:
        - 1.0
        - 0.0
        - 2.0
        rpy:
        - 0.0
        - 0.0
        - 0.0
    left:
      topic: /velodyne_left/velodyne_points
      frame: velodyne_left
      mount:
        xyz:
        - 1.6
        - 0.55
        - 1.6
        rpy:
        - 0.0
        - 0.12
        - 0.6
    right:
      topic: /velodyne_right/velodyne_points
      frame: velodyne_right
      mount:
        xyz:
        - 1.6
        - -0.55
        - 1.6
        rpy:
        - 0.0
        - 0.12
        - -0.6
  lidar_model:
    rate_hz: 10.0
    azimuth_resolution_deg: 0.8
    max_range: 100.0
    min_range: 0.5
  odometry:
    topic: /lio_sam/mapping/odometry
    frame_id: odom
    child_frame_id: odom_mapping
    pose_frame: velodyne_front
vehicle:
  name: polaris_rzr_s4_1000
  wheelbase: 2.67
  track: 1.52
  tyre_width: 0.25
  body_box:
    min:
    - -0.6
    - -0.85
    - 0.0
    max:
    - 3.3
    - 0.85
    - 2.1
  projected_wheels:
  - front_left
  - front_right
model:
  density:
    kind: density
    seeds: 0
    input_size:
    - 192
    - 320
    features:
    - lc_inv_mean3
    - L_std5
    - L_minstd5
    - L_minstd11
    - lc_rg_centred
    components: 6
    covariance: full
    reg_covar: 0.001
    pixels_per_frame: 2000
    max_iter: 200
    inits: 1
    trim: 0.05
    shadows: 0.0
    exclude_hood: true
    threshold: all_p75
    backbone: resnet18
    bottleneck: 256
    decoder_channels:
    - 256
    - 128
    - 64
    - 32
    - 16
    decoder_upsample: nearest
    norm: batch
    photometric: none
    weights: ''
  colour:
    kind: density
    seeds: 0
    input_size: null
    features:
    - L
    - a
    - b
    - L_std5
    components: 6
    covariance: full
    reg_covar: 0.001
    pixels_per_frame: 2000
    max_iter: 200
    inits: 1
    trim: 0.0
    shadows: 0.0
    exclude_hood: false
    threshold: driven_p95
    backbone: resnet18
    bottleneck: 256
    decoder_channels:
    - 256
    - 128
    - 64
    - 32
    - 16
    decoder_upsample: nearest
    norm: batch
    photometric: none
    weights: ''
  vae:
    kind: vae
    seeds: 0
    input_size: null
    backbone: resnet18
    bottleneck: 256
    decoder_channels:
    - 256
    - 128
    - 64
    - 32
    - 16
    decoder_upsample: nearest
    norm: batch
    photometric: scale
    weights: ''
    features:
    - a_centred
    - b_centred
    - L_std5
    - L_std11
    components: 6
    covariance: full
    reg_covar: 0.001
    pixels_per_frame: 2000
    max_iter: 200
    inits: 1
    trim: 0.05
    shadows: 0.0
    exclude_hood: false
    threshold: driven_p95
train:
  seed: 0
  seeds: 3
  input_size:
  - 96
  - 160
  epochs: 8
  batch_size: 8
  lr: 0.001
  lr_schedule: constant
  weight_decay: 0.0
  beta: 0.01
  loss_norm: pixels
  val_fraction: 0.2
  split: random
  split_blocks: 10
  min_mask_share: 0.01
  select: best
  ema_decay: 0.99
  augment_flip: 0.5
  augment_shift: 0.3
  shuffle: true
  device: auto
  amp: true
  num_workers: 0
  pin_memory: false
  threads: 0
  cache_frames: true
  resume: true
  keep_checkpoints: 2
  checkpoint_interval_s: 60.0
  grid_images: 4
  calibration_percentiles:
  - 50.0
  - 90.0
  - 95.0
  - 99.0
  - 99.9
  risk_scale_percentile: 99.0
  export_onnx: true
  onnx_opset: 17
  export_onnx_int8: true
  int8_calibration_frames: 32
  export_tolerance: 0.001
  init_from: ''
  adapt_relevance: 16.0
  drive_seconds: 0.0
simulate:
  bag_format: rosbag1
  start_time_s: 1700000000
  duration_s: 32.0
  speed_kmh: 30.0
  speed_variation: 0.08
  lateral_wander_m: 0.3
  camera_rate_hz: 10.0
  image_format: jpeg
  jpeg_quality: 90
  camera_latency_s: 0.03
  gt_rate_hz: 200.0
  truth_horizon_s: 4.0
  truth_step_s: 0.1
  visibility_lift_m: 0.1
  hood_height_m: 1.0
  vehicle_color:
  - 60.0
  - 62.0
  - 66.0
  contact_sheet_frames: 4
  jobs: 1
  odometry:
    period_s: 0.15
    latency_s: 0.05
    drift_m_per_100m: 0.4
    drift_yaw_deg_per_100m: 0.3
    noise_m: 0.01
    noise_deg: 0.05
  lidar:
    range_noise_m: 0.02
    dropout_base: 0.01
    dropout_far: 0.35
    dropout_grazing: 0.5
    dust_clumps_per_scan: 1.5
    dust_points_per_clump: 12
    latency_s: 0.005
  testset:
    frames: 40
    lateral_jitter_m: 1.0
    yaw_jitter_deg: 8.0
extract:
  select:
    mode: time
    every: 1
    min_interval_s: 0.2
    min_distance_m: 1.0
    tolerance: 0.1
    odometry_span: true
  default_typestore: ros2_humble
  tf_dynamic: false
  workers: 2
  png_compression: 1
  scan_fields: []
  scans: reference
poses:
  source:
    kind: odometry
    topic: null
    file: null
    times_file: null
    time_offset_s: 0.0
    pose_frame: null
    parent_frame: null
    child_frame: null
    stamp: header
  gap_warn_s: 0.5
  smooth_s: 0.6
  require_coverage: true
  default_typestore: ros2_humble
clouds:
  window_before_s: 0.3
  window_after_s: 1.0
  deskew: true
  deskew_slices: 16
  min_range: 1.0
  max_range: 80.0
  remove_body: true
  dust:
    enabled: true
    max_range: 10.0
    temporal_radius: 0.2
    temporal_scans: 2
    radius: 0.5
    radius_nb_points: 0
    statistical_nb_neighbors: 0
    std_ratio: 2.0
  voxel: 0.15
  ground_cell: 0.25
  ground_window: 4.0
  obstacle_method: surface
  surface_sigma: 1.0
  surface_band: 0.15
  surface_iterations: 2
  surface_exclude: 0.25
  obstacle_height: 0.165
  obstacle_low_height: 0.02
  obstacle_grow: 0.25
  crop_to_camera: true
  crop_margin_deg: 5.0
  segment_margin_deg: 30.0
  max_pose_gap_s: 0.5
  jobs: 0
labels:
  horizon_s: 4.0
  horizon_m: null
  step_s: 0.1
  occlusion: combined
  rho: 0.25
  gate_deg: 0.25
  gate_below_deg: 0.0
  occlusion_lift: 0.06
  method: range_image
  cell_deg: 0.25
  ray_voxel: 0.15
  ray_radius: 0.1
  ray_ground_cell: 0.25
  ray_end_margin: 0.15
  lidar_margin: 0.1
  lidar_free: vote
  lidar_before_s: 0.5
  lidar_after_s: 2.0
  occluders: all
  near_plane: 0.5
  without_cloud: skip
  min_horizon_s: 1.0
  min_speed_mps: 0.0
  speed_window_s: 1.0
  min_mask_share: 0.002
  max_pose_gap_s: 0.5
  overlays: true
  jobs: 0
  refine_poses: chain
  icp_anchor_s: 1.0
  icp_voxel: 0.2
  icp_max_dist: 0.5
  icp_iterations: 30
  icp_min_range: 1.0
  icp_max_range: 40.0
  icp_min_points: 500
  icp_min_fitness: 0.5
  icp_max_rmse: 0.3
  icp_min_constraint: 0.01
  icp_max_correction_m: 0.5
  icp_max_correction_deg: 2.0
  chain_link_s: 0.5
  chain_max_dist: 0.35
evaluate:
  device: cpu
  batch_size: 8
  smooth_kernel: 0
  smooth: box
  roc_bins: 8192
  roc_points: 300
  max_fpr: 0.05
  label_resize: false
  class_map: null
  n_samples: 6
  hist_bins: 30
  max_images: 0
  read_threads: 2
adapt:
  variant: density
  seconds:
  - 0.0
  - 5.0
  - 10.0
  - 30.0
  seeds: 2
  max_images: 0
score:
  true_pose_every: 2
  registration_frames: 5
  jobs: 0
report:
  decimals: 1
  testsets: []
  figure_dpi: 120
  paper_reference: true
