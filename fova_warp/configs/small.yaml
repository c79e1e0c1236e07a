# The CPU default: trained on the embedded synthetic pinhole set with ERA, evaluated zero-shot on
# synthetic ERP and fisheye views, in about 10 minutes on two cores. The paper's feature net,
# sweep and regulariser on a 128x256 canonical ERP, D=32, without the refinement network: on a
# CPU it is ~80 % of a step, and more canonical pixels per pinhole view pay more (a 64x128 ERP
# with refinement learned only a distance prior; bench/RESULTS.md, "CPU training experiments").
# Metric distances: the synthetic data is metric throughout, and a model that has not yet learned
# to match cannot recover metric scale from baseline-normalised distances.
name: small
model:
  canonical: erp
  height: 128
  width: 256
  num_hypotheses: 32
  refine: false
train:
  steps: 800
  batch_size: 2
  checkpoint_every: 100
  max_minutes: 10
  normalise_baseline: false
optim:
  lr: 3.0e-4
  milestones: [0.6, 0.85]
  gamma: 0.3
data:
  train: synthetic:indoor-pinhole-train
  test: [synthetic:erp-test, synthetic:fisheye-test]
