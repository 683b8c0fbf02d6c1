# The labels stage: future wheel trajectory (paper: tau = 4 s at 10 Hz), occlusion filtering.
horizon_s: 4.0
step_s: 0.1
# rho, gate, gate_below and occlusion_lift chosen by measurement (bench/bench_occlusion_sweep.py,
# arroyo, true poses, occluded-flag precision / recall): the paper's rho 0.35 with a round 0.5 deg
# gate 0.70 / 0.84; rho 0.25, gate 0.25 deg cut at the ray 0.83 / 0.92; and tested 0.1 m above
# the contact points 0.90 / 0.90.
rho: 0.25                 # occluded when (p_r - o_r) / p_r > rho  (DESIGN.md §1 on the sign)
gate_deg: 0.25            # angular gate around each contact point's ray
gate_below_deg: 0.0       # cloud points below a contact point's ray do not hide it (null: round gate)
occlusion_lift: 0.1        # the occlusion test looks at each contact point raised this much (m), as the truth does
method: range_image       # range_image (fast) or kdtree (exact)
cell_deg: 0.25
occluders: all            # all points, or obstacles only
near_plane: 0.5           # clip quadrilaterals at this depth (m)
without_cloud: skip       # skip, or project without occlusion filtering
min_horizon_s: 1.0
min_mask_share: 0.002
max_pose_gap_s: 0.5
overlays: true
