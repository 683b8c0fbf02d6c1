# The simulate stage (stages/simulate.py): a training drive per site rendered into a ROS bag with
# its ground truth (data/truth/<site>_train) and a labelled test region (data/testsets/<site>).
# Sized for the embedded default: about 1.5 min per site on 2 CPU cores. See conf/simulate/paper.yaml.
bag_format: rosbag1           # rosbag1 (.bag file) | sqlite3 | mcap (ROS2 bag folders)
start_time_s: 1700000000      # epoch second of the first message (fixed: same config => same bag)
duration_s: 32.0              # length of the drive (s); about 270 m at 30 km/h
speed_kmh: 30.0               # mean speed (the paper's)
speed_variation: 0.08         # slow relative speed variation
lateral_wander_m: 0.3         # slow wander about the trail's centre line (m)
camera_rate_hz: 10.0
image_format: jpeg            # jpeg (sensor_msgs/CompressedImage) | raw (sensor_msgs/Image rgb8)
jpeg_quality: 90
camera_latency_s: 0.03        # record time - header stamp
gt_rate_hz: 200.0             # ground-truth poses (poses_gt.parquet / .tum)
truth_horizon_s: 4.0          # future wheel trajectory of the truth (the labels stage's horizon)
truth_step_s: 0.1             # step of contacts.parquet
visibility_lift_m: 0.1        # contact points are tested for visibility this far above the ground
hood_height_m: 1.0            # the rendered hood (outline = sensors.camera.hood_polygon)
vehicle_color: [60.0, 62.0, 66.0]
contact_sheet_frames: 4
jobs: 1                       # threads rendering frames and scans ahead of the bag writer (0: one per usable core; same bytes for any value): 1 on 2 cores, where open3d already casts on both and 2 threads ran 0.94x (bench/bench_jobs.py)
odometry:                     # LIO-SAM-like /lio_sam/mapping/odometry (pose of the LiDAR frame)
  period_s: 0.15
  latency_s: 0.05
  drift_m_per_100m: 0.4       # set both drifts and noises to 0 for exact odometry
  drift_yaw_deg_per_100m: 0.3
  noise_m: 0.01
  noise_deg: 0.05
lidar:
  range_noise_m: 0.02
  dropout_base: 0.01
  dropout_far: 0.35           # added loss probability at max range (quadratic)
  dropout_grazing: 0.5        # added loss probability at grazing incidence
  dust_clumps_per_scan: 1.5
  dust_points_per_clump: 12
  latency_s: 0.005            # record time - end of the sweep
testset:
  frames: 40
  lateral_jitter_m: 1.0
  yaw_jitter_deg: 8.0
