# Paper-scale preset (select with `simulate: paper` in conf/config.yaml or `dvc exp run -S simulate=paper`):
# about 20 km of driving per site (~2400 s at 30 km/h, ~24000 frames at 10 Hz; the extract stage
# subsamples to ~2000) with 960x594 images (set sensors.camera.model accordingly) and test sets of
# several hundred images. Hours of CPU; use sites' world.resolution_m 1.0 to keep memory moderate.
defaults:
  - default
  - _self_
duration_s: 2400.0
testset:
  frames: 900
