# Stage `extract` (stages/extract.py): one bag -> frames, camera.yaml, transforms.yaml, scans.
select:
  mode: time              # every | time | distance (distance travelled, from sensors.odometry.topic)
  every: 1                # mode every: keep every n-th camera frame
  min_interval_s: 0.2     # mode time: 0.2 s keeps about 5 of the simulator's 10 frames/s
  min_distance_m: 1.0     # mode distance: metres travelled between kept frames
  tolerance: 0.1          # fraction of the interval/distance forgiven for stamp jitter
  odometry_span: true     # keep only frames inside the time span of sensors.odometry.topic (if in the bag)
default_typestore: ros2_humble   # rosbags typestore for ROS2 bags without message definitions
tf_dynamic: false         # also take sensor mounts from /tf when /tf_static lacks them
workers: 2                # threads encoding and writing images
png_compression: 1        # zlib level of PNGs written from raw sensor_msgs/Image (lossless)
scan_fields: []           # LiDAR fields written beside x, y, z and the point time, e.g. [intensity, ring] (the pipeline reads none)
scans: reference          # reference: read the scans' points from the bag (ROS1, uncompressed chunks; else copied, with an INFO line why): keep the bag where it is. copy: copy them here
