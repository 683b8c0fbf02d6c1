# The end-to-end test's preset (tests/test_e2e_repro.py): a few seconds of CPU, proves the wiring,
# not the model. Same keys as conf/train/default.yaml.
defaults:
  - default
  - _self_
input_size: [64, 96]
epochs: 2
batch_size: 4
grid_images: 2
seeds: 2                  # two seeds: the aggregation over seeds runs end to end
keep_checkpoints: 1       # the suite's disk: a ResNet-50 epoch checkpoint (weights, Adam, EMA) is 430 MB
