# The CPU default on a cube map (face 32x32).
name: small-cube
model:
  canonical: cube
  height: 32
  width: 32
  num_hypotheses: 32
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
