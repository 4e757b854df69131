//! Reliability (calibration) bins: does a score of 0.7 mean 70 % of such detections are right?

/// One score bin of a reliability diagram.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bin {
    /// Lower edge of the score range (inclusive).
    pub lo: f32,
    /// Upper edge (exclusive, except the last bin, which includes 1).
    pub hi: f32,
    /// Mean score of the detections in the bin (0 when empty).
    pub mean_score: f32,
    /// Fraction of them that are true positives (0 when empty).
    pub precision: f32,
    /// Number of detections in the bin.
    pub count: usize,
}

/// Sort `(score, is_tp)` pairs into `bins` equal-width bins over `[0, 1]`. Scores outside
/// `[0, 1]` go to the end bins; NaN scores are skipped. Always returns `bins` bins, empty ones
/// with `count == 0`.
///
/// # Panics
/// If `bins == 0`.
pub fn reliability(scored: &[(f32, bool)], bins: usize) -> Vec<Bin> {
    assert!(bins > 0, "reliability: bins must be > 0");
    let mut sum = vec![0.0f64; bins];
    let mut tp = vec![0usize; bins];
    let mut n = vec![0usize; bins];
    for &(s, ok) in scored {
        if s.is_nan() {
            continue;
        }
        let k = ((s.clamp(0.0, 1.0) * bins as f32) as usize).min(bins - 1);
        sum[k] += s as f64;
        n[k] += 1;
        tp[k] += ok as usize;
    }
    (0..bins)
        .map(|k| Bin {
            lo: k as f32 / bins as f32,
            hi: (k + 1) as f32 / bins as f32,
            mean_score: if n[k] == 0 {
                0.0
            } else {
                (sum[k] / n[k] as f64) as f32
            },
            precision: if n[k] == 0 {
                0.0
            } else {
                tp[k] as f32 / n[k] as f32
            },
            count: n[k],
        })
        .collect()
}

/// Expected calibration error: Σ (count / N) · |precision − mean score| over the bins
/// (0 when every bin is empty).
pub fn expected_calibration_error(bins: &[Bin]) -> f32 {
    let total: usize = bins.iter().map(|b| b.count).sum();
    if total == 0 {
        return 0.0;
    }
    bins.iter()
        .map(|b| b.count as f32 / total as f32 * (b.precision - b.mean_score).abs())
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bins_count_and_average() {
        let s = [
            (0.05, false),
            (0.15, false),
            (0.95, true),
            (0.85, true),
            (0.85, false),
            (1.0, true),
            (1.7, true),
            (-0.2, false),
            (f32::NAN, true),
        ];
        let b = reliability(&s, 2);
        assert_eq!(b.len(), 2);
        assert_eq!(b[0].count, 3);
        assert_eq!(b[0].precision, 0.0);
        assert_eq!(b[1].count, 5);
        assert!((b[1].precision - 0.8).abs() < 1e-6);
        assert!((b[1].mean_score - (0.95 + 0.85 + 0.85 + 1.0 + 1.7) / 5.0).abs() < 1e-6);
        assert_eq!((b[0].lo, b[0].hi, b[1].hi), (0.0, 0.5, 1.0));
        let e = reliability(&[], 4);
        assert!(e.iter().all(|b| b.count == 0));
        assert_eq!(expected_calibration_error(&e), 0.0);
    }

    #[test]
    fn perfectly_calibrated_has_small_ece() {
        // In bin k (of 10), make the fraction of TPs equal the bin centre.
        let mut s = Vec::new();
        for k in 0..10 {
            let c = (k as f32 + 0.5) / 10.0;
            for i in 0..20 {
                s.push((c, (i as f32) < c * 20.0));
            }
        }
        let ece = expected_calibration_error(&reliability(&s, 10));
        assert!(ece < 0.03, "{ece}");
        // Inverting the labels makes it badly calibrated.
        let inv: Vec<_> = s.iter().map(|&(c, t)| (c, !t)).collect();
        assert!(expected_calibration_error(&reliability(&inv, 10)) > 0.3);
    }
}
