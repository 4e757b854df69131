//! Support surfaces: the dominant roughly horizontal planes that objects stand on (table,
//! floor, shelf), each with the image footprint of its inliers and their convex hull on the
//! plane, so that "above this surface" can mean "inside its hull" (PCL's polygonal prism).
//!
//! Planes come from sequential RANSAC ([`crate::scene::plane::fit_ransac`] on the depth map,
//! the previous planes' inliers removed). When the largest plane runs through the tops of
//! the objects (a low camera over a crowded table sees more lids than table), the surface
//! they stand on, found more than twice the inlier distance beneath it (nearer is the
//! sensor's noise), is the support in its place. A plane the caller gives is a hint beside
//! them ([`find_support_planes`]): oriented as they are, kept first when depth points lie on
//! it, with the estimated planes parallel to it and above it (a table above a given floor).

use super::plane::{fit_ransac, RansacParams};
use crate::geometry::{BBox, Camera, Plane};
use crate::raster::Depth;

use super::PointCloud;

/// Settings of [`find_support_planes`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SupportParams {
    /// RANSAC for each plane (its `min_inlier_fraction` is of the points still unexplained).
    pub ransac: RansacParams,
    /// Most planes to find.
    pub max_planes: usize,
    /// A pixel within this distance of a plane is one of its inliers, metres.
    pub inlier_dist_m: f32,
    /// A plane after the first must explain at least this fraction of all valid pixels.
    pub min_frame_fraction: f32,
    /// Points whose projection lies within this distance outside the hull still count as
    /// inside, metres (an object standing at the table's edge overhangs its visible hull).
    pub hull_margin_m: f32,
    /// Pixels sampled for inliers and hull, every `step`-th in x and y.
    pub step: usize,
    /// A later plane whose normal is within `acos(parallel_cos)` of an earlier one's
    pub parallel_cos: f32,
    /// and that lies at most this far above it, metres, is rejected (and the search stops):
    /// it runs through the tops of the objects standing on the earlier surface. A real shelf
    /// that close above a table is then not a support of its own (its objects still rise
    /// from the table, within the height band).
    pub max_raise_m: f32,
    /// A later plane whose normal is more than `acos(level_cos)` from the first plane's is
    /// rejected (and the search stops): support surfaces are level with each other (a table
    /// and the floor, a shelf), so a plane tilted against the first is a slanted face (boxes'
    /// sides and tops, a leaning board), not a surface to stand on. Every object point goes to
    /// the lowest support it stands on, so such a plane also cut the objects near it in two.
    pub level_cos: f32,
    /// A given plane with fewer sampled inliers than this fraction of the sampled valid
    /// points has no point on it (a wrong plane, or one out of view): it is ignored and the
    /// planes are estimated as if none were given.
    pub min_given_fraction: f32,
}

impl Default for SupportParams {
    /// Two planes (table and floor, say); a 1.5 cm inlier band, as Kinect noise at 1.2 m is
    /// about 4 mm; a second plane must hold 5 % of the frame and be level with the first
    /// within 10°. On mosd-learn every second plane found was 14–37° off the table (5 of 45
    /// frames; none a real support). Rejecting them moved the shape models' 5-fold mAP from
    /// 0.806 to 0.812 on the mean of fold seeds 0–3 (0.747 to 0.787 on seed 0) and
    /// leave-one-subset-out from 0.151 to 0.174 (`docs/accuracy.md`): kept because a slanted
    /// face is not a surface to stand on, more than for those figures.
    fn default() -> Self {
        SupportParams {
            ransac: RansacParams::default(),
            max_planes: 2,
            inlier_dist_m: 0.015,
            min_frame_fraction: 0.05,
            hull_margin_m: 0.03,
            step: 4,
            parallel_cos: 10f32.to_radians().cos(),
            max_raise_m: 0.5,
            level_cos: 10f32.to_radians().cos(),
            min_given_fraction: 0.01,
        }
    }
}

/// One support surface.
#[derive(Clone, Debug, PartialEq)]
pub struct SupportPlane {
    /// The plane, normal pointing up (away from the surface, toward the camera side).
    pub plane: Plane,
    /// Given by the caller rather than estimated.
    pub given: bool,
    /// Sampled pixels within the inlier distance (every `step`-th pixel of the analysed
    /// resolution in x and y).
    pub inliers: usize,
    /// Image box of those inliers, full-resolution pixels; empty when there are none.
    pub footprint: BBox,
    /// Convex hull of the inliers on the plane, in the plane's `(u, v)` coordinates,
    /// counter-clockwise; fewer than 3 points when the inliers are fewer or collinear (then a
    /// given plane's footprint is the whole plane, and an estimated one's is empty).
    pub hull: Vec<[f32; 2]>,
    /// In-plane unit axes `u` and `v`, camera frame.
    pub axes: [[f32; 3]; 2],
    /// Margin of [`SupportPlane::contains`], metres.
    pub margin_m: f32,
}

impl SupportPlane {
    /// A plane with its inliers, footprint and hull measured on `cloud`.
    pub fn measure(plane: Plane, given: bool, cloud: &PointCloud, p: &SupportParams) -> Self {
        let (pts, footprint, _) = sampled_inliers(&plane, cloud, p);
        Self::from_inliers(plane, given, &pts, footprint, p)
    }

    /// A plane with the inliers [`sampled_inliers`] found for it.
    fn from_inliers(
        plane: Plane,
        given: bool,
        pts: &[[f32; 3]],
        footprint: BBox,
        p: &SupportParams,
    ) -> Self {
        let axes = plane_axes(&plane);
        let inliers = pts.len();
        let hull = if inliers >= 3 {
            convex_hull(pts.iter().map(|&q| project(&axes, q)).collect())
        } else {
            Vec::new()
        };
        SupportPlane {
            plane,
            given,
            inliers,
            footprint,
            hull,
            axes,
            margin_m: p.hull_margin_m,
        }
    }

    /// Whether `p`'s projection onto the plane lies inside the inliers' hull (within the
    /// margin). A plane without a hull contains every point.
    pub fn contains(&self, p: [f32; 3]) -> bool {
        if self.hull.len() < 3 {
            // A given plane without inliers in view is taken on trust; an estimated one whose
            // inliers are collinear (seen edge-on) supports nothing.
            return self.given;
        }
        let q = project(&self.axes, p);
        let n = self.hull.len();
        // Inside a counter-clockwise convex polygon: left of (or within the margin right of)
        // every edge.
        (0..n).all(|i| HullEdge::new(self.hull[i], self.hull[(i + 1) % n]).admits(q, self.margin_m))
    }

    /// [`SupportPlane::contains`] with the hull's edges measured once, for testing many points.
    pub(crate) fn hull_test(&self) -> HullTest<'_> {
        let n = self.hull.len();
        HullTest {
            plane: self,
            edges: (0..n)
                .map(|i| HullEdge::new(self.hull[i], self.hull[(i + 1) % n]))
                .collect(),
        }
    }
}

/// One edge of a hull: its start, direction and length.
#[derive(Clone, Copy)]
struct HullEdge {
    a: [f32; 2],
    e: [f32; 2],
    len: f32,
}

impl HullEdge {
    fn new(a: [f32; 2], b: [f32; 2]) -> HullEdge {
        let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
        HullEdge {
            a,
            e: [ex, ey],
            len: (ex * ex + ey * ey).sqrt(),
        }
    }

    /// `q` is left of the edge, or within `margin` right of it (a degenerate edge admits all).
    fn admits(&self, q: [f32; 2], margin: f32) -> bool {
        if self.len < 1e-9 {
            return true;
        }
        let cross = self.e[0] * (q[1] - self.a[1]) - self.e[1] * (q[0] - self.a[0]);
        // A point left of the edge passes any margin ≥ 0 without the division (a non-negative
        // quotient by a finite length): most points tested lie inside.
        (cross >= 0.0 && margin >= 0.0 && self.len.is_finite()) || cross / self.len >= -margin
    }
}

/// A support plane's [`SupportPlane::contains`], its hull edges measured in advance.
pub(crate) struct HullTest<'a> {
    plane: &'a SupportPlane,
    edges: Vec<HullEdge>,
}

impl HullTest<'_> {
    /// The same answer as [`SupportPlane::contains`].
    pub(crate) fn contains(&self, p: [f32; 3]) -> bool {
        let sp = self.plane;
        if sp.hull.len() < 3 {
            return sp.given;
        }
        let q = project(&sp.axes, p);
        self.edges.iter().all(|e| e.admits(q, sp.margin_m))
    }
}

/// A plane's sampled inliers, their image box and the count of sampled points of no height
/// ([`sampled_inliers`]).
type Sampled = (Vec<[f32; 3]>, BBox, usize);

/// The pixels sampled for a plane's inliers (every `step`-th in x and y) within the inlier
/// distance of `plane`: their points in raster order, the image box of those pixels (empty
/// when there are none), and how many sampled points have no height (NaN: a non-finite point).
fn sampled_inliers(plane: &Plane, cloud: &PointCloud, p: &SupportParams) -> Sampled {
    let step = p.step.max(1);
    let mut pts = Vec::new();
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0usize, 0usize);
    let mut nan = 0usize;
    for y in (0..cloud.height).step_by(step) {
        let row = &cloud.points[y * cloud.width..][..cloud.width];
        for (x, pt) in row.iter().enumerate().step_by(step) {
            let Some(pt) = *pt else {
                continue;
            };
            let h = plane.height(pt);
            nan += h.is_nan() as usize;
            if h.abs() <= p.inlier_dist_m {
                pts.push(pt);
                x0 = x0.min(x);
                y0 = y0.min(y);
                x1 = x1.max(x + 1);
                y1 = y1.max(y + 1);
            }
        }
    }
    let footprint = if pts.is_empty() {
        BBox::default()
    } else {
        BBox::new(x0 as f32, y0 as f32, x1 as f32, y1 as f32)
    };
    (pts, footprint, nan)
}

/// Two unit axes spanning the plane.
fn plane_axes(plane: &Plane) -> [[f32; 3]; 2] {
    let n = [plane.coeffs[0], plane.coeffs[1], plane.coeffs[2]];
    // Camera x projected onto the plane, unless the plane faces x; then camera z.
    let seed = if n[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 0.0, 1.0]
    };
    let d = seed[0] * n[0] + seed[1] * n[1] + seed[2] * n[2];
    let u = [seed[0] - d * n[0], seed[1] - d * n[1], seed[2] - d * n[2]];
    let l = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
    let u = [u[0] / l, u[1] / l, u[2] / l];
    let v = [
        n[1] * u[2] - n[2] * u[1],
        n[2] * u[0] - n[0] * u[2],
        n[0] * u[1] - n[1] * u[0],
    ];
    [u, v]
}

/// In-plane coordinates of a camera-frame point.
pub(crate) fn project(axes: &[[f32; 3]; 2], p: [f32; 3]) -> [f32; 2] {
    let d = |a: [f32; 3]| a[0] * p[0] + a[1] * p[1] + a[2] * p[2];
    [d(axes[0]), d(axes[1])]
}

/// `f32::total_cmp`'s order as an unsigned key (its sign-magnitude to two's-complement trick,
/// then the sign bit flipped), and back.
fn order_key(v: f32) -> u32 {
    let b = v.to_bits() as i32;
    ((b ^ (((b >> 31) as u32) >> 1) as i32) as u32) ^ 0x8000_0000
}

fn from_order_key(k: u32) -> f32 {
    let t = (k ^ 0x8000_0000) as i32;
    f32::from_bits((t ^ (((t >> 31) as u32) >> 1) as i32) as u32)
}

/// Andrew's monotone chain, counter-clockwise, collinear points dropped.
pub(super) fn convex_hull(pts: Vec<[f32; 2]>) -> Vec<[f32; 2]> {
    // Sorted by x then y in `total_cmp` order, as one `u64` key per point: an unstable sort
    // of integers, several times faster than a stable sort with a two-float comparator, and
    // the same order (equal keys are bit-identical points).
    let mut keys: Vec<u64> = pts
        .iter()
        .map(|q| (order_key(q[0]) as u64) << 32 | order_key(q[1]) as u64)
        .collect();
    keys.sort_unstable();
    let mut pts: Vec<[f32; 2]> = keys
        .iter()
        .map(|&k| [from_order_key((k >> 32) as u32), from_order_key(k as u32)])
        .collect();
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: [f32; 2], a: [f32; 2], b: [f32; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut hull: Vec<[f32; 2]> = Vec::with_capacity(2 * pts.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &[f32; 2]>> = if pass == 0 {
            Box::new(pts.iter())
        } else {
            Box::new(pts.iter().rev())
        };
        for &p in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

/// The support planes of a frame: up to `max_planes` RANSAC planes, largest first
/// ([`estimate_support_planes`]); empty when no roughly horizontal plane holds enough of the
/// frame. A `given` plane is oriented as the estimated ones are ([`Plane::facing_camera`]: a
/// normal given pointing down is turned up) and measured on the cloud:
///
/// - with fewer inliers than [`SupportParams::min_given_fraction`] of the sampled valid
///   points, no point lies on it: it is ignored (the planes are the estimated ones, none of
///   them `given`; the facade warns);
/// - else it comes first, followed by the estimated planes within `acos(parallel_cos)` of
///   it and more than twice the inlier distance above it (a table above a given floor, a
///   shelf): the others (the given surface itself found again, planes below it or tilted
///   against it) are dropped.
pub fn find_support_planes(
    depth: &Depth,
    camera: &Camera,
    cloud: &PointCloud,
    given: Option<Plane>,
    p: &SupportParams,
) -> Vec<SupportPlane> {
    let estimated = estimate_support_planes(depth, camera, cloud, p);
    let Some(plane) = given.map(Plane::facing_camera) else {
        return estimated;
    };
    let measured = SupportPlane::measure(plane, true, cloud, p);
    let step = p.step.max(1);
    let sampled = (0..cloud.height)
        .step_by(step)
        .map(|y| {
            cloud.points[y * cloud.width..][..cloud.width]
                .iter()
                .step_by(step)
                .filter(|q| q.is_some())
                .count()
        })
        .sum::<usize>();
    if sampled == 0 || (measured.inliers as f32) < p.min_given_fraction * sampled as f32 {
        return estimated;
    }
    let g = plane.coeffs;
    let above_given = |e: &SupportPlane| {
        let c = e.plane.coeffs;
        let cos = g[0] * c[0] + g[1] * c[1] + g[2] * c[2];
        // Both normals up: a plane above the given one is nearer the camera (smaller d).
        cos >= p.parallel_cos && g[3] - c[3] > 2.0 * p.inlier_dist_m
    };
    let mut planes = vec![measured];
    planes.extend(estimated.into_iter().filter(above_given));
    planes
}

/// Up to `max_planes` RANSAC planes, largest first, each level with the first, none of them
/// the tops of an earlier one's objects (see [`SupportParams`]). The first is replaced by
/// the surface beneath it when it is itself the tops of that surface's objects
/// ([`support_beneath`], at most [`MAX_TOPS_LEVELS`] times).
pub fn estimate_support_planes(
    depth: &Depth,
    camera: &Camera,
    cloud: &PointCloud,
    p: &SupportParams,
) -> Vec<SupportPlane> {
    let valid = depth.data.iter().filter(|&&z| z > 0.0).count();
    let mut rest = depth.clone();
    let mut planes: Vec<SupportPlane> = Vec::new();
    let step = p.step.max(1);
    let needed = p.min_frame_fraction * valid as f32 / (step * step) as f32;
    for k in 0..p.max_planes {
        let Ok(mut fit) = fit_ransac(&rest, camera, &p.ransac) else {
            break;
        };
        // The sampled inliers once, for the size test, the test below and the hull.
        let (mut inl, mut footprint, mut nan) = sampled_inliers(&fit.plane, cloud, p);
        if k > 0 && (inl.len() as f32) < needed {
            break;
        }
        if k == 0 {
            // The largest plane may run through the tops of the objects (a low camera that
            // sees the table as a strip between them, wide lids): then the surface they
            // stand on lies beneath it, and it is the support.
            let mut levels = 0;
            while let Some(lower) =
                support_beneath(&fit.plane, &inl, nan, &rest, camera, cloud, p, needed)
            {
                (fit, (inl, footprint, nan)) = lower;
                levels += 1;
                if levels == MAX_TOPS_LEVELS {
                    break;
                }
            }
        }
        let raised = planes.iter().any(|q| raised_above(&q.plane, &fit.plane, p));
        // Nor is a plane most of whose inliers stand on an earlier surface (inside its hull,
        // at most `max_raise_m` above it): a tilted plane through box tops and the wall's foot.
        let on_earlier = stands_on(&inl, nan, &planes, p);
        let tilted = planes.first().is_some_and(|q| {
            let (a, b) = (q.plane.coeffs, fit.plane.coeffs);
            a[0] * b[0] + a[1] * b[1] + a[2] * b[2] < p.level_cos
        });
        if raised || on_earlier || tilted {
            break;
        }
        // Remove this plane's inliers before looking for the next (if there is a next).
        if k + 1 < p.max_planes {
            for (z, pt) in rest.data.iter_mut().zip(&cloud.points) {
                if let Some(pt) = *pt {
                    if fit.plane.height(pt).abs() <= p.inlier_dist_m {
                        *z = 0.0;
                    }
                }
            }
        }
        planes.push(SupportPlane::from_inliers(
            fit.plane, false, &inl, footprint, p,
        ));
    }
    planes
}

/// Most times [`estimate_support_planes`] steps down from a plane through objects' tops to
/// the surface beneath it (tops of objects on tops of objects: a bound, not a tuned figure).
const MAX_TOPS_LEVELS: usize = 3;

/// How many inlier distances beneath a plane a support beneath it must lie at least
/// ([`support_beneath`]).
const BENEATH_NOISE_FACTOR: f32 = 2.0;

/// Whether `upper`, nearly parallel to `lower` and at most `max_raise_m` above it, is the
/// tops of the objects standing on `lower` (a table's boxes), not a surface of its own.
fn raised_above(lower: &Plane, upper: &Plane, p: &SupportParams) -> bool {
    let (a, b) = (lower.coeffs, upper.coeffs);
    let cos = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    // Both normals up: the upper plane is nearer the camera (smaller d).
    let above = a[3] - b[3];
    cos >= p.parallel_cos && above > 0.0 && above <= p.max_raise_m
}

/// Whether most of a plane's sampled inliers `inl` (with `nan` sampled points of no height)
/// stand on one of `planes`: inside its hull, more than the inlier distance and at most
/// `max_raise_m` above it.
fn stands_on(inl: &[[f32; 3]], nan: usize, planes: &[SupportPlane], p: &SupportParams) -> bool {
    if planes.is_empty() {
        return false;
    }
    let tests: Vec<HullTest> = planes.iter().map(SupportPlane::hull_test).collect();
    let standing = inl
        .iter()
        .filter(|&&pt| {
            tests.iter().any(|q| {
                let h = q.plane.plane.height(pt);
                h > p.inlier_dist_m && h <= p.max_raise_m && q.contains(pt)
            })
        })
        .count();
    // A NaN height is not an inlier, yet counted here (it is not beyond the distance).
    2 * standing > inl.len() + nan
}

/// The fit and [`sampled_inliers`] of a support beneath `top` whose objects' tops `top`
/// runs through, if there is one: a RANSAC plane on the points more than the inlier distance
/// beneath `top`, with at least `needed` sampled inliers, nearly parallel to `top` and at
/// most `max_raise_m` below it, on which most of `top`'s inliers `inl` stand
/// ([`raised_above`], [`stands_on`]: the tests that reject such a plane found after the
/// support, applied the other way round). `depth` is the map `top` was fitted on.
#[allow(clippy::too_many_arguments)]
fn support_beneath(
    top: &Plane,
    inl: &[[f32; 3]],
    nan: usize,
    depth: &Depth,
    camera: &Camera,
    cloud: &PointCloud,
    p: &SupportParams,
    needed: f32,
) -> Option<(super::plane::PlaneFit, Sampled)> {
    // Too few sampled points in the band beneath `top` for a support there: no search (most
    // frames, whose largest plane is the support and has nothing but noise under it).
    let step = p.step.max(1);
    let beneath = |h: f32| h < -p.inlier_dist_m && h >= -p.max_raise_m;
    let under = (0..cloud.height)
        .step_by(step)
        .flat_map(|y| {
            cloud.points[y * cloud.width..][..cloud.width]
                .iter()
                .step_by(step)
        })
        .filter(|q| q.is_some_and(|q| beneath(top.height(q))))
        .count();
    if (under as f32) < needed {
        return None;
    }
    let mut below = depth.clone();
    for (z, pt) in below.data.iter_mut().zip(&cloud.points) {
        if !pt.is_some_and(|q| beneath(top.height(q))) {
            *z = 0.0;
        }
    }
    let fit = fit_ransac(&below, camera, &p.ransac).ok()?;
    // A surface at most twice the inlier distance beneath `top` is `top`'s own noise: a noisy
    // table's points more than the inlier distance under it hold a plane of their own. On the
    // procedural training frames and their noisy copies (sensor noise up to σ = 0.012·z²)
    // such planes lay 1.0–2.5 cm beneath, while the tables under objects' tops lay 4.5–8.3 cm
    // beneath them (session 28, docs/accuracy.md).
    if fit.plane.coeffs[3] - top.coeffs[3] <= BENEATH_NOISE_FACTOR * p.inlier_dist_m
        || !raised_above(&fit.plane, top, p)
    {
        return None;
    }
    let (lower_inl, footprint, lower_nan) = sampled_inliers(&fit.plane, cloud, p);
    if (lower_inl.len() as f32) < needed {
        return None;
    }
    let lower = SupportPlane::from_inliers(fit.plane, false, &lower_inl, footprint, p);
    stands_on(inl, nan, std::slice::from_ref(&lower), p)
        .then_some((fit, (lower_inl, footprint, lower_nan)))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A table on the left of the view and, beside it, a board sloping 30° (a ramp, a leaning
    /// panel), each seen from 0.6 m above the table, pitched down 45°, 160 × 120 pixels, no
    /// noise; the board's pixels are `a ≥ 0.1` m right of the camera, the table's the rest.
    /// Returns the depth, the camera, the table and the board.
    fn table_beside_a_slope() -> (Depth, Camera, Plane, Plane) {
        let (w, h) = (160, 120);
        let cam = Camera::kinect_default(w, h);
        let (th, k) = (45f32.to_radians(), 30f32.to_radians().tan());
        // World axes in the camera frame: right, horizontal forward, up.
        let (r, f, up) = (
            [1.0f32, 0.0, 0.0],
            [0.0, -th.sin(), th.cos()],
            [0.0, -th.cos(), -th.sin()],
        );
        let dot = |a: [f32; 3], b: [f32; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        let height = 0.6f32;
        // The board: height above the table h = k (b − 0.3) − 0.3 (b forward, metres).
        let (b0, h0) = (0.3f32, -0.3f32);
        let data = (0..w * h)
            .map(|i| {
                let ray = cam.backproject((i % w) as f32, (i / w) as f32, 1.0);
                let (ru, rf, rr) = (dot(ray, up), dot(ray, f), dot(ray, r));
                // Table: height + t ru = 0.
                let table = (ru < 0.0).then(|| -height / ru).filter(|&t| t * rr < 0.1);
                // Board: height + t ru = k (t rf − b0) + h0.
                let den = ru - k * rf;
                let board = (den.abs() > 1e-6)
                    .then(|| (h0 - k * b0 - height) / den)
                    .filter(|&t| t > 0.0 && t * rr >= 0.1);
                match (table, board) {
                    (Some(a), Some(b)) => a.min(b),
                    (a, b) => a.or(b).unwrap_or(0.0),
                }
            })
            .map(|z| if z < 4.0 { z } else { 0.0 })
            .collect();
        let table = Plane::new([up[0], up[1], up[2], height]).unwrap();
        // Board normal: up tilted 30° toward the camera, n = (up − k f) / |up − k f|.
        let n = [up[0] - k * f[0], up[1] - k * f[1], up[2] - k * f[2]];
        let l = dot(n, n).sqrt();
        let n = n.map(|c| c / l);
        // It passes through b = b0, h = h0 (a = 0): the camera-frame point b0 f + (h0 − height) up.
        let p0 = [0, 1, 2].map(|j| b0 * f[j] + (h0 - height) * up[j]);
        let board = Plane::new([n[0], n[1], n[2], -dot(n, p0)]).unwrap();
        (Depth::from_metres(w, h, data), cam, table, board)
    }

    fn angle_deg(a: &Plane, b: &Plane) -> f32 {
        let (a, b) = (a.coeffs, b.coeffs);
        (a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees()
    }

    /// A surface tilted 30° against the table is no support (it is a slanted face); without
    /// the level test it is one, so the test below can fail.
    #[test]
    fn a_slope_beside_the_table_is_no_support() {
        let (depth, cam, table, board) = table_beside_a_slope();
        let cloud = PointCloud::new(&depth, &cam);
        let params = SupportParams {
            step: 2,
            ..SupportParams::default()
        };
        let planes = find_support_planes(&depth, &cam, &cloud, None, &params);
        assert_eq!(planes.len(), 1, "{planes:?}");
        assert!(
            angle_deg(&planes[0].plane, &table) < 1.0,
            "{:?}",
            planes[0].plane
        );
        let unlevelled = SupportParams {
            level_cos: -1.0,
            ..params
        };
        let planes = find_support_planes(&depth, &cam, &cloud, None, &unlevelled);
        assert_eq!(planes.len(), 2, "{planes:?}");
        assert!(
            angle_deg(&planes[1].plane, &board) < 1.0,
            "{:?}",
            planes[1].plane
        );
    }

    #[test]
    fn hull_of_a_square_with_inner_points() {
        let mut pts = vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]];
        pts.push([0.5, 0.0]); // collinear on an edge
        let h = convex_hull(pts);
        assert_eq!(h.len(), 4, "{h:?}");
        // Counter-clockwise: positive area.
        let area: f32 = (0..4)
            .map(|i| {
                let (a, b) = (h[i], h[(i + 1) % 4]);
                a[0] * b[1] - a[1] * b[0]
            })
            .sum::<f32>()
            / 2.0;
        assert!((area - 1.0).abs() < 1e-6, "{area}");
    }

    /// The `u64` keys sort points exactly as `total_cmp` on x then y does (signed zeros,
    /// duplicates and both signs included), and the hull is the reference one.
    #[test]
    fn keyed_sort_is_the_total_cmp_order() {
        let mut rng = crate::scene::plane::SplitMix(7);
        let vals = [0.0f32, -0.0, 1.0, -1.0, 0.5, -2.5, 1e-30, -1e-30, 3e5];
        let mut pts: Vec<[f32; 2]> = (0..400)
            .map(|_| [vals[rng.below(vals.len())], vals[rng.below(vals.len())]])
            .collect();
        pts.extend((0..400).map(|_| [rng.unit() as f32 - 0.5, rng.unit() as f32 - 0.5]));
        let mut want = pts.clone();
        want.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
        let mut keys: Vec<u64> = pts
            .iter()
            .map(|q| (order_key(q[0]) as u64) << 32 | order_key(q[1]) as u64)
            .collect();
        keys.sort_unstable();
        let got: Vec<[f32; 2]> = keys
            .iter()
            .map(|&k| [from_order_key((k >> 32) as u32), from_order_key(k as u32)])
            .collect();
        let bits = |v: &[[f32; 2]]| -> Vec<[u32; 2]> {
            v.iter().map(|q| [q[0].to_bits(), q[1].to_bits()]).collect()
        };
        assert_eq!(bits(&got), bits(&want));
    }

    /// The containment test as first written: every edge measured, every quotient taken.
    fn reference_contains(sp: &SupportPlane, p: [f32; 3]) -> bool {
        if sp.hull.len() < 3 {
            return sp.given;
        }
        let q = project(&sp.axes, p);
        let n = sp.hull.len();
        (0..n).all(|i| {
            let a = sp.hull[i];
            let b = sp.hull[(i + 1) % n];
            let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
            let len = (ex * ex + ey * ey).sqrt();
            if len < 1e-9 {
                return true;
            }
            let cross = ex * (q[1] - a[1]) - ey * (q[0] - a[0]);
            cross / len >= -sp.margin_m
        })
    }

    /// Many points against the hull of a table: [`SupportPlane::contains`] and the precomputed
    /// test answer as the reference does, with a margin, without, and with a negative one.
    #[test]
    fn hull_test_agrees_with_contains() {
        let (depth, cam, _) = crate::scene::plane::tests::table_scene(40.0, 0.6, true);
        let cloud = PointCloud::new(&depth, &cam);
        for margin in [0.0f32, 0.03, -0.01] {
            let params = SupportParams {
                hull_margin_m: margin,
                ..SupportParams::default()
            };
            let planes = find_support_planes(&depth, &cam, &cloud, None, &params);
            let sp = &planes[0];
            let test = sp.hull_test();
            let mut rng = crate::scene::plane::SplitMix(3);
            let (mut inside, mut outside) = (0, 0);
            for pt in cloud.points.iter().flatten() {
                let j = [0, 1, 2].map(|_| (rng.unit() as f32 - 0.5) * 0.4);
                let q = [pt[0] + j[0], pt[1] + j[1], pt[2] + j[2]];
                let c = reference_contains(sp, q);
                assert_eq!(sp.contains(q), c, "{q:?}");
                assert_eq!(test.contains(q), c, "{q:?}");
                inside += c as usize;
                outside += !c as usize;
            }
            assert!(inside > 100 && outside > 100, "{inside} {outside}");
        }
    }

    #[test]
    fn the_table_is_found_and_contains_its_points_but_not_the_wall_beyond() {
        let (depth, cam, truth) = crate::scene::plane::tests::table_scene(40.0, 0.6, true);
        let cloud = PointCloud::new(&depth, &cam);
        let planes = find_support_planes(&depth, &cam, &cloud, None, &SupportParams::default());
        assert!(!planes.is_empty());
        let t = &planes[0];
        let dn: f32 = (0..3).map(|i| t.plane.coeffs[i] * truth.coeffs[i]).sum();
        assert!(dn > 0.999, "normal {:?} vs {:?}", t.plane, truth);
        assert!((t.plane.coeffs[3] - truth.coeffs[3]).abs() < 0.01);
        assert!(t.hull.len() >= 3);
        // Every sampled table inlier (the hull is of those) is inside; a point 3 m beyond the
        // far edge is not.
        for (i, pt) in cloud.points.iter().enumerate() {
            let Some(pt) = pt else { continue };
            let (x, y) = (i % cloud.width, i / cloud.width);
            if x % 4 == 0 && y % 4 == 0 && truth.height(*pt).abs() < 0.005 {
                assert!(t.contains(*pt), "({x}, {y})");
            }
        }
        let far = {
            let c = [0.0f32, 0.0, 8.0];
            // Drop it onto the plane.
            let h = t.plane.height(c);
            [
                c[0] - h * t.plane.coeffs[0],
                c[1] - h * t.plane.coeffs[1],
                c[2] - h * t.plane.coeffs[2],
            ]
        };
        assert!(!t.contains(far));
    }

    /// Issue 28 item 4: a given plane is turned up and, with points on it, comes first (the
    /// estimate of the same surface dropped); one that no point lies on is ignored.
    #[test]
    fn a_given_plane_is_a_hint_beside_estimation() {
        let (depth, cam, truth) = crate::scene::plane::tests::table_scene(40.0, 0.6, false);
        let cloud = PointCloud::new(&depth, &cam);
        let p = SupportParams::default();
        let find = |given: Option<Plane>| find_support_planes(&depth, &cam, &cloud, given, &p);
        let down = Plane {
            coeffs: truth.coeffs.map(|c| -c),
        };
        let planes = find(Some(down));
        assert_eq!(planes.len(), 1, "the estimate of the same table is dropped");
        assert!(planes[0].given && planes[0].inliers > 0);
        assert_eq!(planes[0].plane, truth);
        // 30 cm below the camera, level: no point of the table (60 cm below) on it.
        let nowhere = Plane::new([0.0, -1.0, 0.0, 0.3]).unwrap();
        let planes = find(Some(nowhere));
        assert!(planes.iter().all(|q| !q.given));
        assert_eq!(planes, find(None));
        assert!(!planes.is_empty());
    }

    #[test]
    fn no_depth_no_plane_and_a_wall_is_not_a_support() {
        let cam = Camera::kinect_default(64, 48);
        let empty = Depth {
            width: 64,
            height: 48,
            data: vec![0.0; 64 * 48],
        };
        let cloud = PointCloud::new(&empty, &cam);
        assert!(
            find_support_planes(&empty, &cam, &cloud, None, &SupportParams::default()).is_empty()
        );
        let wall = Depth {
            width: 64,
            height: 48,
            data: vec![1.5; 64 * 48],
        };
        let cloud = PointCloud::new(&wall, &cam);
        assert!(
            find_support_planes(&wall, &cam, &cloud, None, &SupportParams::default()).is_empty()
        );
    }
}
