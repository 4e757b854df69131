#!/usr/bin/env bash
# Rebuild every shipped model in models/ from mosd-learn, deterministically (same data, same
# files). Two steps:
#   1. 5-fold frame-level cross-validation of the shipped settings (chamfer models for every
#      class, a boosted cascade for classes with >= 40 boxes); each model's score calibration
#      is fitted on its cross-validated detections -> models/score_calibration.json;
#   2. build-models on all 45 frames with those settings, embedding the calibrations.
# Took 23 min here (2 shared cores). Usage: models/rebuild.sh [DATASET]
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-../shared/data/mosd-learn}
cargo build --release --quiet
BIN=${CARGO_TARGET_DIR:-target}/release/depthprior
"$BIN" eval --dataset "$DATA" --folds 5 --boost --compare --depthless \
    --fit-score-calibration models/score_calibration.json \
    --out "${CARGO_TARGET_DIR:-target}/cv_report.json" \
    --plot docs/pr_cv5.png --reliability-plot docs/reliability_cv5.png
"$BIN" build-models --dataset "$DATA" --out models --score-calibration models/score_calibration.json
