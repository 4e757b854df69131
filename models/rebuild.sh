#!/usr/bin/env bash
# Rebuild every shipped model in models/ from mosd-learn, deterministically (same data, same
# files). Three steps:
#   1. 5-fold frame-level cross-validation of the window models (chamfer models for every
#      class, a boosted cascade for classes with >= 40 boxes, on the pool with the depth-shape
#      features, `pool-v2`) in the search where they answer
#      for a shipped class: the full window search, the fallback for a frame where depth
#      finds no support surface (`segment-first`, docs/accuracy.md). Each model's score
#      calibrations, with and without depth, are fitted on its cross-validated detections
#      -> models/score_calibration.json;
#   2. the same for the shape family, which scores the object segments (one shared
#      classifier; support planes by RANSAC as a request without a plane gets them), with
#      the PR and reliability figures of docs/accuracy.md -> models/shape_calibration.json;
#   3. build-models on all 45 frames with those settings, embedding the calibrations (the
#      boosted cascade into models/optional/, which the server loads only when asked).
# The shape family also learns from procedural table tops (issue 27): 40 dense frames that
# `synth --tabletop dense` renders deterministically (seed 0) from the category ranges of
# src/synth/tabletop/dense.rs, whose samples join the real ones in steps 2 and 3, all of
# them, weighted to count as 2000 real samples together (`--shape-train-extra-weigh-as`,
# since session 28: before, 1000 of them were drawn at an even stride, and any change that
# moved a few samples drew another subset; docs/accuracy.md, session 28).
# Since session 18 with the category solids (handles, feet, lids, product boxes, lying cans
# and mugs; not upside down, which measured worse leaving a subset out) and one of the
# Kinect-, stereo- and time-of-flight-like sensor models per frame (docs/accuracy.md,
# session 18). The grouping's frames (seed 1) are rendered as before.
# Before them, the scene stage's learned grouping of patches (issue 26) is fitted on 40 more
# dense frames (seed 1, so not the frames the dense proposal figures are measured on) and
# the real frames' masks -> models/grouping.json; steps 2 and 3 segment with it.
# The shape family's calibrations read the classifier's probability and the size prior
# multiplies after them (`--calibrate-before-prior`, issue 27 item 5: session 18 measured
# leave-a-subset-out 0.536 -> 0.549 and 5-fold 0.710 -> 0.733, docs/accuracy.md).
# Since session 21 the shared classifier is the mean of 5 bagged classifiers (`--shape-bags 5`,
# each on all samples but a different fifth): leaving a subset out moved 0.543-0.710 with the
# number of procedural samples (990-1010) for one classifier, and bagging narrowed that and
# raised the transfer protocols (docs/accuracy.md, session 21).
# Usage: models/rebuild.sh [DATASET]. Session 23, on 2 cores with nothing else running: 15 min
# 52 s, of which 2 min compiling the release binary; step 1 (the window models' 5-fold) alone
# 10 min 6 s, half of whose CPU time is the chamfer search (its calibration windows on every
# training frame, then the test frames), and the boosted cascade's training about 4 min;
# step 2 68 s, step 3 2 min 24 s. Every step prints its time.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-../shared/data/mosd-learn}
cargo build --release --quiet
BIN=${CARGO_TARGET_DIR:-target}/release/depthprior
# Each step prints its wall time to stderr, so that a slow rebuild says where the time went.
step() {
    local name=$1 t0=$SECONDS
    shift
    "$@"
    echo "rebuild: $name took $((SECONDS - t0)) s (total $SECONDS s)" >&2
}
PROC=${CARGO_TARGET_DIR:-target}/procedural-dense40
rm -rf "$PROC"
step "render procedural" "$BIN" synth --tabletop dense --count 40 --seed 0 --solids all,-upside-down --sensor mixed --out "$PROC"
GROUP_DATA=${CARGO_TARGET_DIR:-target}/procedural-dense40-seed1
rm -rf "$GROUP_DATA"
step "render grouping frames" "$BIN" synth --tabletop dense --count 40 --seed 1 --out "$GROUP_DATA"
step "train grouping" "$BIN" train-grouping --dataset "$GROUP_DATA" "$DATA" --out models/grouping.json
EXTRA=(--shape-train-extra "$PROC" --shape-train-extra-weigh-as 2000 --shape-bags 5 --grouping models/grouping.json)
# Step 1 keeps both cores busy on its own: run beside the shape family's steps, the script took
# 14 min 35 s with the binary built, against 13 min 52 s one after the other (session 23,
# models/README.md).
step "1: window models 5-fold" "$BIN" eval --dataset "$DATA" --folds 5 --boost --boost-layout pool-v2 --search windows --depthless \
    --fit-score-calibration models/score_calibration.json \
    --out "${CARGO_TARGET_DIR:-target}/cv_report.json"
step "2: shape family 5-fold" "$BIN" eval --dataset "$DATA" --folds 5 --shape-only --ransac-plane --compare "${EXTRA[@]}" \
    --calibrate-before-prior --fit-score-calibration models/shape_calibration.json \
    --out "${CARGO_TARGET_DIR:-target}/cv_shape_report.json" \
    --plot docs/pr_cv5.png --reliability-plot docs/reliability_cv5.png
step "3: build chamfer, shape" "$BIN" build-models --dataset "$DATA" --out models --families chamfer,shape "${EXTRA[@]}" \
    --score-calibration models/score_calibration.json models/shape_calibration.json
# The boosted cascade is not loaded by default (docs/speed.md: it was 156 of the 192 ms per
# frame for 0.002 mAP); it ships beside the others for `--models models models/optional`.
step "3: build boost" "$BIN" build-models --dataset "$DATA" --out models/optional --families boost --boost-layout pool-v2 \
    --score-calibration models/score_calibration.json
echo "rebuild: done in $SECONDS s" >&2
