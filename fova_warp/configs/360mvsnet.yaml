# The 360MVSNet-style baseline (supplementary, "360MVSNet"), trained with ERA as the paper's
# 360MVSNet-ResNet-ERA: ResNet34 f1-f3 reduced to 8/16/32 channels, a CasMVSNet cascade on ERP at
# strides 16, 8, 4 with per-channel variance costs, reciprocal-tangent hypotheses in the first
# stage and UCS-Net's uncertainty-aware ranges (in distance) after; no refinement.
# 128x256 is the smallest ERP where the 1/16 stage survives the regulariser's three halvings.
# Set model.mvsnet_features=fcn for CasMVSNet's FCN features (the paper's 360MVSNet-FCN).
name: 360mvsnet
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
  era: true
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
