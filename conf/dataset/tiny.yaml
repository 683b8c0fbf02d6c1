# A one-site dataset for the end-to-end test (tests/test_e2e_repro.py): the arroyo training drive
# and test set only; the test makes it the default of its copy (with simulate=tiny, train=tiny).
bags:
  arroyo_train:
    path: data/raw/arroyo_train.bag
    site: arroyo
    overrides: {}
    poses: {}
train_sites:
  arroyo: {}
testsets:
  arroyo:
    path: data/testsets/arroyo
truth:
  arroyo_train:
    path: data/truth/arroyo_train
    site: arroyo
