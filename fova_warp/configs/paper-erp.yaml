# The paper's ERP model (384x1024, D=48, AdamW 1e-4, wd 1e-4). The release trains 100 epochs
# with the rate halved at epochs 20 and 40; here the milestones are fractions of train.steps.
name: paper-erp
model:
  canonical: erp
  height: 384
  width: 1024
  num_hypotheses: 48
train:
  steps: 100000
  batch_size: 4
  checkpoint_every: 1000
  amp: true
optim:
  lr: 1.0e-4
  weight_decay: 1.0e-4
  milestones: [0.2, 0.4]
  gamma: 0.5
eval:
  clamp: [0.2, 10.0]
