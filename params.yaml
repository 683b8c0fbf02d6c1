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
  truth:
    arroyo_train:
      path: data/truth/arroyo_train
      site: arroyo
    mojave_train:
      path: data/truth/mojave_train
      site: mojave
sites:
  arroyo: {}
  mojave: {}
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
  tyre_radius: 0.34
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
model: {}
train: {}
simulate: {}
extract: {}
poses: {}
clouds: {}
labels: {}
evaluate: {}
score: {}
report: {}
