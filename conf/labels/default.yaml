# The labels stage: future wheel trajectory (paper: tau = 4 s at 10 Hz), occlusion filtering.
# The trajectory ends after horizon_s seconds or horizon_m metres driven, whichever comes first
# (null turns a limit off; at least one is set). 4 s suits a fast off-road vehicle; a walking-speed
# robot or a car in traffic wants a distance: horizon_s: null, horizon_m: 15.
horizon_s: 4.0
horizon_m: null
step_s: 0.1
# rho, gate, gate_below and occlusion_lift chosen by measurement (bench/bench_occlusion_sweep.py,
# arroyo, true poses, occluded-flag precision / recall): the paper's rho 0.35 with a round 0.5 deg
# gate 0.70 / 0.84; rho 0.25, gate 0.25 deg cut at the ray 0.83 / 0.92; and tested 0.1 m above
# the contact points 0.90 / 0.90.
# occlusion: the test of whether a contact point is hidden. spherical: the paper's (a cloud point
# near its ray and closer than it by the fraction rho; keys rho .. cell_deg). voxel: the segment
# from the camera to the point is cast through the frame cloud (obstacle voxels, ground height
# map; keys ray_*), with no site-tuned threshold. lidar_range: the LiDAR scans nearest the frame as
# range images in their own frames: hidden when more scans' rays just above the point ended
# before it than went on (key lidar_margin). combined: voxel with whole voxels, less the ray
# samples the LiDAR scans of lidar_before_s .. lidar_after_s saw through (lidar_free). Measured on
# four sites (bench/occlusion_methods.md, bench/bench_occlusion_methods.py, LIO-SAM poses,
# occluded-flag P / R), chosen on the worst site, min(P, R): spherical 0.69 (meadow R), voxel
# 0.71, lidar_range 0.58 (meadow R; it sees from 0.3 m above and behind the camera, over what
# hides the ground from it), combined with the four-ray free space (lidar_free all_rays, margin
# 0.15) 0.88 (meadow P 0.88 / R 0.89), combined with the vote (lidar_free vote, margin 0.1) 0.92
# (meadow P 0.93 / R 0.92; arroyo 0.98 / 0.97, mojave 1.00 / 1.00, redclay 0.95 / 0.96), so it is
# the default. It costs time: the labels stage is 1.4-2.8x slower per frame than with spherical
# (17-26 against 9-13 ms, one run; the vote costs what all_rays did). A LiDAR whose scans are not a
# spinning multi-beam one's gives no free space (a warning): the voxel test with whole voxels
# there. Meadow's precision (0.93) is short of 0.95: its remaining errors graze grass tops and
# tuft edges within a few cm (bench/occlusion_methods.md).
occlusion: combined
rho: 0.25                 # occluded when (p_r - o_r) / p_r > rho  (DESIGN.md §1 on the sign)
gate_deg: 0.25            # angular gate around each contact point's ray
gate_below_deg: 0.0       # cloud points below a contact point's ray do not hide it (null: round gate)
# occlusion_lift: the test looks at each contact point raised this much (m). The truth raises it
# 0.1 m (simulate.visibility_lift_m); with refine_poses: chain, 0.06 gave the best worst site of
# five (meadow: 0.05 / 0.06 / 0.075 / 0.1 -> min(P, R) 0.905 / 0.910 / 0.892 / 0.862; README).
occlusion_lift: 0.06
method: range_image       # range_image (fast) or kdtree (exact)
cell_deg: 0.25
ray_voxel: 0.15           # voxel: obstacle voxel edge (m; the clouds' voxel); rays sampled every half of it
ray_radius: 0.1           # voxel: a sample in an occupied voxel is blocked within this of its points' mean (m; null: anywhere)
ray_ground_cell: 0.25     # voxel: ground height map cell (m; the clouds' ground_cell); a ray below a cell's highest ground point is blocked
ray_end_margin: 0.15      # voxel: the last metres before the contact point are not tested (its own voxel)
lidar_margin: 0.1         # lidar_range, combined: a LiDAR return nearer / farther than a point by more than this (m; range noise, drift, the lift);
                          #   combined with the vote 0.05-0.2 swept, worst site (meadow) min(P, R) 0.86 / 0.90 / 0.92 / 0.92 / 0.91 / 0.89 at
                          #   0.05 / 0.075 / 0.1 / 0.125 / 0.15 / 0.2 (lidar_range: 0.05-0.6 measured, within 0.02)
lidar_free: vote          # combined: which blocked samples the LiDARs saw through: vote (each scan's ray nearest the sample votes where it
                          #   passes within ray_voxel of it: empty when it returned beyond the sample, occupied when at it, within lidar_margin;
                          #   free when empty outnumbers occupied) or all_rays (the four rays around it all returned beyond it in some scan,
                          #   the rule before; bench/occlusion_methods.md "Free space by vote")
lidar_before_s: 0.5       # combined: free space from the scans stamped 0.5 s before to 2 s after the frame (and the nearest of each LiDAR):
lidar_after_s: 2.0        #   the later ones see the far end of the 4 s track from nearer (meadow 0.3 / 1.0 s: P / R 0.84 / 0.91, 0.5 / 2.0 s: 0.88 / 0.88;
                          #   with the vote, margin 0.1, after 1 / 2 / 3 s: 0.908 / 0.917, 0.926 / 0.923, 0.939 / 0.916)
occluders: all            # all points, or obstacles only
near_plane: 0.5           # clip quadrilaterals at this depth (m)
without_cloud: skip       # skip, or project without occlusion filtering
min_horizon_s: 1.0
min_speed_mps: 0.0        # frames slower than this (mean over speed_window_s ahead) are skipped, flag slow; 0 = off
speed_window_s: 1.0
min_mask_share: 0.002
max_pose_gap_s: 0.5
overlays: true
jobs: 0                   # worker processes over frames (0 or null: one per usable core, at most one
                          #   per 60 frames); outputs are byte-identical for any value, and dvc.yaml
                          #   leaves the key untracked
# refine_poses: the relative poses over the horizon. none: the odometry's as they are. icp: each
# corrected by scan-to-map ICP (open3d point-to-plane) of the LiDAR scans along the horizon
# against those at the frame, initialised by the odometry; a registration that fails a test below
# leaves the odometry in place (terrainrisk.terrain.pose_refine; bench/pose_refine.md). chain: the
# same registrations once per chain_link_s of the drive, each set of scans to the previous one,
# shared by every frame whose horizon spans them: the default, masks within 0.006 of icp's at a
# third to a quarter of its time (bench/pose_refine.md).
refine_poses: chain
icp_anchor_s: 1.0         # icp: a registration every this far along the horizon (s), and at its end
icp_voxel: 0.2            # icp: scans downsampled to this voxel (m); normals from 3 voxels around
icp_max_dist: 0.5         # icp: correspondence distance at most (m)
icp_iterations: 30
icp_min_range: 1.0        # icp: scan points used between these ranges from the sensor (m)
icp_max_range: 40.0
icp_min_points: 500       # icp: points needed on either side, and matched
icp_min_fitness: 0.5      # icp: share of the scan's points matched, at least
icp_max_rmse: 0.3         # icp: inlier RMSE at most (m)
icp_min_constraint: 0.01  # icp: smallest eigenvalue of the matched normals' mean n nT (0..1/3): below, the scene does not pin every translation (a plane: ~0; mojave, open desert: 0.00-0.035, median 0.022; 0.02 rejected 28 % of its anchors)
icp_max_correction_m: 0.5 # icp: larger corrections of the odometry are rejected
icp_max_correction_deg: 2.0
chain_link_s: 0.5         # chain: a link every this far along the drive (s); in place of icp_anchor_s
chain_max_dist: 0.35      # chain: correspondence distance at most (m); in place of icp_max_dist
