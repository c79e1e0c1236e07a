# The embedded synthetic data: pinhole training set, ERP and fisheye zero-shot test sets.
data:
  train: synthetic:indoor-pinhole-train
  test: [synthetic:erp-test, synthetic:fisheye-test]
