# KITTI-360 fisheye (test only): pairs at ~1 m, metric; sparse Velodyne ground truth when present.
data:
  test: [kitti360:/path/to/kitti360]
train:
  normalise_baseline: false
