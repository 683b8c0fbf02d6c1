# other_light, plus the dusk drives themselves: arroyo and mojave driven again at dusk
# (conf/site/arroyo_dusk.yaml, mojave_dusk.yaml: the same worlds and routes, only the light
# differs). Each noon model is adapted with the first N seconds of its site's dusk drive (the
# labels stage's masks of that drive, no human labels) and scored on the dusk test set: what a
# user does who drives a known site again in other light (README "Same place, other light").
# `dvc exp run -S dataset=other_light_adapt -S '+site@sites.arroyo_dusk=arroyo_dusk'
#   -S '+site@sites.arroyo_overcast=arroyo_overcast' -S '+site@sites.mojave_dusk=mojave_dusk'`
defaults:
  - other_light
  - _self_
bags:
  arroyo_dusk_train:
    path: data/raw/arroyo_dusk_train.bag
    site: arroyo_dusk
    overrides: {}
    poses: {}
  mojave_dusk_train:
    path: data/raw/mojave_dusk_train.bag
    site: mojave_dusk
    overrides: {}
    poses: {}
adaptation:
  arroyo_to_arroyo_dusk: {source: arroyo, target: arroyo_dusk, testset: arroyo_dusk}
  mojave_to_mojave_dusk: {source: mojave, target: mojave_dusk, testset: mojave_dusk}
