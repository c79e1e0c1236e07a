# Matterport360 (test only): all pairs within 2 m, pole bands masked, clamp [0.2, 10] m.
data:
  test: [matterport360:/path/to/matterport360]
eval:
  clamp: [0.2, 10.0]
train:
  normalise_baseline: true
