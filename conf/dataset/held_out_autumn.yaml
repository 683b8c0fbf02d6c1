# The default two sites plus a held-out ninth (conf/site/autumn.yaml), on which no setting was
# chosen before it was run: how the defaults do in an autumn wood (README "A ninth site, held out
# (autumn)"). `dvc exp run -S dataset=held_out_autumn -S '+site@sites.autumn=autumn' -S 'model=[density,colour]'`.
defaults:
  - synthetic
  - _self_
bags:
  autumn_train:
    path: data/raw/autumn_train.bag
    site: autumn
    overrides: {}
    poses: {}
train_sites:
  autumn: {}
testsets:
  autumn:
    path: data/testsets/autumn
adaptation:
  arroyo_to_autumn: {source: arroyo, target: autumn, testset: autumn}
truth:
  autumn_train:
    path: data/truth/autumn_train
    site: autumn
