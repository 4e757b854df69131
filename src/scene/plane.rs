//! Support-plane estimation from a depth map: least squares on given pixels (for example a
//! dataset's table mask) and RANSAC on the whole map, both deterministic; with the 3×3
//! symmetric eigen solver they use ([`jacobi3`]) and the small generator that samples the
//! hypotheses ([`SplitMix`]). It sits in the scene layer, below the priors: the
//! support planes ([`super::support`]) and the facade's once-per-frame estimate
//! ([`estimate_support_plane`]) use it, and `prior` may read the scene, never the reverse.
//!
//! The returned [`Plane`]'s normal points *up*, toward the camera side: the camera centre has
//! positive height, so object points above the table have positive [`Plane::height`].

use crate::geometry::{Camera, Plane};
use crate::raster::Depth;

/// Why no plane was found.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PlaneError {
    /// Not enough valid depth points to fit.
    #[error("plane fit needs at least {needed} valid depth points, found {found}")]
    TooFewPoints {
        /// Points available.
        found: usize,
        /// Minimum.
        needed: usize,
    },
    /// RANSAC found no plane meeting the constraints.
    #[error("no support plane with at least {min_inliers} inliers after {iterations} RANSAC iterations (best had {best})")]
    NoPlane {
        /// Iterations run.
        iterations: usize,
        /// Required inliers.
        min_inliers: usize,
        /// Inliers of the best hypothesis.
        best: usize,
    },
}

/// A fitted plane with its support.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlaneFit {
    /// The plane, normal pointing up.
    pub plane: Plane,
    /// Points within the inlier distance.
    pub inliers: usize,
    /// Points considered.
    pub points: usize,
    /// RMS distance of the inliers, metres.
    pub rms_m: f32,
}

/// RANSAC settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RansacParams {
    /// Hypotheses tried.
    pub iterations: usize,
    /// Inlier distance, metres (Kinect noise at 1 m is about 3 mm; 1 cm allows for it).
    pub inlier_dist_m: f32,
    /// Use every `step`-th pixel in x and y.
    pub step: usize,
    /// Hypotheses are scored on at most this many points (evenly spread); the final refit
    /// uses all.
    pub score_points: usize,
    /// A support plane is roughly horizontal: its up normal must have `n · (0, −1, 0)` at least
    /// this (0.2 ≈ 78° from the camera's up). Rejects walls facing the camera.
    pub min_up_dot: f32,
    /// Fraction of the considered points that must be inliers.
    pub min_inlier_fraction: f32,
    /// Seed of the hypothesis sampler.
    pub seed: u64,
}

impl Default for RansacParams {
    fn default() -> Self {
        RansacParams {
            iterations: 200,
            inlier_dist_m: 0.01,
            step: 4,
            score_points: 3000,
            min_up_dot: 0.2,
            min_inlier_fraction: 0.1,
            seed: 0x5eed,
        }
    }
}

/// Symmetric 3×3 eigen-decomposition by cyclic Jacobi rotations; returns (values, vectors as
/// columns). Written by hand: a 3×3 solve does not justify a linear-algebra dependency.
pub(crate) fn jacobi3(mut a: [[f64; 3]; 3]) -> ([f64; 3], [[f64; 3]; 3]) {
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _ in 0..50 {
        let off = a[0][1].abs() + a[0][2].abs() + a[1][2].abs();
        if off < 1e-15 {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q].abs() < 1e-300 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            // A' = Jᵀ A J with J the rotation in the (p, q) plane.
            for row in a.iter_mut() {
                let akp = row[p];
                let akq = row[q];
                row[p] = c * akp - s * akq;
                row[q] = s * akp + c * akq;
            }
            let (rp, rq) = (a[p], a[q]);
            for k in 0..3 {
                a[p][k] = c * rp[k] - s * rq[k];
                a[q][k] = s * rp[k] + c * rq[k];
            }
            for row in v.iter_mut() {
                let vp = row[p];
                let vq = row[q];
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    ([a[0][0], a[1][1], a[2][2]], v)
}

/// Orient a plane so the camera centre is above it (`d > 0`), or, for a plane through the
/// camera, so the normal points to camera −y.
fn orient_up(c: [f32; 4]) -> Option<Plane> {
    Plane::new(c).map(Plane::facing_camera)
}

/// Total-least-squares plane through `points` (camera coordinates, metres), normal pointing up.
/// `None` for fewer than 3 points or a degenerate (collinear) set.
pub fn fit_points(points: &[[f32; 3]]) -> Option<Plane> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let mut m = [0.0f64; 3];
    for p in points {
        for k in 0..3 {
            m[k] += p[k] as f64 / n;
        }
    }
    let mut c = [[0.0f64; 3]; 3];
    for p in points {
        let d = [p[0] as f64 - m[0], p[1] as f64 - m[1], p[2] as f64 - m[2]];
        for i in 0..3 {
            for j in 0..3 {
                c[i][j] += d[i] * d[j];
            }
        }
    }
    let (vals, vecs) = jacobi3(c);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| vals[a].total_cmp(&vals[b]));
    // Degenerate if the two largest spreads are not both clearly above the smallest.
    if vals[order[1]] <= 1e-12 * vals[order[2]].max(1e-300) {
        return None;
    }
    let k = order[0];
    let nrm = [vecs[0][k], vecs[1][k], vecs[2][k]];
    let d = -(nrm[0] * m[0] + nrm[1] * m[1] + nrm[2] * m[2]);
    orient_up([nrm[0] as f32, nrm[1] as f32, nrm[2] as f32, d as f32])
}

fn rms(plane: &Plane, pts: &[[f32; 3]]) -> f32 {
    if pts.is_empty() {
        return 0.0;
    }
    (pts.iter()
        .map(|p| (plane.height(*p) as f64).powi(2))
        .sum::<f64>()
        / pts.len() as f64)
        .sqrt() as f32
}

/// Least-squares plane through the valid depth at `pixels` (`(x, y)`, out-of-range ignored).
pub fn fit_pixels(
    depth: &Depth,
    camera: &Camera,
    pixels: impl IntoIterator<Item = (usize, usize)>,
) -> Result<PlaneFit, PlaneError> {
    let pts: Vec<[f32; 3]> = pixels
        .into_iter()
        .filter(|&(x, y)| x < depth.width && y < depth.height)
        .filter_map(|(x, y)| {
            let z = depth.at(x, y);
            (z > 0.0).then(|| camera.backproject(x as f32, y as f32, z))
        })
        .collect();
    let plane = fit_points(&pts).ok_or(PlaneError::TooFewPoints {
        found: pts.len(),
        needed: 3,
    })?;
    Ok(PlaneFit {
        plane,
        inliers: pts.len(),
        points: pts.len(),
        rms_m: rms(&plane, &pts),
    })
}

/// splitmix64: a tiny deterministic generator for hypothesis sampling.
pub(crate) struct SplitMix(pub u64);

impl SplitMix {
    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    pub(crate) fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }

    #[allow(dead_code)] // used by the trainer's jitter and by tests
    pub(crate) fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// The support plane estimated from `depth` by RANSAC with the default settings, `None`
/// without depth or if the fit fails (the height prior is then neutral). The detector facade
/// calls it once per frame when a model's height prior needs a plane and the caller gave none.
pub fn estimate_support_plane(depth: Option<&Depth>, camera: &Camera) -> Option<Plane> {
    depth
        .and_then(|d| fit_ransac(d, camera, &RansacParams::default()).ok())
        .map(|fit| fit.plane)
}

/// RANSAC support plane of the whole depth map: the largest roughly horizontal plane, refit by
/// least squares on its inliers. Deterministic for a given map and `params.seed`.
pub fn fit_ransac(
    depth: &Depth,
    camera: &Camera,
    params: &RansacParams,
) -> Result<PlaneFit, PlaneError> {
    let step = params.step.max(1);
    let mut pts = Vec::new();
    for y in (0..depth.height).step_by(step) {
        for x in (0..depth.width).step_by(step) {
            let z = depth.at(x, y);
            if z > 0.0 {
                pts.push(camera.backproject(x as f32, y as f32, z));
            }
        }
    }
    if pts.len() < 3 {
        return Err(PlaneError::TooFewPoints {
            found: pts.len(),
            needed: 3,
        });
    }
    let stride = pts.len().div_ceil(params.score_points.max(1)).max(1);
    // The scoring points as three coordinate arrays: the inlier count of a hypothesis, the
    // loop run `iterations` times, then vectorises (same arithmetic as `Plane::height`).
    let (mut sx, mut sy, mut sz) = (Vec::new(), Vec::new(), Vec::new());
    for p in pts.iter().step_by(stride) {
        sx.push(p[0]);
        sy.push(p[1]);
        sz.push(p[2]);
    }
    let mut rng = SplitMix(params.seed);
    let mut best: Option<(usize, Plane)> = None;
    for _ in 0..params.iterations {
        let a = pts[rng.below(pts.len())];
        let b = pts[rng.below(pts.len())];
        let c = pts[rng.below(pts.len())];
        let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let n = [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ];
        let d = -(n[0] * a[0] + n[1] * a[1] + n[2] * a[2]);
        let Some(pl) = orient_up([n[0], n[1], n[2], d]) else {
            continue;
        };
        if -pl.coeffs[1] < params.min_up_dot {
            continue;
        }
        let [pa, pb, pc, pd] = pl.coeffs;
        let count: usize = sx
            .iter()
            .zip(&sy)
            .zip(&sz)
            .map(|((&x, &y), &z)| {
                ((pa * x + pb * y + pc * z + pd).abs() <= params.inlier_dist_m) as usize
            })
            .sum();
        if best.is_none_or(|(bc, _)| count > bc) {
            best = Some((count, pl));
        }
    }
    let best_count = best.map(|b| b.0).unwrap_or(0);
    let min_inliers = (params.min_inlier_fraction * sx.len() as f32).ceil() as usize;
    let Some((_, pl)) = best.filter(|b| b.0 >= min_inliers.max(3)) else {
        return Err(PlaneError::NoPlane {
            iterations: params.iterations,
            min_inliers,
            best: best_count,
        });
    };
    let inl: Vec<[f32; 3]> = pts
        .iter()
        .filter(|p| pl.height(**p).abs() <= params.inlier_dist_m)
        .copied()
        .collect();
    let refit = fit_points(&inl).unwrap_or(pl);
    let plane = if -refit.coeffs[1] >= params.min_up_dot {
        refit
    } else {
        pl
    };
    let inliers: Vec<[f32; 3]> = pts
        .iter()
        .filter(|p| plane.height(**p).abs() <= params.inlier_dist_m)
        .copied()
        .collect();
    Ok(PlaneFit {
        plane,
        inliers: inliers.len(),
        points: pts.len(),
        rms_m: rms(&plane, &inliers),
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A synthetic frame: a table plane seen by a camera `h` metres above it, pitched down,
    /// with a box standing on it covering part of the view.
    pub(crate) fn table_scene(pitch_deg: f32, h: f32, with_box: bool) -> (Depth, Camera, Plane) {
        let cam = Camera::kinect_default(160, 120);
        let plane = Plane::from_camera_height(h, pitch_deg).unwrap();
        let [a, b, c, d] = plane.coeffs;
        let mut data = vec![0.0f32; 160 * 120];
        for y in 0..120 {
            for x in 0..160 {
                // Ray r = ((x-cx)/fx, (y-cy)/fy, 1); plane: n·(z r) + d = 0.
                let r = [
                    (x as f32 - cam.cx) / cam.fx,
                    (y as f32 - cam.cy) / cam.fy,
                    1.0,
                ];
                let den = a * r[0] + b * r[1] + c * r[2];
                if den < -1e-6 {
                    let mut z = -d / den;
                    if with_box && (60..100).contains(&x) && (30..70).contains(&y) {
                        z *= 0.8; // something nearer than the table
                    }
                    if z < 5.0 {
                        data[y * 160 + x] = z;
                    }
                }
            }
        }
        (Depth::from_metres(160, 120, data), cam, plane)
    }

    #[test]
    fn jacobi_gives_eigenpairs() {
        let a = [[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 1.0]];
        let (vals, v) = jacobi3(a);
        for k in 0..3 {
            for i in 0..3 {
                let av: f64 = (0..3).map(|j| a[i][j] * v[j][k]).sum();
                assert!((av - vals[k] * v[i][k]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn ransac_recovers_the_table_despite_an_object() {
        for pitch in [20.0f32, 45.0, 60.0] {
            let (depth, cam, truth) = table_scene(pitch, 0.8, true);
            let fit = fit_ransac(&depth, &cam, &RansacParams::default()).unwrap();
            let dot: f32 = (0..3).map(|k| fit.plane.coeffs[k] * truth.coeffs[k]).sum();
            assert!(dot > 0.999, "pitch {pitch}: normal {:?}", fit.plane.coeffs);
            assert!((fit.plane.coeffs[3] - 0.8).abs() < 0.01, "{:?}", fit.plane);
            assert!(fit.rms_m < 1e-3);
            // Deterministic.
            assert_eq!(
                fit,
                fit_ransac(&depth, &cam, &RansacParams::default()).unwrap()
            );
        }
    }

    #[test]
    fn fit_pixels_matches_truth_and_reports_missing() {
        let (depth, cam, truth) = table_scene(40.0, 1.1, false);
        let px = (0..160).flat_map(|x| (0..120).map(move |y| (x, y)));
        let fit = fit_pixels(&depth, &cam, px).unwrap();
        for k in 0..4 {
            assert!((fit.plane.coeffs[k] - truth.coeffs[k]).abs() < 1e-3);
        }
        let empty = Depth::missing(10, 10);
        assert!(matches!(
            fit_pixels(&empty, &cam, [(1, 1), (2, 2)]),
            Err(PlaneError::TooFewPoints { found: 0, .. })
        ));
        assert!(fit_ransac(&empty, &cam, &RansacParams::default()).is_err());
    }

    #[test]
    fn a_wall_facing_the_camera_is_not_a_support_plane() {
        let cam = Camera::kinect_default(80, 60);
        let depth = Depth::from_metres(80, 60, vec![1.5; 80 * 60]);
        assert!(matches!(
            fit_ransac(&depth, &cam, &RansacParams::default()),
            Err(PlaneError::NoPlane { .. })
        ));
    }
}
