# The four sites (four_sites.yaml) plus saltpan (conf/site/saltpan.yaml: harsh high sun, dark
# cast shadows beside every shrub), each with its own training drive and test set:
# `dvc exp run -S dataset=five_sites -S '+site@sites.redclay=redclay' -S '+site@sites.meadow=meadow'
#  -S '+site@sites.saltpan=saltpan'`.
defaults:
  - four_sites
  - _self_
bags:
  saltpan_train:
    path: data/raw/saltpan_train.bag
    site: saltpan
    overrides: {}
    poses: {}
train_sites:
  saltpan: {}
testsets:
  saltpan:
    path: data/testsets/saltpan
truth:
  saltpan_train:
    path: data/truth/saltpan_train
    site: saltpan
