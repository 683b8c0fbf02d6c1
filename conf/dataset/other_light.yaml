# The default two sites, plus test sets of their worlds in other light: arroyo at dusk and
# overcast, mojave at dusk (conf/site/arroyo_dusk.yaml, arroyo_overcast.yaml, mojave_dusk.yaml).
# Nothing is trained on them: every model of the default run is scored on them, so Table I shows
# what a model trained on a noon drive gives in the evening or under cloud (README "Same place,
# other light").
# `dvc exp run -S dataset=other_light -S '+site@sites.arroyo_dusk=arroyo_dusk'
#   -S '+site@sites.arroyo_overcast=arroyo_overcast' -S '+site@sites.mojave_dusk=mojave_dusk'`
defaults:
  - synthetic
  - _self_
testsets:
  arroyo_dusk:
    path: data/testsets/arroyo_dusk
  arroyo_overcast:
    path: data/testsets/arroyo_overcast
  mojave_dusk:
    path: data/testsets/mojave_dusk
