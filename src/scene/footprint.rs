//! What a segment's points say of it seen from above, on its support plane: how round its
//! footprint is, what sticks out of it (a handle, a pot's lugs), how its radius changes with
//! height (a bowl's flaring wall against a can's straight one), whether the walls the camera
//! sees face the object's axis (the inside of an open mug, bowl or pot) and how deep the
//! inside goes. The values of layout `shape-v3` that tell the round classes apart (issue 27,
//! item 4), and (layout `shape-v4`) how much of the smallest rectangle round the footprint
//! its convex hull fills. No I/O.
//!
//! Every value is a ratio of lengths measured in metres on the support plane, or a fraction
//! of points, so it describes the kind of object rather than its size, its distance or the
//! lens (only how densely the descriptor's grid samples the object changes with those): the
//! footprint's radius `r` is fitted in metres and the other lengths are taken over it. A wall's thickness at the rim (3–6 mm on a mug) is not among them: at 1 m a Kinect
//! pixel spans about 2 mm and the descriptor's grid every second pixel, so a wall is one
//! grid cell wide, below what the normals resolve.

use super::shape::{dot, percentile};

/// One point of a segment on the descriptor's grid: its in-plane coordinates (metres, on two
/// axes of the support plane), its height above the support (metres) and its unit normal when
/// it has one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanePoint {
    /// Coordinates on the support plane, metres.
    pub uv: [f32; 2],
    /// Height above the support, metres.
    pub h: f32,
    /// The normal's horizontal part (on the same two axes) and its up component, when the
    /// point has a normal.
    pub normal: Option<([f32; 2], f32)>,
}

/// The values of [`footprint`], in the order of the descriptor's layouts `shape-v3` and
/// `shape-v4`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Footprint {
    /// RMS distance of the wall points from the fitted circle, over its radius, in [0, 1]
    /// (1 when no circle fits): near 0 for a round object, larger for a cuboid's corner.
    pub round_residual: f32,
    /// Height over the fitted circle's diameter (0 when no circle fits).
    pub height_over_diameter: f32,
    /// The share of wall points farther than 1.25 r from the axis: a handle or a lug.
    pub protrusion_fraction: f32,
    /// How far the farthest wall points (the 98th percentile) reach beyond the circle, over
    /// its radius, in [0, 2].
    pub protrusion_extent: f32,
    /// Radius of the outward-facing wall in the top third of the height minus that in the
    /// bottom third, over r: above 0 for a bowl's flaring wall, near 0 for a cylinder.
    pub profile_flare: f32,
    /// Radius in the middle third minus the mean of the top and bottom thirds, over r: the
    /// profile's bend (a pot's belly, a bowl's curve).
    pub profile_bulge: f32,
    /// The share of the wall's normals whose horizontal part points to the axis: the far
    /// inside wall of an open object, which a closed one never shows.
    pub inward_fraction: f32,
    /// How far below the top the points inside 0.6 r lie (their 10th percentile), over the
    /// top's height: the cavity of an open object, 0 for a closed top.
    pub cavity_depth: f32,
    /// The convex hull of every point's footprint (walls and top) over the smallest
    /// rectangle holding it (layout `shape-v4`): about 1 for a cuboid whose top is seen,
    /// π/4 for a round object (a disc, or the half disc of a wall seen from the side), 0
    /// when the points span no area. Unlike the circle's residual it reads the top, so a
    /// low round tin seen from above, with little wall, still tells from a box.
    pub hull_over_rect: f32,
}

/// Number of values of a [`Footprint`].
pub const N_FOOTPRINT: usize = 9;

impl Footprint {
    /// The values in layout order.
    pub fn values(&self) -> [f32; N_FOOTPRINT] {
        [
            self.round_residual,
            self.height_over_diameter,
            self.protrusion_fraction,
            self.protrusion_extent,
            self.profile_flare,
            self.profile_bulge,
            self.inward_fraction,
            self.cavity_depth,
            self.hull_over_rect,
        ]
    }
}

/// A circle on the plane: centre and radius, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Circle {
    /// Centre on the plane, metres.
    pub centre: [f64; 2],
    /// Radius, metres.
    pub radius: f64,
}

/// The least-squares circle through `pts` (Kåsa's algebraic fit: `x² + y² + D x + E y + F`
/// minimised over D, E, F, a 3 × 3 linear system, solved in coordinates centred on the
/// points' mean). `None` for fewer than 3 points, or points on a line (the system is
/// singular), or a radius that is not finite.
pub fn fit_circle(pts: &[[f32; 2]]) -> Option<Circle> {
    if pts.len() < 3 {
        return None;
    }
    let n = pts.len() as f64;
    let (mx, my) = pts.iter().fold((0.0, 0.0), |(a, b), p| {
        (a + p[0] as f64 / n, b + p[1] as f64 / n)
    });
    let (mut sxx, mut sxy, mut syy, mut sx, mut sy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut sxz, mut syz, mut sz) = (0.0, 0.0, 0.0);
    for p in pts {
        let (x, y) = (p[0] as f64 - mx, p[1] as f64 - my);
        let z = x * x + y * y;
        sxx += x * x;
        sxy += x * y;
        syy += y * y;
        sx += x;
        sy += y;
        sxz += x * z;
        syz += y * z;
        sz += z;
    }
    let a = [[sxx, sxy, sx], [sxy, syy, sy], [sx, sy, n]];
    let [d, e, f] = solve3(a, [-sxz, -syz, -sz])?;
    let r2 = 0.25 * (d * d + e * e) - f;
    if !(r2.is_finite() && r2 > 0.0) {
        return None;
    }
    Some(Circle {
        centre: [mx - 0.5 * d, my - 0.5 * e],
        radius: r2.sqrt(),
    })
}

/// `a x = b` by Cramer's rule; `None` when `a` is (nearly) singular for its scale.
fn solve3(a: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(a);
    let scale = a.iter().flatten().map(|v| v.abs()).fold(0.0, f64::max);
    if !(d.is_finite() && d.abs() > 1e-12 * scale.powi(3)) {
        return None;
    }
    let mut x = [0.0; 3];
    for (k, xk) in x.iter_mut().enumerate() {
        let mut m = a;
        for r in 0..3 {
            m[r][k] = b[r];
        }
        *xk = det(m) / d;
    }
    Some(x)
}

/// The footprint values of a segment's points (see [`Footprint`]); `top` is the height of its
/// top above the support (metres, its 98th percentile). The circle is fitted to the wall
/// points (those whose normal does not face up), then once more to those within 0.25 r of the
/// first fit, so that a handle does not pull it. A circle larger than `max_radius` (the
/// segment's larger extent: a flat face's points fit a huge one), or none at all, counts as
/// no circle: its values are 1 for the residual, 0 for the rest, and the axis for the inward
/// and cavity values is then the points' centroid with half the extent as radius.
pub fn footprint(points: &[PlanePoint], top: f32, max_radius: f32) -> Footprint {
    let is_wall = |p: &&PlanePoint| p.normal.is_some_and(|(_, up)| up <= 0.9);
    let wall: Vec<&PlanePoint> = points.iter().filter(is_wall).collect();
    let wall_uv: Vec<[f32; 2]> = wall.iter().map(|p| p.uv).collect();
    let radial = |c: &Circle, uv: [f32; 2]| {
        ((uv[0] as f64 - c.centre[0]).hypot(uv[1] as f64 - c.centre[1])) as f32
    };
    let circle = fit_circle(&wall_uv).and_then(|c| {
        let near: Vec<[f32; 2]> = wall_uv
            .iter()
            .copied()
            .filter(|&uv| (radial(&c, uv) as f64 - c.radius).abs() < 0.25 * c.radius)
            .collect();
        fit_circle(&near)
    });
    let circle = circle.filter(|c| c.radius <= max_radius.max(1e-3) as f64 && c.radius > 1e-3);
    let all_uv: Vec<[f64; 2]> = points
        .iter()
        .map(|p| [p.uv[0] as f64, p.uv[1] as f64])
        .collect();
    let hull_over_rect = super::box3d::hull_over_rect(&all_uv).unwrap_or(0.0) as f32;
    let n = points.len().max(1) as f32;
    let (centre, r) = match circle {
        Some(c) => ([c.centre[0] as f32, c.centre[1] as f32], c.radius as f32),
        None => {
            let (u, v) = points
                .iter()
                .fold((0.0, 0.0), |(a, b), p| (a + p.uv[0] / n, b + p.uv[1] / n));
            ([u, v], 0.5 * max_radius.max(1e-3))
        }
    };
    let rho = |uv: [f32; 2]| (uv[0] - centre[0]).hypot(uv[1] - centre[1]);
    let frac = |a: usize, b: usize| if b > 0 { a as f32 / b as f32 } else { 0.0 };

    // Inward: the horizontal part of the normal points from the point to the axis.
    let inward = wall
        .iter()
        .filter(|p| {
            let (nh, _) = p.normal.unwrap_or_default();
            let to_axis = [centre[0] - p.uv[0], centre[1] - p.uv[1]];
            nh[0] * to_axis[0] + nh[1] * to_axis[1] > 0.0
        })
        .count();
    let inward_fraction = frac(inward, wall.len());
    let top = top.max(1e-3);
    let mut inside: Vec<f32> = points
        .iter()
        .filter(|p| rho(p.uv) < 0.6 * r)
        .map(|p| p.h)
        .collect();
    let cavity_depth = percentile(&mut inside, 0.1)
        .map(|h| ((top - h) / top).clamp(0.0, 1.0))
        .unwrap_or(0.0);
    let Some(c) = circle else {
        return Footprint {
            round_residual: 1.0,
            height_over_diameter: 0.0,
            protrusion_fraction: 0.0,
            protrusion_extent: 0.0,
            profile_flare: 0.0,
            profile_bulge: 0.0,
            inward_fraction,
            cavity_depth,
            hull_over_rect,
        };
    };
    let r64 = c.radius;
    let near: Vec<f32> = wall_uv
        .iter()
        .map(|&uv| radial(&c, uv))
        .filter(|&d| (d as f64 - r64).abs() < 0.25 * r64)
        .collect();
    let rms = (near.iter().map(|&d| (d as f64 - r64).powi(2)).sum::<f64>()
        / near.len().max(1) as f64)
        .sqrt();
    let mut all: Vec<f32> = wall_uv.iter().map(|&uv| radial(&c, uv)).collect();
    let out = all.iter().filter(|&&d| d > 1.25 * r).count();
    let far = percentile(&mut all, 0.98).unwrap_or(r);
    // The profile: the outward-facing wall's radius by thirds of the height.
    let mut thirds: [Vec<f32>; 3] = [Vec::new(), Vec::new(), Vec::new()];
    for p in &wall {
        let (nh, _) = p.normal.unwrap_or_default();
        let from_axis = [p.uv[0] - centre[0], p.uv[1] - centre[1]];
        if nh[0] * from_axis[0] + nh[1] * from_axis[1] <= 0.0 {
            continue;
        }
        let t = ((p.h / top) * 3.0).floor().clamp(0.0, 2.0) as usize;
        thirds[t].push(rho(p.uv));
    }
    let [lo, mid, hi] = thirds.map(|mut v| percentile(&mut v, 0.5));
    let profile_flare = match (lo, hi) {
        (Some(a), Some(b)) => ((b - a) / r).clamp(-2.0, 2.0),
        _ => 0.0,
    };
    let profile_bulge = match (lo, mid, hi) {
        (Some(a), Some(m), Some(b)) => ((m - 0.5 * (a + b)) / r).clamp(-2.0, 2.0),
        _ => 0.0,
    };
    Footprint {
        round_residual: ((rms / r64) as f32).clamp(0.0, 1.0),
        height_over_diameter: top / (2.0 * r),
        protrusion_fraction: frac(out, wall.len()),
        protrusion_extent: ((far - r) / r).clamp(0.0, 2.0),
        profile_flare,
        profile_bulge,
        inward_fraction,
        cavity_depth,
        hull_over_rect,
    }
}

/// A point on the plane and its height: the in-plane part of `p` on axes `e1`, `e2` and its
/// height over the plane through the origin with normal `up`, plus the same split of the normal.
pub fn plane_point(
    p: [f32; 3],
    h: f32,
    n: Option<[f32; 3]>,
    e1: [f32; 3],
    e2: [f32; 3],
    up: [f32; 3],
) -> PlanePoint {
    PlanePoint {
        uv: [dot(p, e1), dot(p, e2)],
        h,
        normal: n.map(|n| ([dot(n, e1), dot(n, e2)], dot(n, up))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f32::consts::PI;

    /// Points of a vertical surface of revolution with radius `radius(h)` over heights
    /// `0..height`, seen over azimuths `a0..a1`, normals facing `outward` or in; a top disc
    /// at `height` when `closed`. Sampled on a regular grid of `na × nh` (and rings for the
    /// disc).
    #[allow(clippy::too_many_arguments)]
    fn revolution(
        radius: impl Fn(f32) -> f32,
        height: f32,
        a0: f32,
        a1: f32,
        outward: bool,
        closed: bool,
        na: usize,
        nh: usize,
    ) -> Vec<PlanePoint> {
        let mut out = Vec::new();
        for j in 0..nh {
            let h = height * (j as f32 + 0.5) / nh as f32;
            let r = radius(h);
            // The wall's slope tilts the normal up where the radius grows with height.
            let dr = (radius((h + 1e-3).min(height)) - radius((h - 1e-3).max(0.0))) / 2e-3;
            let (nh_len, nup) = (1.0 / (1.0 + dr * dr).sqrt(), -dr / (1.0 + dr * dr).sqrt());
            for i in 0..na {
                let a = a0 + (a1 - a0) * (i as f32 + 0.5) / na as f32;
                let (c, s) = (a.cos(), a.sin());
                let sign = if outward { 1.0 } else { -1.0 };
                out.push(PlanePoint {
                    uv: [r * c, r * s],
                    h,
                    normal: Some(([sign * nh_len * c, sign * nh_len * s], sign * nup)),
                });
            }
        }
        if closed {
            let r = radius(height);
            for k in 0..6 {
                let rr = r * k as f32 / 6.0;
                for i in 0..12 {
                    let a = 2.0 * PI * i as f32 / 12.0;
                    out.push(PlanePoint {
                        uv: [rr * a.cos(), rr * a.sin()],
                        h: height,
                        normal: Some(([0.0, 0.0], 1.0)),
                    });
                }
            }
        }
        out
    }

    #[test]
    fn a_closed_can_seen_from_its_side_is_round_straight_and_shows_no_inside() {
        // A can 8 cm across and 12 cm high, its near half and its lid.
        let pts = revolution(|_| 0.04, 0.12, 0.0, PI, true, true, 24, 12);
        let f = footprint(&pts, 0.12, 0.08);
        assert!(f.round_residual < 0.01, "{f:?}");
        assert!((f.height_over_diameter - 1.5).abs() < 0.05, "{f:?}");
        assert_eq!(f.protrusion_fraction, 0.0, "{f:?}");
        assert!(f.protrusion_extent < 0.02, "{f:?}");
        assert!(
            f.profile_flare.abs() < 0.02 && f.profile_bulge.abs() < 0.02,
            "{f:?}"
        );
        assert_eq!(f.inward_fraction, 0.0, "{f:?}");
        assert!(f.cavity_depth < 0.01, "{f:?}");
        // π/4 = 0.785 for a circle; the lid's 12-gon and the wall's 24 azimuths make it a
        // polygon, whose share of its smallest rectangle is 0.75–0.83 by how it turns.
        assert!((0.72..0.84).contains(&f.hull_over_rect), "{f:?}");
    }

    #[test]
    fn an_open_mug_shows_its_far_inside_wall_its_cavity_and_its_handle() {
        // The near outer wall, the far inner wall (seen over the rim), the bottom inside, and
        // a handle: points 1.3–1.6 r from the axis on one side.
        let mut pts = revolution(|_| 0.04, 0.1, 0.0, PI, true, false, 24, 10);
        pts.extend(revolution(
            |_| 0.036,
            0.1,
            PI,
            2.0 * PI,
            false,
            false,
            24,
            10,
        ));
        for k in 0..10 {
            pts.push(PlanePoint {
                uv: [0.0, 0.0 + 0.003 * k as f32],
                h: 0.005,
                normal: Some(([0.0, 0.0], 1.0)),
            });
        }
        for j in 0..8 {
            for k in 0..3 {
                pts.push(PlanePoint {
                    uv: [0.052 + 0.006 * k as f32, 0.0],
                    h: 0.02 + 0.008 * j as f32,
                    normal: Some(([1.0, 0.0], 0.0)),
                });
            }
        }
        let f = footprint(&pts, 0.1, 0.11);
        assert!(f.round_residual < 0.08, "{f:?}");
        assert!(f.inward_fraction > 0.4, "{f:?}");
        assert!(f.cavity_depth > 0.8, "{f:?}");
        assert!(f.protrusion_fraction > 0.04, "{f:?}");
        assert!(f.protrusion_extent > 0.3, "{f:?}");
    }

    #[test]
    fn a_bowl_flares_and_a_belly_bulges() {
        // A bowl: radius 4 cm at the foot to 8 cm at the rim over 6 cm, curving.
        let bowl = revolution(
            |h| 0.04 + 0.04 * (h / 0.06).sqrt(),
            0.06,
            0.0,
            PI,
            true,
            false,
            24,
            12,
        );
        let f = footprint(&bowl, 0.06, 0.17);
        assert!(f.profile_flare > 0.3, "{f:?}");
        assert!(f.profile_bulge > 0.02, "{f:?}");
        let belly = revolution(
            |h| 0.05 + 0.015 * (PI * h / 0.12).sin(),
            0.12,
            0.0,
            PI,
            true,
            false,
            24,
            12,
        );
        let f = footprint(&belly, 0.12, 0.14);
        assert!(f.profile_flare.abs() < 0.05, "{f:?}");
        assert!(f.profile_bulge > 0.1, "{f:?}");
    }

    /// A cuboid seen from above a corner (its top and two sides) fills the rectangle round
    /// its footprint, at any yaw; a low round tin seen from above (its lid and a thin band
    /// of wall) fills π/4 of it.
    #[test]
    fn the_footprints_hull_tells_a_box_from_a_low_round_tin() {
        for yaw in [0.0f32, 0.3, 0.7, 1.2] {
            let (c, s) = (yaw.cos(), yaw.sin());
            let turn = |x: f32, y: f32| [c * x - s * y, s * x + c * y];
            let (l, w, h) = (0.2f32, 0.12f32, 0.1f32);
            let mut pts = Vec::new();
            for i in 0..=20 {
                for j in 0..=12 {
                    let (x, y) = (l * (i as f32 / 20.0 - 0.5), w * (j as f32 / 12.0 - 0.5));
                    pts.push(PlanePoint {
                        uv: turn(x, y),
                        h,
                        normal: Some(([0.0, 0.0], 1.0)),
                    });
                }
                for k in 0..10 {
                    let x = l * (i as f32 / 20.0 - 0.5);
                    let n = turn(0.0, -1.0);
                    pts.push(PlanePoint {
                        uv: turn(x, -0.5 * w),
                        h: h * k as f32 / 10.0,
                        normal: Some((n, 0.0)),
                    });
                }
            }
            let f = footprint(&pts, h, l);
            assert!(f.hull_over_rect > 0.99, "yaw {yaw}: {f:?}");
        }
        let mut tin = revolution(|_| 0.08, 0.05, PI, 2.0 * PI, true, false, 48, 3);
        for k in 1..=12 {
            let rr = 0.08 * k as f32 / 12.0;
            for i in 0..96 {
                let a = 2.0 * PI * i as f32 / 96.0;
                tin.push(PlanePoint {
                    uv: [rr * a.cos(), rr * a.sin()],
                    h: 0.05,
                    normal: Some(([0.0, 0.0], 1.0)),
                });
            }
        }
        let f = footprint(&tin, 0.05, 0.16);
        assert!((f.hull_over_rect - PI / 4.0).abs() < 0.01, "{f:?}");
    }

    #[test]
    fn a_flat_face_fits_no_circle_and_gives_bounded_values() {
        let pts: Vec<PlanePoint> = (0..40)
            .map(|i| PlanePoint {
                uv: [0.005 * i as f32, 0.1],
                h: 0.01 * (i % 10) as f32,
                normal: Some(([0.0, -1.0], 0.0)),
            })
            .collect();
        let f = footprint(&pts, 0.1, 0.2);
        assert_eq!(f.round_residual, 1.0, "{f:?}");
        assert_eq!(f.height_over_diameter, 0.0);
        assert!(f.values().iter().all(|v| v.is_finite()));
        assert_eq!(footprint(&[], 0.1, 0.2).round_residual, 1.0);
        // Points on a line span no area.
        assert_eq!(f.hull_over_rect, 0.0);
    }

    proptest! {
        /// Kåsa's fit recovers a circle from noise-free points on an arc of at least 60°.
        #[test]
        fn fit_circle_recovers_an_arc(
            cx in -1.0f32..1.0, cy in -1.0f32..1.0, r in 0.02f32..0.5,
            a0 in 0.0f32..6.3, span in 1.05f32..6.2, n in 5usize..60,
        ) {
            let pts: Vec<[f32; 2]> = (0..n)
                .map(|i| {
                    let a = a0 + span * i as f32 / (n - 1) as f32;
                    [cx + r * a.cos(), cy + r * a.sin()]
                })
                .collect();
            let c = fit_circle(&pts).unwrap();
            prop_assert!((c.radius - r as f64).abs() < 1e-3 * (1.0 + r as f64), "{c:?}");
            prop_assert!((c.centre[0] - cx as f64).abs() < 2e-3, "{c:?}");
            prop_assert!((c.centre[1] - cy as f64).abs() < 2e-3, "{c:?}");
        }

        /// Every value is finite and within its stated range, whatever the points.
        #[test]
        fn footprint_values_are_bounded(
            pts in proptest::collection::vec(
                ((-1.0f32..1.0, -1.0f32..1.0), 0.0f32..0.5, proptest::option::of((-1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0))),
                0..40,
            ),
            top in 0.0f32..0.5, max_r in 0.0f32..1.0,
        ) {
            let pts: Vec<PlanePoint> = pts
                .into_iter()
                .map(|((u, v), h, n)| PlanePoint { uv: [u, v], h, normal: n.map(|(a, b, c)| ([a, b], c)) })
                .collect();
            let f = footprint(&pts, top, max_r);
            prop_assert!(f.values().iter().all(|v| v.is_finite()), "{f:?}");
            prop_assert!((0.0..=1.0).contains(&f.round_residual));
            prop_assert!((0.0..=1.0).contains(&f.protrusion_fraction));
            prop_assert!((0.0..=2.0).contains(&f.protrusion_extent));
            prop_assert!((0.0..=1.0).contains(&f.inward_fraction));
            prop_assert!((0.0..=1.0).contains(&f.cavity_depth));
        }
    }
}
