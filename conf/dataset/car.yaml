# The README's real-vehicle example ("A car with one camera and one LiDAR"): one drive of a car
# recorded with the `car` sensors preset. Select with `- dataset: car`, `- sensors: car` and
# `- vehicle: car` in conf/config.yaml, without the site@sites lines.
bags:
  drive1:
    path: data/bags/drive1.bag
    site: city
    overrides: {}
    poses: {}
train_sites:
  city: {}
testsets: {}
truth: {}
adaptation: {}
