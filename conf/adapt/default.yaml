# The site adaptation curve (stages/adapt.py, terrainrisk.eval.adaptation): a model of one site,
# adapted with the labels of the first N seconds of a new site's drive, scored on the new site's
# test set. The pairs come from `dataset.adaptation`. The synthetic drives are about 32 s long,
# so the default stops at 30 s; for real drives use e.g. `-S 'adapt.seconds=[0,10,30,60,120]'`.
variant: density                 # the model variant (key of `model`) whose curve is measured
seconds: [0.0, 5.0, 10.0, 30.0]   # seconds of new-site driving (0 = the source model as is)
seeds: 2                         # seeds per point: mean +- std (2 keeps make repro within its 15 min)
max_images: 0                    # score only the first N test images per point (0 = all)
