# The clouds stage: per camera frame, the scans of every LiDAR in a window around its time,
# deskewed, filtered, merged, voxelised and segmented into ground / obstacle.
window_before_s: 0.3      # scans up to this long before the camera time
window_after_s: 1.0       # and after it (later scans see the terrain ahead from closer)
deskew: true              # motion-compensate points with their `time` field
deskew_slices: 16
min_range: 1.0            # range crop (m from the sensor)
max_range: 80.0
remove_body: true         # drop returns inside vehicle.body_box (conf/vehicle/)
dust:                     # dust and outlier removal per scan, on near points only
  enabled: true
  max_range: 10.0         # only points nearer than this to the sensor are tested (m)
  temporal_radius: 0.2    # transient test: no point of the neighbouring scans within 0.2 m => dust
                          #   (measured on arroyo: 96 % of dust removed, 1.4 % of true points lost)
  temporal_scans: 2       # neighbouring scans compared with: this many each side per LiDAR
  radius: 0.5             # open3d radius outlier removal (radius_nb_points 0 = off)
  radius_nb_points: 0
  statistical_nb_neighbors: 0   # open3d statistical outlier removal (0 = off)
  std_ratio: 2.0
voxel: 0.15               # voxel size of the merged frame cloud (m)
ground_cell: 0.25         # ground/obstacle segmentation grid (m)
ground_window: 4.0        # morphological opening width (m): wider objects than this stay ground
obstacle_method: surface  # ground estimate the obstacle heights are measured from:
                          #   surface: a local plane (Gaussian surface_sigma) fitted to the lowest
                          #   points of the cells the opening calls ground, refitted to the cells
                          #   within surface_band of it (surface_iterations fits); follows crests,
                          #   terrace edges and bumps that the opening cuts;
                          #   opening: the grey opening of the lowest point per cell (the first
                          #   method; with obstacle_height 0.25, low 0.08, grow 0.5 as before)
surface_sigma: 1.0        # local plane fit: Gaussian radius (m)
surface_band: 0.15        # cells whose lowest point is at most this high above the estimate are ground (m)
surface_iterations: 2
surface_exclude: 0.25     # each fit leaves out the cells holding a point higher than obstacle_height
                          #   above the estimate before it, and those within this reach (m): the
                          #   lowest point under a bush or tuft is its skirt, not ground; null: off
obstacle_height: 0.165    # points higher above the ground estimate are obstacles (m)
obstacle_low_height: 0.02 # hysteresis: within obstacle_grow of an obstacle point, points higher than
obstacle_grow: 0.25       #   this are obstacles too (a bush's low flanks, grass stems). Chosen on
                          #   the worst of five sites, min(P, R) (bench/obstacles.md): 0.878
                          #   (mojave recall) with surface_exclude null and obstacle_height 0.18
                          #   -> 0.902
crop_to_camera: true      # keep what the camera can see (plus margins)
crop_margin_deg: 5.0
segment_margin_deg: 30.0
max_pose_gap_s: 0.5       # scans in a longer pose gap are skipped, never misplaced
jobs: 0                   # worker processes over frames (0 or null: one per usable core); outputs are
                          #   byte-identical for any value, and dvc.yaml leaves the key untracked
