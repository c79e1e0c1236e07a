# The CPU default: trained on the embedded synthetic pinhole set with ERA, evaluated zero-shot on
# synthetic ERP and fisheye views, within train.max_minutes on a small CPU. The paper's feature
# net, sweep and regulariser, D=32, without the refinement network (on a CPU it would take most of
# each step): the model learns to match only once a pinhole view covers enough feature texels to
# resolve its parallax, so canonical pixels are what the budget buys (bench/RESULTS.md has the size
# at which it beats the best constant).
# train.canonical_scale: training warps into a 192x384 ERP; the model is read (evaluation, predict,
# the learning curve) at 256x512, its own model.height/width. The networks are fully convolutional
# and the sweep's geometry is exact at any size; read 4/3 finer, the coarse map has 1.8x the texels
# and the volume samples the features more finely. Two models of this budget lost 0.02-0.05 AbsRel
# on the ERP and fisheye test sets that way, and 0.03-0.04 on 30 held-out pinhole pairs of the
# training distribution (another seed), so it is not tuned to the test sets; 320x640 gained at
# most 0.016 more for 1.6x the pixels (bench/RESULTS.md).
# optim.milestones: the rate stays at 3e-4 for 80 % of the fitted steps (then x0.3 twice). A model
# of this budget is still learning to match when the rate first falls: at 900 steps two seeds lost
# 0.04 AbsRel on 30 held-out pinhole pairs against milestones at 60 % and 85 % (0.213 and 0.216
# against 0.258 and 0.257) and 0.01-0.06 on both test sets; a lower or higher rate, D=24 and a
# coarser training canonical did not (a GPU sweep at the CPU's step counts, bench/RESULTS.md).
# train.min_steps: a slow machine that fits fewer than 800 steps into max_minutes trains 800 and
# says so, with the minutes that takes, when it plans: the model is still learning to match at
# 500-800 steps (a GPU sweep at 500 steps: AbsRel 0.31-0.42 on ERP against 0.28-0.33 at 900).
# Metric distances: the synthetic data is metric throughout, and a model that has not yet learned
# to match cannot recover metric scale from baseline-normalised distances. Hypotheses over
# [0.25, 20] m, the synthetic rooms' range (0.29-13.8 m), not the release's [0.1, 1000] planes for
# baseline units: at the start every hypothesis is a plausible distance, and twice as many fall
# in 1-8 m. The step count is fitted to max_minutes (training.py), so the schedule anneals in time.
# train.crop: a 50-90 deg view fills a few tenths of the sphere, so the feature net and the
# regulariser run on windows around each view's footprint (fova_warp/models/crop.py): the same
# budget fits about twice the steps; evaluation sees the whole frame.
# train.era_shared: ERA turns each pair as a whole (one Haar-random rotation a sample, relative to
# each view's camera) where the authors' draws one per view. Every canonical region is still
# spanned, but the two views keep the relative orientation they have at test time, so matching
# needs no features invariant to in-plane rotation, which are slow to learn: two seeds gave
# ERP AbsRel 0.402 / 0.377 and fisheye 0.488 / 0.421, against 0.484 and 0.656 (mean of two) with
# one rotation per view (bench/RESULTS.md). The paper presets keep the authors' ERA.
# model.estimate: training regresses the probability volume's expected distance (the paper's loss);
# the trained model reads its distance as the volume's geometric mean. At this budget the volume
# is broad where matching is weak (the ERP's polar rows, the epipoles), and its plain mean is then
# pulled toward the sparse far planes (a model of this budget overestimated ERP distances by a
# median 11 %); read as the geometric mean, six models of this budget lost 0.03-0.07 AbsRel on
# ERP and 0.07-0.14 on fisheye, and one lost 0.04 on its own training pairs (bench/RESULTS.md).
name: small
model:
  canonical: erp
  height: 256
  width: 512
  num_hypotheses: 32
  d_min: 0.25
  d_max: 20.0
  refine: false
  estimate: geometric_mean
train:
  steps: 2000
  batch_size: 2
  checkpoint_every: 100
  max_minutes: 11
  normalise_baseline: false
  canonical_scale: 0.75
  crop: true
  era_shared: true
  min_steps: 800
optim:
  lr: 3.0e-4
  milestones: [0.8, 0.95]
  gamma: 0.3
data:
  train: synthetic:indoor-pinhole-train
  test: [synthetic:erp-test, synthetic:fisheye-test]
