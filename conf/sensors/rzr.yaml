# The recorder of the paper's Polaris RZR: one front camera, three VLP-32C LiDARs, LIO-SAM odometry.
# The pipeline reads extrinsics from the bag's /tf_static and intrinsics from CameraInfo; the
# `mount` and `model` entries below are what the simulator renders and writes into its bags.
base_frame: base_link
odom_frame: odom
tf_static_topic: /tf_static
tf_topic: /tf
camera:
  image_topic: /camera/front/image_raw/compressed
  info_topic: /camera/front/camera_info
  frame: camera_front_optical
  # mount of the camera optical frame in base_link: translation (m) and rpy (rad) of the *body*
  # frame (x forward, y left, z up); the optical frame (z forward, x right, y down) is derived.
  mount: {xyz: [1.2, 0.0, 1.75], rpy: [0.0, 0.20, 0.0]}
  # pinhole + radial-tangential (plumb_bob) model rendered by the simulator
  model:
    width: 480
    height: 297
    hfov_deg: 80.0
    D: [-0.05, 0.01, 0.0005, -0.0003, 0.0]
  # pixels of the vehicle itself (the hood), excluded from every training mask:
  # a polygon in normalised image coordinates (x right, y down, 0..1); empty list for none
  hood_polygon: [[0.0, 1.0], [0.0, 0.93], [0.2, 0.87], [0.8, 0.87], [1.0, 0.93], [1.0, 1.0]]
lidars:
  # id -> topic, frame, mount (xyz m, rpy rad of the LiDAR frame in base_link)
  front:
    topic: /velodyne_front/velodyne_points
    frame: velodyne_front
    mount: {xyz: [1.0, 0.0, 2.0], rpy: [0.0, 0.0, 0.0]}
  left:
    topic: /velodyne_left/velodyne_points
    frame: velodyne_left
    mount: {xyz: [1.6, 0.55, 1.6], rpy: [0.0, 0.12, 0.6]}
  right:
    topic: /velodyne_right/velodyne_points
    frame: velodyne_right
    mount: {xyz: [1.6, -0.55, 1.6], rpy: [0.0, 0.12, -0.6]}
lidar_model:
  # Velodyne VLP-32C: 32 beams, non-uniform elevations from -25 to +15 deg, 10 Hz
  rate_hz: 10.0
  azimuth_resolution_deg: 0.8
  max_range: 100.0
  min_range: 0.5
odometry:
  # LIO-SAM's mapping odometry: the pose of its LiDAR frame (not base_link) in odom
  topic: /lio_sam/mapping/odometry
  frame_id: odom
  child_frame_id: odom_mapping
  pose_frame: velodyne_front
