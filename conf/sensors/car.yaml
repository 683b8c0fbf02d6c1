# A car with one front camera and one roof LiDAR (a 64-beam Ouster), no hood in view, LiDAR
# odometry of the LiDAR frame (e.g. LIO-SAM or KISS-ICP writing nav_msgs/Odometry). Select it with
# `- sensors: car` in conf/config.yaml (README "A car with one camera and one LiDAR").
# As for rzr.yaml: extract reads the mounts from the bag's /tf_static and the intrinsics from
# CameraInfo; `mount`, `model` and `lidar_model` are only what the simulator renders.
base_frame: base_link
odom_frame: odom
tf_static_topic: /tf_static
tf_topic: /tf
camera:
  image_topic: /camera/image_raw/compressed      # or a raw sensor_msgs/Image topic
  info_topic: /camera/camera_info
  frame: camera_optical
  mount: {xyz: [1.9, 0.0, 1.45], rpy: [0.0, 0.12, 0.0]}
  model:
    width: 480
    height: 297
    hfov_deg: 80.0
    D: [-0.05, 0.01, 0.0005, -0.0003, 0.0]
  hood_polygon: []             # the bonnet is out of view: nothing of the car in the images
lidars:
  roof:
    topic: /ouster/points
    frame: os_sensor
    mount: {xyz: [1.2, 0.0, 1.9], rpy: [0.0, 0.0, 0.0]}
    time_field: auto           # ouster-ros writes `t` (ns since the scan stamp); auto finds it
lidar_model:
  rate_hz: 10.0
  azimuth_resolution_deg: 0.8
  max_range: 100.0
  min_range: 0.5
odometry:
  topic: /odometry
  frame_id: odom
  child_frame_id: os_sensor
  pose_frame: os_sensor
