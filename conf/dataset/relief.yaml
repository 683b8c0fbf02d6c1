# The default two sites, plus arroyo's world on twice and four times its relief
# (conf/site/hills.yaml, cliffs.yaml) as drives with their truth: a check of the label goals on
# steep ground (README "Steep ground"). Nothing is trained on them; their score stages only:
# `dvc exp run -S dataset=relief -S '+site@sites.hills=hills' -S '+site@sites.cliffs=cliffs'
#   score@hills_train score@cliffs_train`
defaults:
  - synthetic
  - _self_
bags:
  hills_train:
    path: data/raw/hills_train.bag
    site: hills
    overrides: {}
    poses: {}
  cliffs_train:
    path: data/raw/cliffs_train.bag
    site: cliffs
    overrides: {}
    poses: {}
truth:
  hills_train:
    path: data/truth/hills_train
    site: hills
  cliffs_train:
    path: data/truth/cliffs_train
    site: cliffs
