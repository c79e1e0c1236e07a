# DDAD, resized export (the paper's outdoor training set); metric, no baseline normalisation.
data:
  train: ddad:/path/to/ddad
  test: [kitti360:/path/to/kitti360]
train:
  normalise_baseline: false
