# The default two sites plus a held-out eighth (conf/site/taiga.yaml), on which no setting was
# chosen before it was run: how the defaults do on a forest site (README "An eighth site, held out
# (taiga)"). `dvc exp run -S dataset=held_out_taiga -S '+site@sites.taiga=taiga' -S 'model=[density,colour]'`.
defaults:
  - synthetic
  - _self_
bags:
  taiga_train:
    path: data/raw/taiga_train.bag
    site: taiga
    overrides: {}
    poses: {}
train_sites:
  taiga: {}
testsets:
  taiga:
    path: data/testsets/taiga
adaptation:
  arroyo_to_taiga: {source: arroyo, target: taiga, testset: taiga}
truth:
  taiga_train:
    path: data/truth/taiga_train
    site: taiga
