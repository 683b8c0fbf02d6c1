# The two default synthetic sites plus a third (conf/site/redclay.yaml), with its own training
# drive and test set: `dvc exp run -S dataset=three_sites -S '+site@sites.redclay=redclay'`.
defaults:
  - synthetic
  - _self_
bags:
  redclay_train:
    path: data/raw/redclay_train.bag
    site: redclay
    overrides: {}
    poses: {}
train_sites:
  redclay: {}
testsets:
  redclay:
    path: data/testsets/redclay
truth:
  redclay_train:
    path: data/truth/redclay_train
    site: redclay
