# The cascade on a cube map at the small CPU size (faces 32x32): both stages sweep the 1/4 grid
# (8x8 per face; a coarser grid would not survive the regulariser's three halvings), the first
# over the full range with 32 hypotheses, the second with 8 per-pixel hypotheses around its
# estimate. From faces of 64 on, cascade_strides [8, 4] gives a coarser first stage; at the
# paper's 256, [16, 8, 4] with cascade_hypotheses [32, 8] fits as well.
name: cascade-cube
model:
  architecture: cascade
  canonical: cube
  height: 32
  width: 32
  num_hypotheses: 32
  cascade_strides: [4, 4]
  cascade_hypotheses: [8]
  uncertainty_scale: 1.5
  uncertainty_space: sampling
train:
  steps: 900
  batch_size: 2
  checkpoint_every: 100
  max_minutes: 10
optim:
  lr: 3.0e-4
  milestones: [0.6, 0.85]
  gamma: 0.3
data:
  train: synthetic:indoor-pinhole-train
  test: [synthetic:erp-test, synthetic:fisheye-test]
