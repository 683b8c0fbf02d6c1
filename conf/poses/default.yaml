# Stage `poses` (stages/poses.py): a pose source -> base_link poses in odom (data/poses/<id>/).
# A bag entry may override any key (dataset.bags.<id>.poses), e.g. {source: {kind: tum, file: ...}}.
source:
  kind: odometry          # odometry | pose | path | tf | lio_sam_pcd | tum | kitti
  topic: null             # bag topic for odometry/pose/path; null: sensors.odometry.topic
  file: null              # pose file for lio_sam_pcd / tum / kitti
  times_file: null        # kitti: the times file (seconds a line)
  time_offset_s: 0.0      # added to file times (KITTI times start at 0)
  pose_frame: null        # frame whose pose the source gives; null: sensors.odometry.pose_frame
                          # (kind tf: the chain's child frame); base_link when it is the body
  parent_frame: null      # kind tf: chain parent; null: sensors.odom_frame
  child_frame: null       # kind tf: chain child; null: sensors.base_frame
  stamp: header           # header (message stamps) | bag (recording times)
gap_warn_s: 0.5           # gaps between poses longer than this are listed in report.json (and end a smoothing stretch)
# the odometry's pose-to-pose jitter, smoothed: each pose from a quadratic in time fitted to the
# poses within this window (s; 0 = the poses as recorded). Chosen on the worst of five synthetic
# sites (redclay's terraces and ditches: longer windows smooth away the vehicle's own pitching);
# docs/labels_quality.md "The odometry's jitter is smoothed"
smooth_s: 0.6
require_coverage: true    # poses must cover the extracted camera frames' time range
default_typestore: ros2_humble   # rosbags typestore for ROS2 bags without message definitions
