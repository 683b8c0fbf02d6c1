# The labels stage: future wheel trajectory (paper: tau = 4 s at 10 Hz), occlusion filtering.
horizon_s: 4.0
step_s: 0.1
rho: 0.35                 # occluded when (p_r - o_r) / p_r > rho  (DESIGN.md §1 on the sign)
gate_deg: 0.5             # angular gate around each contact point's ray
method: range_image       # range_image (fast) or kdtree (exact)
cell_deg: 0.25
occluders: all            # all points, or obstacles only
near_plane: 0.5           # clip quadrilaterals at this depth (m)
without_cloud: skip       # skip, or project without occlusion filtering
min_horizon_s: 1.0
min_mask_share: 0.002
max_pose_gap_s: 0.5
overlays: true
