# The 360MVSNet-style baseline without ERA (the paper's 360MVSNet-ResNet; with
# model.mvsnet_features=fcn its 360MVSNet-FCN): `360mvsnet` with train.era off, every view's
# canonical ERP aligned with its camera, as 360MVSNet trains. See 360mvsnet.yaml for the model.
name: 360mvsnet-no-era
model:
  architecture: 360mvsnet
  canonical: erp
  height: 128
  width: 256
  num_hypotheses: 32
  cascade_strides: [16, 8, 4]
  cascade_hypotheses: [16, 8]
  uncertainty_scale: 1.5
  uncertainty_space: distance
  fusion: variance
  mvsnet_features: resnet
  refine: false
train:
  era: false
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
