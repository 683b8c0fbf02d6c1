# The five sites (five_sites.yaml) plus the four held-out ones (moor, steppe, taiga, autumn), each
# with its own training drive and test set: the data behind docs/risk_models.md "A forest site"
# (bench/bench_density_features.py and bench/bench_threshold.py on nine sites). Built to the labels
# and test sets with
# `dvc exp run -S dataset=nine_sites -S '+site@sites.redclay=redclay' -S '+site@sites.meadow=meadow'
#  -S '+site@sites.saltpan=saltpan' -S '+site@sites.moor=moor' -S '+site@sites.steppe=steppe'
#  -S '+site@sites.taiga=taiga' -S '+site@sites.autumn=autumn' -S 'model=[density,colour]'`
# (or `dvc repro` of the score and labels stages only, after composing it with tools/compose_params.py).
defaults:
  - five_sites
  - _self_
bags:
  moor_train:
    path: data/raw/moor_train.bag
    site: moor
    overrides: {}
    poses: {}
  steppe_train:
    path: data/raw/steppe_train.bag
    site: steppe
    overrides: {}
    poses: {}
  taiga_train:
    path: data/raw/taiga_train.bag
    site: taiga
    overrides: {}
    poses: {}
  autumn_train:
    path: data/raw/autumn_train.bag
    site: autumn
    overrides: {}
    poses: {}
train_sites:
  moor: {}
  steppe: {}
  taiga: {}
  autumn: {}
testsets:
  moor:
    path: data/testsets/moor
  steppe:
    path: data/testsets/steppe
  taiga:
    path: data/testsets/taiga
  autumn:
    path: data/testsets/autumn
truth:
  moor_train:
    path: data/truth/moor_train
    site: moor
  steppe_train:
    path: data/truth/steppe_train
    site: steppe
  taiga_train:
    path: data/truth/taiga_train
    site: taiga
  autumn_train:
    path: data/truth/autumn_train
    site: autumn
