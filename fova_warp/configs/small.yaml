# The CPU default: the paper's architecture at a small canonical size, trained on the embedded
# synthetic pinhole set with ERA, evaluated zero-shot on synthetic ERP and fisheye views.
name: small
model:
  canonical: erp
  height: 64
  width: 128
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
