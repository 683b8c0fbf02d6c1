# The embedded default: the synthetic sites rendered by the simulate stage.
# To run on your own drives, copy this file (e.g. conf/dataset/mydrives.yaml), point `bags` at your
# recordings (added with `dvc add`), and select it in conf/config.yaml (`dataset: mydrives`).
bags:
  # id (letters, digits, underscore) -> one recording (a ROS1 .bag, a ROS2 bag folder, or a list of split files)
  arroyo_train:
    path: data/raw/arroyo_train.bag
    site: arroyo                # training site this drive belongs to
    overrides: {}               # per-bag overrides of the `sensors` section (topics, frames)
    poses: {}                   # per-bag overrides of the `poses` section (pose source)
  mojave_train:
    path: data/raw/mojave_train.bag
    site: mojave
    overrides: {}
    poses: {}
train_sites:
  # one model is trained per site on the labels of all its bags (data/labels/<site>/)
  arroyo: {}
  mojave: {}
testsets:
  # id -> a folder of images + semantic label images + a class mapping (see README, "Test sets")
  arroyo:
    path: data/testsets/arroyo
  mojave:
    path: data/testsets/mojave
adaptation:
  # pair id -> adapt the model of `source` with the labels of `target` (its first N seconds of
  # driving, `adapt.seconds`) and score it on `testset`: the adaptation curve (stages/adapt.py).
  # Leave it out when there is no labelled test set of a new site.
  arroyo_to_mojave: {source: arroyo, target: mojave, testset: mojave}
  mojave_to_arroyo: {source: mojave, target: arroyo, testset: arroyo}
truth:
  # bag id -> the simulator's ground truth beside it; only the `score` stage reads it.
  # A real drive has no truth: leave it out (or set `truth: {}`), and no score stage is made.
  arroyo_train:
    path: data/truth/arroyo_train
    site: arroyo
  mojave_train:
    path: data/truth/mojave_train
    site: mojave
