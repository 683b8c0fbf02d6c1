# The pipeline (see README "Pipeline"). Every stage is `python -m stages.<name>`, reads only its own
# params sections from params.yaml (composed from conf/ by `make params` or `dvc exp run`).
# Code deps are by construction: the stage's own file, stages/_cli.py, the package __init__ files and
# every layer folder of src/terrainrisk/ that its import closure touches (tests/test_architecture.py
# computes the closure and fails when a file of it is not covered).
stages:
  simulate:
    # synthetic sites only: a training drive rendered into a ROS bag with its ground truth, and a
    # labelled test region
    foreach: ${sites}
    do:
      cmd: python -m stages.simulate --site '${key}' --bag 'data/raw/${key}_train.bag' --truth 'data/truth/${key}_train' --testset 'data/testsets/${key}'
      deps:
        - stages/__init__.py
        - stages/_cli.py
        - stages/simulate.py
        - src/terrainrisk/__init__.py
        - src/terrainrisk/core
        - src/terrainrisk/io
        - src/terrainrisk/sim
      params:
        - sites.${key}
        # every key of 'simulate' but simulate.jobs (how many render threads; the outputs do not
        # depend on it): tests/test_parallel_jobs.py checks that this list covers the section
        - simulate.bag_format
        - simulate.start_time_s
        - simulate.duration_s
        - simulate.speed_kmh
        - simulate.speed_variation
        - simulate.lateral_wander_m
        - simulate.camera_rate_hz
        - simulate.image_format
        - simulate.jpeg_quality
        - simulate.camera_latency_s
        - simulate.gt_rate_hz
        - simulate.truth_horizon_s
        - simulate.truth_step_s
        - simulate.visibility_lift_m
        - simulate.hood_height_m
        - simulate.vehicle_color
        - simulate.contact_sheet_frames
        - simulate.odometry
        - simulate.lidar
        - simulate.testset
        - sensors
        - vehicle
      outs:
        - data/raw/${key}_train.bag
        - data/truth/${key}_train
        - data/testsets/${key}

  extract:
    foreach: ${dataset.bags}
    do:
      cmd: python -m stages.extract --bag-id '${key}' --out 'data/extracted/${key}'
      deps:
        - ${item.path}
        - stages/__init__.py
        - stages/_cli.py
        - stages/extract.py
        - src/terrainrisk/__init__.py
        - src/terrainrisk/core
        - src/terrainrisk/io
      params:
        - dataset.bags.${key}
        - sensors
        - extract
      outs:
        - data/extracted/${key}

  poses:
    foreach: ${dataset.bags}
    do:
      cmd: python -m stages.poses --bag-id '${key}' --extracted 'data/extracted/${key}' --out 'data/poses/${key}'
      deps:
        - ${item.path}
        - data/extracted/${key}
        - stages/__init__.py
        - stages/_cli.py
        - stages/poses.py
        - src/terrainrisk/__init__.py
        - src/terrainrisk/core
        - src/terrainrisk/io
      params:
        - dataset.bags.${key}
        - sensors
        - poses
      outs:
        - data/poses/${key}

  clouds:
    foreach: ${dataset.bags}
    do:
      cmd: python -m stages.clouds --bag-id '${key}' --extracted 'data/extracted/${key}' --poses 'data/poses/${key}' --out 'data/clouds/${key}'
      deps:
        # the bag: with extract.scans: reference, data/extracted/<bag>/scans/ is an index into it
        # and the points are read from the bag itself
        - ${item.path}
        - data/extracted/${key}
        - data/poses/${key}
        - stages/__init__.py
        - stages/_cli.py
        - stages/clouds.py
        - src/terrainrisk/__init__.py
        - src/terrainrisk/core
        - src/terrainrisk/io
        - src/terrainrisk/terrain
      params:
        - dataset.bags.${key}
        - sensors.lidars      # time_field: how each LiDAR's points are timed for deskew
        - vehicle.body_box
        # every key of 'clouds' but clouds.jobs (how many workers; the outputs do not depend on it):
        # tests/test_parallel_jobs.py checks that this list covers the section
        - clouds.window_before_s
        - clouds.window_after_s
        - clouds.deskew
        - clouds.deskew_slices
        - clouds.min_range
        - clouds.max_range
        - clouds.remove_body
        - clouds.dust
        - clouds.voxel
        - clouds.ground_cell
        - clouds.ground_window
        - clouds.obstacle_height
        - clouds.obstacle_low_height
        - clouds.obstacle_grow
        - clouds.obstacle_method
        - clouds.surface_sigma
        - clouds.surface_band
        - clouds.surface_iterations
        - clouds.surface_exclude
        - clouds.crop_to_camera
        - clouds.crop_margin_deg
        - clouds.segment_margin_deg
        - clouds.max_pose_gap_s
      outs:
        - data/clouds/${key}

  labels:
    foreach: ${dataset.bags}
    do:
      cmd: python -m stages.labels --bag-id '${key}' --extracted 'data/extracted/${key}' --poses 'data/poses/${key}' --clouds 'data/clouds/${key}' --out 'data/labels/${item.site}/${key}'
      deps:
        - ${item.path}  # the bag: the scans' points are read from it (extract.scans: reference)
        - data/extracted/${key}
        - data/poses/${key}
        - data/clouds/${key}
        - stages/__init__.py
        - stages/_cli.py
        - stages/labels.py
        - src/terrainrisk/__init__.py
        - src/terrainrisk/core
        - src/terrainrisk/io
        - src/terrainrisk/terrain
      params:
        - dataset.bags.${key}
        - sensors.camera.hood_polygon
        - sensors.lidars  # the per-point time field (refine_poses: icp deskews the scans)
        - vehicle
        # every key of 'labels' but labels.jobs (how many workers; the outputs do not depend on it):
        # tests/test_parallel_jobs.py checks that this list covers the section
        - labels.horizon_s
        - labels.horizon_m
        - labels.step_s
        - labels.rho
        - labels.gate_deg
        - labels.gate_below_deg
        - labels.occlusion_lift
        - labels.occlusion
        - labels.method
        - labels.cell_deg
        - labels.ray_voxel
        - labels.ray_radius
        - labels.ray_ground_cell
        - labels.ray_end_margin
        - labels.lidar_margin
        - labels.lidar_free
        - labels.lidar_before_s
        - labels.lidar_after_s
        - labels.occluders
        - labels.near_plane
        - labels.without_cloud
        - labels.min_horizon_s
        - labels.min_speed_mps
        - labels.speed_window_s
        - labels.min_mask_share
        - labels.max_pose_gap_s
        - labels.overlays
        - labels.refine_poses
        - labels.icp_anchor_s
        - labels.icp_voxel
        - labels.icp_max_dist
        - labels.icp_iterations
        - labels.icp_min_range
        - labels.icp_max_range
        - labels.icp_min_points
        - labels.icp_min_fitness
        - labels.icp_max_rmse
        - labels.icp_min_constraint
        - labels.icp_max_correction_m
        - labels.icp_max_correction_deg
        - labels.chain_link_s
        - labels.chain_max_dist
      outs:
        - data/labels/${item.site}/${key}

  score:
    # label and cloud quality against the simulator's truth (synthetic drives only)
    foreach: ${dataset.truth}
    do:
      cmd: python -m stages.score --bag-id '${key}' --truth '${item.path}' --extracted 'data/extracted/${key}' --poses 'data/poses/${key}' --clouds 'data/clouds/${key}' --labels 'data/labels/${item.site}/${key}' --out 'metrics/score/${key}'
      deps:
        - ${item.path}
        # the bag, whose scans' points score reads (extract.scans: reference): truth exists only for
        # simulated drives, whose bag simulate writes to data/raw/<bag id>.bag (dvc.yaml cannot
        # look up dataset.bags.<bag id>.path from here: DVC has no nested interpolation)
        - data/raw/${key}.bag
        - data/extracted/${key}
        - data/poses/${key}
        - data/clouds/${key}
        - data/labels/${item.site}/${key}
        - stages/__init__.py
        - stages/_cli.py
        - stages/score.py
        - src/terrainrisk/__init__.py
        - src/terrainrisk/core
        - src/terrainrisk/io
        - src/terrainrisk/terrain
      params:
        - dataset.bags.${key}
        - sensors.camera.hood_polygon
        - vehicle
        # every key of 'clouds' but clouds.jobs (how many workers; the outputs do not depend on it):
        # tests/test_parallel_jobs.py checks that this list covers the section
        - clouds.window_before_s
        - clouds.window_after_s
        - clouds.deskew
        - clouds.deskew_slices
        - clouds.min_range
        - clouds.max_range
        - clouds.remove_body
        - clouds.dust
        - clouds.voxel
        - clouds.ground_cell
        - clouds.ground_window
        - clouds.obstacle_height
        - clouds.obstacle_low_height
        - clouds.obstacle_grow
        - clouds.obstacle_method
        - clouds.surface_sigma
        - clouds.surface_band
        - clouds.surface_iterations
        - clouds.surface_exclude
        - clouds.crop_to_camera
        - clouds.crop_margin_deg
        - clouds.segment_margin_deg
        - clouds.max_pose_gap_s
        # every key of 'labels' but labels.jobs (how many workers; the outputs do not depend on it):
        # tests/test_parallel_jobs.py checks that this list covers the section
        - labels.horizon_s
        - labels.horizon_m
        - labels.step_s
        - labels.rho
        - labels.gate_deg
        - labels.gate_below_deg
        - labels.occlusion_lift
        - labels.occlusion
        - labels.method
        - labels.cell_deg
        - labels.ray_voxel
        - labels.ray_radius
        - labels.ray_ground_cell
        - labels.ray_end_margin
        - labels.lidar_margin
        - labels.lidar_free
        - labels.lidar_before_s
        - labels.lidar_after_s
        - labels.occluders
        - labels.near_plane
        - labels.without_cloud
        - labels.min_horizon_s
        - labels.min_speed_mps
        - labels.speed_window_s
        - labels.min_mask_share
        - labels.max_pose_gap_s
        - labels.overlays
        - labels.refine_poses
        - labels.icp_anchor_s
        - labels.icp_voxel
        - labels.icp_max_dist
        - labels.icp_iterations
        - labels.icp_min_range
        - labels.icp_max_range
        - labels.icp_min_points
        - labels.icp_min_fitness
        - labels.icp_max_rmse
        - labels.icp_min_constraint
        - labels.icp_max_correction_m
        - labels.icp_max_correction_deg
        - labels.chain_link_s
        - labels.chain_max_dist
        # every key of 'score' but score.jobs (how many workers; the outputs do not depend on it):
        # tests/test_parallel_jobs.py checks that this list covers the section
        - score.true_pose_every
        - score.registration_frames
      metrics:
        - metrics/score/${key}/metrics.json:
            cache: false

  train:
    # one model variant (a key of params `model`) per site, trained over train.seeds seeds.
    # models/<site>/<variant>/checkpoints/ (resume after an interruption) is deliberately not an
    # output: DVC would delete it before a re-run; the train stage discards checkpoints of other params or code.
    matrix:
      site: ${dataset.train_sites}
      variant: ${model}
    cmd: python -m stages.train --site '${item.site}' --variant '${item.variant}' --labels 'data/labels/${item.site}' --out 'models/${item.site}/${item.variant}'
    deps:
      - data/labels/${item.site}
      - stages/__init__.py
      - stages/_cli.py
      - stages/train.py
      - src/terrainrisk/__init__.py
      - src/terrainrisk/core
      - src/terrainrisk/learn
    params:
      - model.${item.variant}
      - train
      - sensors.camera.hood_polygon   # a density model with exclude_hood leaves it out
    outs:
      - models/${item.site}/${item.variant}/model.pt
      - models/${item.site}/${item.variant}/model.ts
      - models/${item.site}/${item.variant}/model.onnx
      - models/${item.site}/${item.variant}/seeds        # the further seeds' model.pt
      - models/${item.site}/${item.variant}/live/plots/images   # input | reconstruction | error grids
    metrics:
      - models/${item.site}/${item.variant}/metrics.json:
          cache: false
    plots:
      - models/${item.site}/${item.variant}/live/plots/metrics:
          x: step
          cache: false

  evaluate:
    # every seed of a model variant on a test set: metrics.json holds the first seed's figures
    # and their mean +- std over the seeds (`seeds`)
    matrix:
      site: ${dataset.train_sites}
      variant: ${model}
      testset: ${dataset.testsets}
    cmd: python -m stages.evaluate --model 'models/${item.site}/${item.variant}/model.pt' --testset-id '${item.testset}' --out 'eval/${item.site}_${item.variant}__${item.testset}'
    deps:
      - models/${item.site}/${item.variant}/model.pt
      - models/${item.site}/${item.variant}/seeds
      - data/testsets/${item.testset}
      - stages/__init__.py
      - stages/_cli.py
      - stages/evaluate.py
      - src/terrainrisk/__init__.py
      - src/terrainrisk/core
      - src/terrainrisk/learn
      - src/terrainrisk/eval
    params:
      - dataset.testsets.${item.testset}
      - evaluate
    outs:
      - eval/${item.site}_${item.variant}__${item.testset}/figures
    metrics:
      - eval/${item.site}_${item.variant}__${item.testset}/metrics.json:
          cache: false
    plots:
      - eval/${item.site}_${item.variant}__${item.testset}/roc.csv:
          x: fpr
          y: tpr
          x_label: false positive rate (ground flagged high-risk)
          y_label: true positive rate (vegetation flagged high-risk)
          cache: false

  adapt:
    # the site adaptation curve of a (source -> new site) pair of dataset.adaptation
    foreach: ${dataset.adaptation}
    do:
      cmd: python -m stages.adapt --pair '${key}' --out 'eval/adaptation/${key}'
      deps:
        - models/${item.source}/${adapt.variant}/model.pt
        - data/labels/${item.target}
        - data/testsets/${item.testset}
        - stages/__init__.py
        - stages/_cli.py
        - stages/adapt.py
        - src/terrainrisk/__init__.py
        - src/terrainrisk/core
        - src/terrainrisk/learn
        - src/terrainrisk/eval
      params:
        - dataset.adaptation.${key}
        - dataset.testsets.${item.testset}
        - adapt
        - model.${adapt.variant}
        - train
        - evaluate
      outs:
        - eval/adaptation/${key}/curve.png
      metrics:
        - eval/adaptation/${key}/metrics.json:
            cache: false
      plots:
        - eval/adaptation/${key}/summary.csv:
            x: seconds
            y: auroc_mean
            cache: false
        - eval/adaptation/${key}/curve.csv:
            cache: false

  report:
    cmd: python -m stages.report --eval eval --out reports
    deps:
      - eval
      - stages/__init__.py
      - stages/_cli.py
      - stages/report.py
      - src/terrainrisk/__init__.py
      - src/terrainrisk/core
      - src/terrainrisk/eval
    params:
      - report
    outs:
      - reports/figures
      - reports/table1.md:
          cache: false
      - reports/table1.csv:
          cache: false
      - reports/adaptation.csv:
          cache: false

