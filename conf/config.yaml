# Root of the Hydra configuration. `make params` (or `dvc exp run`) composes it into params.yaml.
# One name everywhere: stage `labels` <-> stages/labels.py <-> params.labels <-> conf/labels/.
defaults:
  - dataset: synthetic          # which bags, training sites and test sets the pipeline runs on
  - site@sites.arroyo: arroyo   # synthetic world presets, one simulate@<site> stage each
  - site@sites.mojave: mojave
  - sensors: rzr                # topics, frames and sensor models of the vehicle's recorder
  - vehicle: rzr                # wheel geometry and body of the vehicle
  - model: [density, colour, resnet18]   # the variants trained and compared (Table I rows)
  - train: default
  - simulate: default
  - extract: default
  - poses: default
  - clouds: default
  - labels: default
  - evaluate: default
  - adapt: default
  - score: default
  - report: default
  - _self_
# Always present (possibly empty), so that dvc.yaml's foreach stages parse without them: `sites`
# (one simulate stage per synthetic site), `dataset.truth` (one score stage per simulated drive)
# and `dataset.adaptation` (one adapt stage per pair of sites with a labelled test set).
# A real-only setup drops the site@sites lines above and sets no truth.
sites: {}
dataset:
  truth: {}
  adaptation: {}
