# The default two sites plus a held-out sixth (conf/site/moor.yaml), on which no setting was
# chosen: how the defaults do on a site nobody tuned them on (README "A held-out site").
# `dvc exp run -S dataset=held_out -S '+site@sites.moor=moor' -S 'model=[density,colour]'`.
defaults:
  - synthetic
  - _self_
bags:
  moor_train:
    path: data/raw/moor_train.bag
    site: moor
    overrides: {}
    poses: {}
train_sites:
  moor: {}
testsets:
  moor:
    path: data/testsets/moor
adaptation:
  arroyo_to_moor: {source: arroyo, target: moor, testset: moor}
truth:
  moor_train:
    path: data/truth/moor_train
    site: moor
