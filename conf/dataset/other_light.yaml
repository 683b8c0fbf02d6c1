# The default two sites, plus test sets of arroyo's world in other light: at dusk and overcast
# (conf/site/arroyo_dusk.yaml, arroyo_overcast.yaml). Nothing is trained on them: every model of
# the default run is scored on them, so Table I shows what a model trained on a noon drive gives in
# the evening or under cloud (README "Same place, other light").
# `dvc exp run -S dataset=other_light -S '+site@sites.arroyo_dusk=arroyo_dusk' -S '+site@sites.arroyo_overcast=arroyo_overcast'`
defaults:
  - synthetic
  - _self_
testsets:
  arroyo_dusk:
    path: data/testsets/arroyo_dusk
  arroyo_overcast:
    path: data/testsets/arroyo_overcast
