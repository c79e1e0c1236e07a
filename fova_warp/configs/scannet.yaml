# ScanNet in the Normal-Assisted-Stereo layout (the paper's indoor training set). Set the root:
#   --data scannet --set data.train=scannet:/path/to/scannet
data:
  train: scannet:/path/to/scannet
  test: [matterport360:/path/to/matterport360]
train:
  normalise_baseline: true
