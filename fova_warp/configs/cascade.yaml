# The multi-stage (cascade) variant at the small CPU size: a full-range sweep of 32 hypotheses at
# 1/8, then 8 per-pixel hypotheses around its estimate at 1/4 (+- 1.5 deviations, uniform in the
# reciprocal-tangent coordinate), then the monocular refinement. Training as `small`.
# At the paper's 384x1024, cascade_strides [16, 8, 4] with cascade_hypotheses [32, 8] also fit.
name: cascade
model:
  architecture: cascade
  canonical: erp
  height: 64
  width: 128
  num_hypotheses: 32
  cascade_strides: [8, 4]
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
