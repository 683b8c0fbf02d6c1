# The default two sites plus a held-out seventh (conf/site/steppe.yaml), on which no setting was
# chosen: how the defaults do on a site nobody tuned them on (README "A seventh site, held out too (steppe)").
# `dvc exp run -S dataset=held_out_steppe -S '+site@sites.steppe=steppe' -S 'model=[density,colour]'`.
defaults:
  - synthetic
  - _self_
bags:
  steppe_train:
    path: data/raw/steppe_train.bag
    site: steppe
    overrides: {}
    poses: {}
train_sites:
  steppe: {}
testsets:
  steppe:
    path: data/testsets/steppe
adaptation:
  arroyo_to_steppe: {source: arroyo, target: steppe, testset: steppe}
truth:
  steppe_train:
    path: data/truth/steppe_train
    site: steppe
