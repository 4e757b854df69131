//! The object's 3D box: an oriented box standing on the support plane, completed beyond the
//! visible surface. No I/O.
//!
//! The camera sees an object's near side only, so the spread of its points
//! ([`super::Segment::extent_m`]) is half a mug and two thirds of a carton. PCL's
//! moment-of-inertia box (`MomentOfInertiaEstimation::getOBB`) takes the principal axes of the
//! visible points: its axes lean with the visible surface and its depth is the visible depth.
//! ORK's tabletop pipeline (`tabletop_object_detector`) projects a cluster onto the table and
//! fits its models there. Here, as there, the box's z axis is the support's normal; the
//! footprint on the plane is fitted two ways and the better one kept:
//!
//! - **circle**: the side-wall points (between 15 % and 85 % of the top height, below the
//!   rim, above the cut at the table) lie on the object's circle, whichever arc of it the camera
//!   sees: an algebraic (Kåsa) fit, refined by Gauss–Newton on the geometric distances, finds
//!   the whole circle from the visible arc;
//! - **rectangle**: the minimum-area rectangle of the convex hull of every point projected on
//!   the plane (rotating calipers over the hull's edges, checked against a brute-force search
//!   over angles). A box seen from above shows its whole top, seen from the side two faces,
//!   whose projections span both sides; one frontal face alone leaves the depth a lower bound.
//!
//! The round fit is kept when its points sit closer to the circle than to the rectangle's
//! sides (RMS distances over the side-wall points), and the circle is no larger than the
//! footprint allows. The centre is the footprint's centre, half the top height above the
//! plane; x is the footprint's major axis (for a circle, camera x projected on the plane).

use crate::geometry::{BBox, Camera, Plane};
use crate::raster::Depth;

use super::segments::Segment;
use super::shape::{cross, dot};
use super::support::convex_hull;

/// Fewest valid points [`fit`] fits a box to.
pub const MIN_POINTS: usize = 8;

/// A top below this height above the plane, metres, is flat ([`Caveat::Flat`]).
pub const FLAT_M: f32 = 0.003;

/// At most this many points enter the height and the side wall's circle (a fixed stride
/// through the rest): bounds the time a large segment takes (6000 took 0.97 ms per
/// mosd-learn frame, `depthprior bench`; 2000 keeps the synthetic errors of
/// `tests/it/box3d.rs` within their targets). The footprint's rectangle and outline take
/// every point (since session 26: a stride can drop one edge's points in every row).
pub const MAX_FIT_POINTS: usize = 2000;

/// An oriented box in the camera frame (x right, y down, z forward), metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Box3d {
    /// Centre: the footprint's centre, half the height above the support.
    pub center_m: [f32; 3],
    /// `[length, width, height]`: along the box's x (the footprint's major axis), y and z
    /// (the support's normal).
    pub size_m: [f32; 3],
    /// The rotation from the box's axes to the camera's, unit quaternion `[x, y, z, w]`.
    pub orientation_xyzw: [f32; 4],
    /// Which footprint was fitted.
    pub footprint: Footprint,
    /// Why the box may be less than the object, if it may.
    pub caveat: Option<Caveat>,
}

/// The footprint model a [`Box3d`] was fitted with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Footprint {
    /// A circle (round object): length = width = its diameter.
    Circle,
    /// A rectangle (box-like object, or anything not round).
    Rectangle,
}

impl Footprint {
    /// Stable name: `circle`, `rectangle`.
    pub fn name(self) -> &'static str {
        match self {
            Footprint::Circle => "circle",
            Footprint::Rectangle => "rectangle",
        }
    }
}

/// A box that is valid but says less than a whole object.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Caveat {
    /// Its top is below [`FLAT_M`] above the plane: height about 0, a footprint only.
    Flat,
    /// Its segment touches the image border: the object may go on beyond the frame, and the
    /// footprint is then a lower bound.
    CutByBorder,
}

impl Caveat {
    /// Stable name: `flat`, `cut_by_border`.
    pub fn name(self) -> &'static str {
        match self {
            Caveat::Flat => "flat",
            Caveat::CutByBorder => "cut_by_border",
        }
    }
}

/// Why no box was fitted.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum Box3dError {
    /// Fewer finite points than [`MIN_POINTS`].
    #[error("a 3D box needs at least {need} points with valid depth, found {found}")]
    TooFewPoints {
        /// Finite points given.
        found: usize,
        /// [`MIN_POINTS`].
        need: usize,
    },
    /// The plane's coefficients are not finite or its normal is not a unit vector.
    #[error("the support plane {0:?} is not a finite plane with a unit normal")]
    BadPlane([f32; 4]),
    /// The points project onto one line or point of the plane: no footprint.
    #[error("the {0} points project onto a line on the support plane: no footprint")]
    NoFootprint(usize),
}

/// The box of the object whose camera-frame points are `points` (non-finite ones skipped),
/// standing on `plane` (normal up, [`Plane::height`] positive above).
pub fn fit(points: &[[f32; 3]], plane: &Plane) -> Result<Box3d, Box3dError> {
    let c = plane.coeffs;
    let n = [c[0], c[1], c[2]];
    let len = dot(n, n).sqrt();
    if c.iter().any(|v| !v.is_finite()) || (len - 1.0).abs() > 1e-3 {
        return Err(Box3dError::BadPlane(c));
    }
    let [e1, e2] = plane_frame(n);
    let finite = points.iter().filter(|p| p.iter().all(|v| v.is_finite()));
    let total = finite.clone().count();
    if total < MIN_POINTS {
        return Err(Box3dError::TooFewPoints {
            found: total,
            need: MIN_POINTS,
        });
    }
    let stride = total.div_ceil(MAX_FIT_POINTS);
    // (u, v, h): on the plane, and the height above it, in f64.
    let pts: Vec<[f64; 3]> = finite
        .clone()
        .step_by(stride)
        .map(|&p| [dot(e1, p) as f64, dot(e2, p) as f64, plane.height(p) as f64])
        .collect();
    let mut hs: Vec<f64> = pts.iter().map(|q| q[2]).collect();
    let height = quantile(&mut hs, 0.98).max(0.0);
    let flat = height < FLAT_M as f64;
    let uv: Vec<[f64; 2]> = pts.iter().map(|q| [q[0], q[1]]).collect();
    // The footprint's rectangle bounds every point, not only the strided ones: a fixed
    // stride through a mask's rows keeps the same columns in every row when the row length
    // is a multiple of it, and so drops up to `stride − 1` grid columns at one edge (a CI
    // run: a box's far edge 1 cm short, its centre 6 mm off). The points inside the octagon
    // of the extremes cannot be on the hull and are skipped in O(n).
    let all_uv: Vec<[f64; 2]> = finite
        .clone()
        .map(|&p| [dot(e1, p) as f64, dot(e2, p) as f64])
        .collect();
    let outline = hull(&outer_points(&all_uv));
    let rect = rect_of_hull(&outline).ok_or(Box3dError::NoFootprint(all_uv.len()))?;
    // Side-wall points: below the rim, above the table cut.
    let side: Vec<[f64; 2]> = pts
        .iter()
        .filter(|q| !flat && q[2] >= 0.15 * height && q[2] <= 0.85 * height)
        .map(|q| [q[0], q[1]])
        .collect();
    let circle = (side.len() >= MIN_POINTS)
        .then(|| fit_circle(&side))
        .flatten()
        .filter(|c| {
            // No larger than the footprint can hold (a line's circle is huge; 1.25 times
            // its longer side until session 26 let a small carton's two faces fit a circle
            // 10.5 cm across on a footprint 8.3 cm long, mosd-learn's learn13; 1.15 changed
            // no other object of mosd-learn), and holding every point but the stray ones.
            let span = rect.size[0].max(rect.size[1]);
            let far = uv
                .iter()
                .filter(|p| ((p[0] - c.0[0]).hypot(p[1] - c.0[1])) > 1.15 * c.1 + 0.003)
                .count();
            2.0 * c.1 <= 1.15 * span + 0.005 && far * 10 <= uv.len()
        });
    let round = circle
        .filter(|c| {
            let rms_c = rms(side
                .iter()
                .map(|p| (p[0] - c.0[0]).hypot(p[1] - c.0[1]) - c.1));
            let rms_r = rms(side.iter().map(|p| rect.boundary_distance(*p)));
            rms_c < rms_r
        })
        .or_else(|| round_from_above(&outline));
    let (centre, axis, length, width, footprint) = match round {
        Some((c, r)) => (c, [1.0, 0.0], 2.0 * r, 2.0 * r, Footprint::Circle),
        None => (
            rect.centre,
            rect.axis,
            rect.size[0],
            rect.size[1],
            Footprint::Rectangle,
        ),
    };
    let x = add(scale(e1, axis[0] as f32), scale(e2, axis[1] as f32));
    let y = cross(n, x);
    let on_plane = scale(n, -c[3]);
    let centre_m = add(
        add(on_plane, scale(e1, centre[0] as f32)),
        add(scale(e2, centre[1] as f32), scale(n, 0.5 * height as f32)),
    );
    Ok(Box3d {
        center_m: centre_m,
        size_m: [length as f32, width as f32, height as f32],
        orientation_xyzw: quaternion([x, y, n]),
        footprint,
        caveat: flat.then_some(Caveat::Flat),
    })
}

/// The points of `seg` as the scene stage analysed them: its mask's pixels on the grid of
/// step `step` (the top-left pixel of each `step × step` block, [`super::grid_step`]) with
/// valid depth, back-projected through `camera`.
pub fn segment_points(seg: &Segment, depth: &Depth, camera: &Camera, step: usize) -> Vec<[f32; 3]> {
    let step = step.max(1);
    let (ox, oy) = seg.mask_origin;
    let mw = seg.mask_width.max(1);
    let mut out = Vec::with_capacity(seg.pixels / (step * step) + 1);
    // The first row and column of the mask on the grid.
    let (r0, c0) = ((step - oy % step) % step, (step - ox % step) % step);
    for (r, row) in seg.mask.chunks(mw).enumerate().skip(r0).step_by(step) {
        let y = oy + r;
        if y >= depth.height {
            break;
        }
        for (cx, &m) in row.iter().enumerate().skip(c0).step_by(step) {
            let x = ox + cx;
            if !m || x >= depth.width {
                continue;
            }
            let z = depth.at(x, y);
            if z > 0.0 && z.is_finite() {
                out.push(camera.backproject(x as f32, y as f32, z));
            }
        }
    }
    out
}

/// The box of segment `seg` ([`fit`] on [`segment_points`]), marked
/// [`Caveat::CutByBorder`] when its box touches the border of the `depth` image.
pub fn of_segment(
    seg: &Segment,
    depth: &Depth,
    camera: &Camera,
    step: usize,
    plane: &Plane,
) -> Result<Box3d, Box3dError> {
    let mut b = fit(&segment_points(seg, depth, camera, step), plane)?;
    if touches_border(&seg.bbox, depth.width, depth.height) && b.caveat.is_none() {
        b.caveat = Some(Caveat::CutByBorder);
    }
    Ok(b)
}

fn touches_border(b: &BBox, width: usize, height: usize) -> bool {
    b.x0 <= 0.0 || b.y0 <= 0.0 || b.x1 >= width as f32 || b.y1 >= height as f32
}

impl Box3d {
    /// The eight corners, camera frame: bottom face first (counter-clockwise seen from above,
    /// starting at −x −y), then the top face in the same order.
    pub fn corners(&self) -> [[f32; 3]; 8] {
        let [ax, ay, az] = rotation(self.orientation_xyzw);
        let h = self.size_m.map(|s| 0.5 * s);
        let mut out = [[0.0; 3]; 8];
        let signs = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)];
        for (k, o) in out.iter_mut().enumerate() {
            let (sx, sy) = signs[k % 4];
            let sz = if k < 4 { -1.0 } else { 1.0 };
            *o = add(
                self.center_m,
                add(
                    scale(ax, sx * h[0]),
                    add(scale(ay, sy * h[1]), scale(az, sz * h[2])),
                ),
            );
        }
        out
    }

    /// The 12 edges, as pairs of indices into [`Box3d::corners`].
    pub const EDGES: [(usize, usize); 12] = [
        (0, 1),
        (1, 2),
        (2, 3),
        (3, 0),
        (4, 5),
        (5, 6),
        (6, 7),
        (7, 4),
        (0, 4),
        (1, 5),
        (2, 6),
        (3, 7),
    ];

    /// The box's x, y and z axes in the camera frame (the columns of its rotation).
    pub fn axes(&self) -> [[f32; 3]; 3] {
        rotation(self.orientation_xyzw)
    }
}

/// In-plane unit axes for the normal `n`: camera x projected on the plane (camera z when the
/// plane faces x), and `n × u`.
fn plane_frame(n: [f32; 3]) -> [[f32; 3]; 2] {
    let seed = if n[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 0.0, 1.0]
    };
    let u = sub(seed, scale(n, dot(seed, n)));
    let u = scale(u, 1.0 / dot(u, u).sqrt());
    [u, cross(n, u)]
}

/// A rectangle on the plane.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Rect {
    centre: [f64; 2],
    /// Unit direction of the longer side, with a non-negative first component.
    axis: [f64; 2],
    /// Longer side, shorter side.
    size: [f64; 2],
}

impl Rect {
    /// The rectangle with sides along `axis` (and its normal) bounding `pts`.
    fn bounding(pts: &[[f64; 2]], axis: [f64; 2]) -> Rect {
        let (mut a0, mut a1, mut b0, mut b1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for p in pts {
            let a = p[0] * axis[0] + p[1] * axis[1];
            let b = -p[0] * axis[1] + p[1] * axis[0];
            (a0, a1, b0, b1) = (a0.min(a), a1.max(a), b0.min(b), b1.max(b));
        }
        let (ca, cb) = (0.5 * (a0 + a1), 0.5 * (b0 + b1));
        let centre = [ca * axis[0] - cb * axis[1], ca * axis[1] + cb * axis[0]];
        let (la, lb) = (a1 - a0, b1 - b0);
        let axis = if la >= lb { axis } else { [-axis[1], axis[0]] };
        let axis = if axis[0] < 0.0 || (axis[0] == 0.0 && axis[1] < 0.0) {
            [-axis[0], -axis[1]]
        } else {
            axis
        };
        Rect {
            centre,
            axis,
            size: [la.max(lb), la.min(lb)],
        }
    }

    fn area(&self) -> f64 {
        self.size[0] * self.size[1]
    }

    /// Distance of `p` from the rectangle's outline.
    fn boundary_distance(&self, p: [f64; 2]) -> f64 {
        let d = [p[0] - self.centre[0], p[1] - self.centre[1]];
        let a = (d[0] * self.axis[0] + d[1] * self.axis[1]).abs() - 0.5 * self.size[0];
        let b = (-d[0] * self.axis[1] + d[1] * self.axis[0]).abs() - 0.5 * self.size[1];
        if a <= 0.0 && b <= 0.0 {
            -(a.max(b))
        } else {
            a.max(0.0).hypot(b.max(0.0))
        }
    }
}

/// The circle of a round object seen from (almost) above, from the outline of all its
/// points on the plane when its walls show too little to fit one: the circle fitted to the
/// vertices of their convex hull, when the hull fills at least 0.8 of that circle and its
/// vertices lie within 5 % of the radius of it. A cuboid's hull fills at most 2/π = 0.64 of
/// the circle through its corners (a triangle 0.41), a disc all of it (CI, 2026-12-25: a
/// can 11.8 cm wide and 6 cm high, seen at 73.8° pitch, whose wall fitted no circle, came
/// out a rectangle).
fn round_from_above(h: &[[f64; 2]]) -> Option<([f64; 2], f64)> {
    if h.len() < 8 {
        return None;
    }
    let (c, r) = fit_circle(h)?;
    let area = polygon_area(h);
    let off = rms(h.iter().map(|p| (p[0] - c[0]).hypot(p[1] - c[1]) - r));
    (area >= 0.8 * std::f64::consts::PI * r * r && off <= 0.05 * r).then_some((c, r))
}

/// The area of the polygon `p` (shoelace).
fn polygon_area(p: &[[f64; 2]]) -> f64 {
    let twice: f64 = (0..p.len())
        .map(|k| {
            let (a, b) = (p[k], p[(k + 1) % p.len()]);
            a[0] * b[1] - a[1] * b[0]
        })
        .sum();
    0.5 * twice.abs()
}

/// The points of `pts` that are not strictly inside the octagon of its extremes along x, y,
/// x + y and x − y (Akl and Toussaint, 1978): a superset of its convex hull's vertices, so
/// the hull of the result is the hull of `pts`. For a filled footprint it keeps a thin band
/// along the outline, which the hull's sort then takes cheaply.
pub(super) fn outer_points(pts: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let dirs: [[f64; 2]; 8] = [
        [1.0, 0.0],
        [1.0, 1.0],
        [0.0, 1.0],
        [-1.0, 1.0],
        [-1.0, 0.0],
        [-1.0, -1.0],
        [0.0, -1.0],
        [1.0, -1.0],
    ];
    let Some(&first) = pts.first() else {
        return Vec::new();
    };
    // The extreme point in each direction, in counter-clockwise order of the directions:
    // the vertices of a convex polygon inside the hull.
    let mut poly = [first; 8];
    let mut best = dirs.map(|d| first[0] * d[0] + first[1] * d[1]);
    for p in pts {
        for (k, d) in dirs.iter().enumerate() {
            let v = p[0] * d[0] + p[1] * d[1];
            if v > best[k] {
                (best[k], poly[k]) = (v, *p);
            }
        }
    }
    let mut ring: Vec<[f64; 2]> = Vec::with_capacity(8);
    for q in poly {
        if ring.last() != Some(&q) && ring.first() != Some(&q) {
            ring.push(q);
        }
    }
    if ring.len() < 3 {
        return pts.to_vec();
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let inside = |p: &[f64; 2]| {
        (0..ring.len()).all(|k| cross(ring[k], ring[(k + 1) % ring.len()], *p) > 0.0)
    };
    pts.iter().filter(|p| !inside(p)).copied().collect()
}

/// The area of the convex hull of `pts` over that of the smallest rectangle holding them:
/// 1 for a filled rectangle, π/4 for a disc (or a half disc, or a ring), 0.5 for a
/// triangle; `None` when they span no area. Scale-free, and the same at any yaw.
pub(super) fn hull_over_rect(pts: &[[f64; 2]]) -> Option<f64> {
    let h = hull(&outer_points(pts));
    let rect = rect_of_hull(&h)?;
    Some((polygon_area(&h) / rect.area()).clamp(0.0, 1.0))
}

/// The minimum-area rectangle holding the points whose convex hull is `hull`: the best of
/// the rectangles with a side along an edge of the hull (Freeman and Shapira, 1975: the
/// minimum one has one). `None` when the points span no area. It takes the hull, not the
/// points, so that a caller that needs the hull too sorts the points once.
fn rect_of_hull(hull: &[[f64; 2]]) -> Option<Rect> {
    if hull.len() < 3 {
        return None;
    }
    let mut best: Option<Rect> = None;
    for k in 0..hull.len() {
        let (a, b) = (hull[k], hull[(k + 1) % hull.len()]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let l = dx.hypot(dy);
        if l <= 1e-12 {
            continue;
        }
        let r = Rect::bounding(hull, [dx / l, dy / l]);
        if best.is_none_or(|b| r.area() < b.area()) {
            best = Some(r);
        }
    }
    best.filter(|r| r.size[1] > 1e-9)
}

/// The convex hull of `pts` ([`super::support`]'s, in `f32`: sub-micrometre at table
/// distances), counter-clockwise.
fn hull(pts: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let p: Vec<[f32; 2]> = pts.iter().map(|q| [q[0] as f32, q[1] as f32]).collect();
    convex_hull(p)
        .into_iter()
        .map(|q| [q[0] as f64, q[1] as f64])
        .collect()
}

/// The circle through `pts`: Kåsa's algebraic fit (least squares on
/// `x² + y² + D x + E y + F`, on centred coordinates), then Gauss–Newton on the geometric
/// distances `|p − c| − r`. `None` when the points determine no circle (collinear) or the fit
/// is not finite.
fn fit_circle(pts: &[[f64; 2]]) -> Option<([f64; 2], f64)> {
    let n = pts.len() as f64;
    let m = [
        pts.iter().map(|p| p[0]).sum::<f64>() / n,
        pts.iter().map(|p| p[1]).sum::<f64>() / n,
    ];
    let (mut a, mut b) = ([[0.0f64; 3]; 3], [0.0f64; 3]);
    for p in pts {
        let (x, y) = (p[0] - m[0], p[1] - m[1]);
        let row = [x, y, 1.0];
        let rhs = -(x * x + y * y);
        for i in 0..3 {
            for j in 0..3 {
                a[i][j] += row[i] * row[j];
            }
            b[i] += row[i] * rhs;
        }
    }
    let [d, e, f] = solve3(a, b)?;
    let (mut cx, mut cy) = (-0.5 * d, -0.5 * e);
    let mut r = (cx * cx + cy * cy - f).max(0.0).sqrt();
    for _ in 0..20 {
        let (mut jtj, mut jtr) = ([[0.0f64; 3]; 3], [0.0f64; 3]);
        for p in pts {
            let (dx, dy) = (p[0] - m[0] - cx, p[1] - m[1] - cy);
            let di = dx.hypot(dy).max(1e-12);
            let res = di - r;
            let j = [-dx / di, -dy / di, -1.0];
            for i in 0..3 {
                for k in 0..3 {
                    jtj[i][k] += j[i] * j[k];
                }
                jtr[i] += j[i] * res;
            }
        }
        let Some(step) = solve3(jtj, jtr) else { break };
        let (ncx, ncy, nr) = (cx - step[0], cy - step[1], r - step[2]);
        if !(ncx.is_finite() && ncy.is_finite() && nr.is_finite()) || nr <= 0.0 {
            break;
        }
        (cx, cy, r) = (ncx, ncy, nr);
        if step.iter().map(|s| s.abs()).fold(0.0, f64::max) < 1e-9 {
            break;
        }
    }
    (r.is_finite() && r > 0.0 && cx.is_finite() && cy.is_finite())
        .then_some(([cx + m[0], cy + m[1]], r))
}

/// `a x = b` by Gaussian elimination with partial pivoting; `None` when `a` is singular
/// (relative to its largest entry).
fn solve3(mut a: [[f64; 3]; 3], mut b: [f64; 3]) -> Option<[f64; 3]> {
    let big = a.iter().flatten().map(|v| v.abs()).fold(0.0, f64::max);
    if !(big.is_finite() && big > 0.0) {
        return None;
    }
    for col in 0..3 {
        let piv = (col..3).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[piv][col].abs() <= 1e-12 * big {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        for row in col + 1..3 {
            let f = a[row][col] / a[col][col];
            let pivot_row = a[col];
            for (v, p) in a[row].iter_mut().zip(pivot_row).skip(col) {
                *v -= f * p;
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0f64; 3];
    for row in (0..3).rev() {
        let s: f64 = (row + 1..3).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

fn rms(v: impl Iterator<Item = f64>) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v {
        s += x * x;
        n += 1;
    }
    (s / n.max(1) as f64).sqrt()
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let k = ((v.len() - 1) as f64 * q).round() as usize;
    let (_, x, _) = v.select_nth_unstable_by(k, f64::total_cmp);
    *x
}

/// The unit quaternion `[x, y, z, w]` of the rotation whose columns are `cols` (orthonormal,
/// right-handed), by Shepperd's method (the largest of the four candidates' denominators).
fn quaternion(cols: [[f32; 3]; 3]) -> [f32; 4] {
    let m = |r: usize, c: usize| cols[c][r] as f64;
    let tr = m(0, 0) + m(1, 1) + m(2, 2);
    let q = if tr > 0.0 {
        let s = 2.0 * (tr + 1.0).sqrt();
        [
            (m(2, 1) - m(1, 2)) / s,
            (m(0, 2) - m(2, 0)) / s,
            (m(1, 0) - m(0, 1)) / s,
            0.25 * s,
        ]
    } else if m(0, 0) > m(1, 1) && m(0, 0) > m(2, 2) {
        let s = 2.0 * (1.0 + m(0, 0) - m(1, 1) - m(2, 2)).sqrt();
        [
            0.25 * s,
            (m(0, 1) + m(1, 0)) / s,
            (m(0, 2) + m(2, 0)) / s,
            (m(2, 1) - m(1, 2)) / s,
        ]
    } else if m(1, 1) > m(2, 2) {
        let s = 2.0 * (1.0 + m(1, 1) - m(0, 0) - m(2, 2)).sqrt();
        [
            (m(0, 1) + m(1, 0)) / s,
            0.25 * s,
            (m(1, 2) + m(2, 1)) / s,
            (m(0, 2) - m(2, 0)) / s,
        ]
    } else {
        let s = 2.0 * (1.0 + m(2, 2) - m(0, 0) - m(1, 1)).sqrt();
        [
            (m(0, 2) + m(2, 0)) / s,
            (m(1, 2) + m(2, 1)) / s,
            0.25 * s,
            (m(1, 0) - m(0, 1)) / s,
        ]
    };
    let l = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    // w ≥ 0: one of the two quaternions of a rotation, always the same one.
    let sgn = if q[3] < 0.0 { -1.0 } else { 1.0 };
    q.map(|v| (sgn * v / l) as f32)
}

/// The rotation's columns (the box's axes) of the unit quaternion `[x, y, z, w]`.
fn rotation(q: [f32; 4]) -> [[f32; 3]; 3] {
    let [x, y, z, w] = q;
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y + z * w),
            2.0 * (x * z - y * w),
        ],
        [
            2.0 * (x * y - z * w),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z + x * w),
        ],
        [
            2.0 * (x * z + y * w),
            2.0 * (y * z - x * w),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

fn add(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn scale(a: [f32; 3], s: f32) -> [f32; 3] {
    a.map(|v| v * s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::SegmentKind;
    use proptest::prelude::*;

    /// A deterministic generator for the tests' noise.
    struct Lcg(u64);
    impl Lcg {
        fn unit(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
        fn gauss(&mut self) -> f64 {
            let (a, b) = (self.unit().max(1e-12), self.unit());
            (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
        }
    }

    /// A table seen by a camera `cam_h` above it, pitched down by `pitch_deg`, and the table's
    /// axes in the camera frame: right, forward, up.
    fn table(cam_h: f32, pitch_deg: f32) -> (Plane, [[f32; 3]; 3]) {
        let p = pitch_deg.to_radians();
        let up = [0.0, -p.cos(), -p.sin()];
        let fwd = [0.0, -p.sin(), p.cos()];
        (
            Plane::from_camera_height(cam_h, pitch_deg).unwrap(),
            [[1.0, 0.0, 0.0], fwd, up],
        )
    }

    /// Camera-frame point of table coordinates `(a, b, h)` (camera at `(0, 0, cam_h)`).
    fn at(axes: &[[f32; 3]; 3], cam_h: f32, t: [f64; 3]) -> [f32; 3] {
        let hh = t[2] as f32 - cam_h;
        [0, 1, 2].map(|k| t[0] as f32 * axes[0][k] + t[1] as f32 * axes[1][k] + hh * axes[2][k])
    }

    /// Points on the camera-facing surface of an upright box (`size` = along its yaw, across,
    /// height) or, with `radius`, a cylinder, standing at `(a, b)` on the table, about
    /// `spacing` apart, with Gaussian noise `sigma` along the viewing ray; points below
    /// `cut` above the table are dropped (the segments' height band).
    #[allow(clippy::too_many_arguments)]
    fn visible(
        cam_h: f32,
        pitch: f32,
        centre: [f64; 2],
        yaw: f64,
        size: [f64; 3],
        radius: Option<f64>,
        sigma: f64,
        seed: u64,
    ) -> (Vec<[f32; 3]>, Plane, [[f32; 3]; 3]) {
        let (plane, axes) = table(cam_h, pitch);
        let cam_t = [0.0, 0.0, cam_h as f64];
        let mut rng = Lcg(seed);
        let spacing = 0.003;
        let mut out = Vec::new();
        let mut keep = |p: [f64; 3], n: [f64; 3], rng: &mut Lcg| {
            let v = [cam_t[0] - p[0], cam_t[1] - p[1], cam_t[2] - p[2]];
            if v[0] * n[0] + v[1] * n[1] + v[2] * n[2] <= 1e-9 || p[2] < 0.012 {
                return;
            }
            let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            let e = sigma * rng.gauss();
            let q = [0, 1, 2].map(|k| p[k] - e * v[k] / l);
            out.push(at(&axes, cam_h, q));
        };
        let steps = |len: f64| ((len / spacing).ceil() as usize).max(2);
        let (c, s) = (yaw.cos(), yaw.sin());
        let h = size[2];
        match radius {
            Some(r) => {
                let na = steps(std::f64::consts::TAU * r);
                for i in 0..na {
                    let t = std::f64::consts::TAU * i as f64 / na as f64;
                    let (ct, st) = (t.cos(), t.sin());
                    for j in 0..=steps(h) {
                        let z = h * j as f64 / steps(h) as f64;
                        let p = [centre[0] + r * ct, centre[1] + r * st, z];
                        keep(p, [ct, st, 0.0], &mut rng);
                    }
                }
                for i in 0..=steps(2.0 * r) {
                    for j in 0..=steps(2.0 * r) {
                        let (x, y) = (
                            -r + 2.0 * r * i as f64 / steps(2.0 * r) as f64,
                            -r + 2.0 * r * j as f64 / steps(2.0 * r) as f64,
                        );
                        if x * x + y * y <= r * r {
                            keep([centre[0] + x, centre[1] + y, h], [0.0, 0.0, 1.0], &mut rng);
                        }
                    }
                }
            }
            None => {
                // Local (x, y, z) → table (a, b, h).
                let to = |x: f64, y: f64, z: f64| {
                    [centre[0] + c * x - s * y, centre[1] + s * x + c * y, z]
                };
                let [l, w, _] = size;
                let grid = |a: f64, b: f64| (steps(a), steps(b));
                // Four sides and the top, each with its outward normal.
                for (sx, sy) in [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] {
                    let along = if sx != 0.0 { w } else { l };
                    let (nu, nv) = grid(along, h);
                    for i in 0..=nu {
                        for j in 0..=nv {
                            let t = -0.5 + i as f64 / nu as f64;
                            let z = h * j as f64 / nv as f64;
                            let (x, y) = if sx != 0.0 {
                                (0.5 * l * sx, t * w)
                            } else {
                                (t * l, 0.5 * w * sy)
                            };
                            let n = [c * sx - s * sy, s * sx + c * sy, 0.0];
                            keep(to(x, y, z), n, &mut rng);
                        }
                    }
                }
                let (nu, nv) = grid(l, w);
                for i in 0..=nu {
                    for j in 0..=nv {
                        let (x, y) = (
                            l * (i as f64 / nu as f64 - 0.5),
                            w * (j as f64 / nv as f64 - 0.5),
                        );
                        keep(to(x, y, h), [0.0, 0.0, 1.0], &mut rng);
                    }
                }
            }
        }
        (out, plane, axes)
    }

    fn angle_between(a: [f32; 3], b: [f32; 3]) -> f32 {
        let l = (dot(a, a) * dot(b, b)).sqrt();
        (dot(a, b) / l).clamp(-1.0, 1.0).acos().to_degrees()
    }

    fn dist(a: [f32; 3], b: [f32; 3]) -> f32 {
        let d = sub(a, b);
        dot(d, d).sqrt()
    }

    /// [`a_box_is_completed_from_its_visible_faces`]'s check for one box of `size`.
    #[allow(clippy::too_many_arguments)]
    fn check_box(
        pitch: f32,
        cam_h: f32,
        yaw: f64,
        size: [f64; 3],
        a: f64,
        db: f64,
        seed: u64,
    ) -> Result<(), TestCaseError> {
        let [l, w, h] = size;
        let b = cam_h as f64 / (pitch as f64).to_radians().tan() + db - 0.3;
        let (pts, plane, axes) = visible(cam_h, pitch, [a, b], yaw, size, None, 0.0007, seed);
        let got = fit(&pts, &plane).unwrap();
        prop_assert_eq!(got.footprint, Footprint::Rectangle);
        let truth = at(&axes, cam_h, [a, b, 0.5 * h]);
        prop_assert!(dist(got.center_m, truth) < 0.006, "{got:?} vs {truth:?}");
        let [x, _, z] = got.axes();
        prop_assert!(angle_between(z, axes[2]) < 0.1);
        let major = add(
            scale(axes[0], yaw.cos() as f32),
            scale(axes[1], yaw.sin() as f32),
        );
        let yaw_err = angle_between(x, major).min(angle_between(x, scale(major, -1.0)));
        // Issue 28's contract: yaw within 5° (mod 180°). 2° flaked on a small box
        // (8.4 × 3.7 cm) seen at 20° pitch: 2.15° (the case is kept in
        // proptest-regressions).
        prop_assert!(yaw_err < 5.0, "yaw off by {yaw_err}°: {got:?}");
        for (g, t) in got.size_m.iter().zip([l, w, h]) {
            prop_assert!(
                (*g as f64 - t).abs() < 0.05 * t + 0.003,
                "{got:?} vs {l} {w} {h}"
            );
        }
        Ok(())
    }

    /// A CI run's case (2026-12-25): the box faces the camera square, so its top's grid rows
    /// were as long as a multiple of the fit's stride, and the stride dropped the far edge's
    /// points in every row: the box came out 1 cm short and its centre 6.03 mm off.
    #[test]
    fn a_box_on_a_grid_aliasing_with_the_stride_keeps_its_far_edge() {
        let (l, ratio, h) = (0.1925210019454308, 0.7630597321765756, 0.23659355092663562);
        check_box(
            54.470158,
            0.4,
            0.0,
            [l, l * ratio, h],
            0.0,
            0.264540596497696,
            9,
        )
        .unwrap();
    }

    /// The hull's share of the smallest rectangle: the oracle is each shape's area over its
    /// bounding rectangle's, by hand.
    #[test]
    fn hull_over_rect_of_a_rectangle_a_disc_and_a_triangle() {
        let (c, s) = (0.4f64.cos(), 0.4f64.sin());
        let rect: Vec<[f64; 2]> = (0..=30)
            .flat_map(|i| (0..=10).map(move |j| (i as f64 * 0.01, j as f64 * 0.01)))
            .map(|(x, y)| [c * x - s * y + 1.0, s * x + c * y - 2.0])
            .collect();
        assert!((hull_over_rect(&rect).unwrap() - 1.0).abs() < 1e-6);
        let disc: Vec<[f64; 2]> = (0..720)
            .map(|k| (k as f64).to_radians() * 0.5)
            .map(|t| [0.1 * t.cos(), 0.1 * t.sin()])
            .collect();
        let v = hull_over_rect(&disc).unwrap();
        assert!((v - std::f64::consts::FRAC_PI_4).abs() < 1e-3, "{v}");
        // Half a disc: its hull is half the disc, its rectangle half the square.
        let half: Vec<[f64; 2]> = disc.iter().copied().filter(|p| p[1] >= 0.0).collect();
        let v = hull_over_rect(&half).unwrap();
        assert!((v - std::f64::consts::FRAC_PI_4).abs() < 1e-3, "{v}");
        let tri = [[0.0, 0.0], [0.3, 0.0], [0.0, 0.1], [0.05, 0.02]];
        assert!((hull_over_rect(&tri).unwrap() - 0.5).abs() < 1e-6);
        assert_eq!(hull_over_rect(&[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]), None);
    }

    /// The CI run's cylinder (2026-12-25): 11.8 cm wide, 6 cm high, the camera 0.4 m up at
    /// 73.8° pitch, so its wall shows a thin band; round from its top's outline, at several
    /// distances and noise draws. A flat square box seen from the same place stays a
    /// rectangle (its hull fills 2/π of the circle through its corners).
    #[test]
    fn a_short_wide_cylinder_seen_almost_from_above_is_round() {
        let (pitch, cam_h, r, h) = (73.8f32, 0.4f32, 0.059, 0.06);
        for db in [0.2, 0.3, 0.4, 0.5] {
            for seed in 0..8 {
                let b = cam_h as f64 / (pitch as f64).to_radians().tan() + db - 0.3;
                let (pts, plane, axes) = visible(
                    cam_h,
                    pitch,
                    [0.0, b],
                    0.0,
                    [0.0, 0.0, h],
                    Some(r),
                    0.0007,
                    seed,
                );
                let got = fit(&pts, &plane).unwrap();
                assert_eq!(
                    got.footprint,
                    Footprint::Circle,
                    "db {db} seed {seed}: {got:?}"
                );
                let truth = at(&axes, cam_h, [0.0, b, 0.5 * h]);
                assert!(dist(got.center_m, truth) < 0.004, "{got:?} vs {truth:?}");
                assert!((got.size_m[0] as f64 - 2.0 * r).abs() < 0.1 * r, "{got:?}");
                let (pts, plane, _) = visible(
                    cam_h,
                    pitch,
                    [0.0, b],
                    0.4,
                    [0.12, 0.12, h],
                    None,
                    0.0007,
                    seed,
                );
                let got = fit(&pts, &plane).unwrap();
                assert_eq!(
                    got.footprint,
                    Footprint::Rectangle,
                    "db {db} seed {seed}: {got:?}"
                );
            }
        }
    }

    /// Akl–Toussaint's filter keeps every vertex of the hull: the hull of what it keeps is
    /// the hull of all the points (the oracle: the hull of all of them).
    #[test]
    fn outer_points_keep_the_hull() {
        let mut rng = Lcg(7);
        for n in [1usize, 2, 3, 5, 20, 200, 2000] {
            for _ in 0..20 {
                let mut pts: Vec<[f64; 2]> = (0..n)
                    .map(|_| [rng.unit() * 0.3 - 0.1, (rng.unit() * 4.0).round() * 0.05])
                    .collect();
                pts.extend((0..n).map(|_| [rng.gauss() * 0.05, rng.gauss() * 0.02]));
                let kept = outer_points(&pts);
                assert!(kept.len() <= pts.len());
                assert_eq!(hull(&kept), hull(&pts), "{n} points");
            }
        }
        // A filled square keeps only a band along its outline.
        let grid: Vec<[f64; 2]> = (0..100)
            .flat_map(|i| (0..100).map(move |j| [i as f64 * 0.003, j as f64 * 0.003]))
            .collect();
        let kept = outer_points(&grid);
        assert!(kept.len() < 500, "{} of 10000 kept", kept.len());
        assert_eq!(hull(&kept), hull(&grid));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        /// A box seen from any pitch and yaw: centre, yaw (mod 180°), sizes and the upright
        /// axis recovered from its visible faces only.
        #[test]
        fn a_box_is_completed_from_its_visible_faces(
            pitch in 20.0f32..75.0, cam_h in 0.4f32..0.9, yaw in 0.0f64..std::f64::consts::PI,
            l in 0.08f64..0.25, ratio in 0.3f64..0.8, h in 0.05f64..0.25,
            a in -0.1f64..0.1, db in 0.2f64..0.5, seed in 0u64..1000,
        ) {
            check_box(pitch, cam_h, yaw, [l, l * ratio, h], a, db, seed)?;
        }

        /// A cylinder: a circle, centred on its axis, its diameter, from the visible arc, or
        /// seen almost from above, from its top's outline (CI, 2026-12-25: pitch 73.8°,
        /// camera 0.4 m high, r 5.9 cm, h 6 cm had come out a rectangle; the case is kept
        /// below).
        #[test]
        fn a_cylinder_is_completed_from_its_visible_arc(
            pitch in 20.0f32..80.0, cam_h in 0.4f32..0.9, r in 0.03f64..0.08,
            h in 0.06f64..0.2, a in -0.1f64..0.1, db in 0.2f64..0.5, seed in 0u64..1000,
        ) {
            let b = cam_h as f64 / (pitch as f64).to_radians().tan() + db - 0.3;
            let (pts, plane, axes) =
                visible(cam_h, pitch, [a, b], 0.0, [0.0, 0.0, h], Some(r), 0.0007, seed);
            let got = fit(&pts, &plane).unwrap();
            prop_assert_eq!(got.footprint, Footprint::Circle, "{:?}", got);
            let truth = at(&axes, cam_h, [a, b, 0.5 * h]);
            prop_assert!(dist(got.center_m, truth) < 0.004, "{got:?} vs {truth:?}");
            for (g, t) in got.size_m.iter().zip([2.0 * r, 2.0 * r, h]) {
                prop_assert!((*g as f64 - t).abs() < 0.05 * t, "{got:?} vs r {r} h {h}");
            }
        }

        /// Rotating calipers give the minimum area that a brute-force search over angles
        /// (every 0.01°) finds, to within that search's own resolution.
        #[test]
        fn min_area_rect_matches_the_brute_force_oracle(
            pts in proptest::collection::vec((-1.0f64..1.0, -1.0f64..1.0), 3..40),
        ) {
            let pts: Vec<[f64; 2]> = pts.into_iter().map(|(x, y)| [x, y]).collect();
            let Some(r) = rect_of_hull(&hull(&pts)) else {
                return Ok(());
            };
            let brute = (0..9000)
                .map(|k| {
                    let t = (k as f64 * 0.01).to_radians();
                    Rect::bounding(&pts, [t.cos(), t.sin()]).area()
                })
                .fold(f64::MAX, f64::min);
            prop_assert!(r.area() <= brute + 1e-6, "{} > {brute}", r.area());
            // The search's resolution: a rectangle turned by δ = 0.01° from the best grows
            // by at most about diam² · δ, which for a sliver exceeds any relative bound.
            let diam2 = pts
                .iter()
                .flat_map(|p| pts.iter().map(move |q| (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)))
                .fold(0.0f64, f64::max);
            let slack = diam2 * 0.01f64.to_radians();
            prop_assert!(r.area() >= brute - slack - 1e-9, "{} < {brute} - {slack}", r.area());
            for p in &pts {
                let d = [p[0] - r.centre[0], p[1] - r.centre[1]];
                let along = (d[0] * r.axis[0] + d[1] * r.axis[1]).abs();
                let across = (-d[0] * r.axis[1] + d[1] * r.axis[0]).abs();
                // The hull is taken in f32: within its rounding (about 1e-7 m here).
                prop_assert!(along <= 0.5 * r.size[0] + 1e-6 && across <= 0.5 * r.size[1] + 1e-6);
            }
        }

        /// The quaternion of a rotation gives the rotation back.
        #[test]
        fn quaternion_round_trips(yaw in -3.2f32..3.2, pitch in -1.5f32..1.5, roll in -3.2f32..3.2) {
            let (n, _) = {
                let (sp, cp) = pitch.sin_cos();
                let (sr, cr) = roll.sin_cos();
                ([cp * sr, -cp * cr, -sp], ())
            };
            let [e1, e2] = plane_frame(n);
            let x = add(scale(e1, yaw.cos()), scale(e2, yaw.sin()));
            let cols = [x, cross(n, x), n];
            let back = rotation(quaternion(cols));
            for k in 0..3 {
                prop_assert!(dist(back[k], cols[k]) < 1e-5, "{back:?} vs {cols:?}");
            }
        }
    }

    #[test]
    fn circle_fit_recovers_a_quarter_arc() {
        let pts: Vec<[f64; 2]> = (0..50)
            .map(|k| {
                let t = 1.0 + 1.6 * k as f64 / 49.0;
                [0.3 + 0.04 * t.cos(), -0.2 + 0.04 * t.sin()]
            })
            .collect();
        let (c, r) = fit_circle(&pts).unwrap();
        assert!((c[0] - 0.3).abs() < 1e-6 && (c[1] + 0.2).abs() < 1e-6 && (r - 0.04).abs() < 1e-6);
        // Collinear points determine no circle.
        let line: Vec<[f64; 2]> = (0..10).map(|k| [k as f64, 2.0 * k as f64]).collect();
        assert!(fit_circle(&line).is_none_or(|(_, r)| r > 1e3));
    }

    #[test]
    fn three_points_are_too_few() {
        let (plane, _) = table(0.6, 45.0);
        let pts = [[0.0, 0.0, 0.8], [0.01, 0.0, 0.8], [0.0, 0.01, 0.8]];
        assert_eq!(
            fit(&pts, &plane),
            Err(Box3dError::TooFewPoints {
                found: 3,
                need: MIN_POINTS
            })
        );
        assert!(fit(&[], &plane).is_err());
    }

    #[test]
    fn missing_and_nan_depth_are_skipped() {
        let (pts, plane, _) = visible(0.6, 45.0, [0.0, 0.6], 0.3, [0.12, 0.08, 0.1], None, 0.0, 1);
        let clean = fit(&pts, &plane).unwrap();
        let mut dirty = pts.clone();
        for k in (0..dirty.len()).step_by(7) {
            dirty.insert(k, [f32::NAN, 0.0, f32::INFINITY]);
        }
        assert_eq!(fit(&dirty, &plane), Ok(clean));
        let nan = vec![[f32::NAN; 3]; 100];
        assert_eq!(
            fit(&nan, &plane),
            Err(Box3dError::TooFewPoints {
                found: 0,
                need: MIN_POINTS
            })
        );
        let bad = Plane {
            coeffs: [0.0, f32::NAN, -1.0, 0.5],
        };
        assert!(matches!(fit(&pts, &bad), Err(Box3dError::BadPlane(_))));
        let unnormalised = Plane {
            coeffs: [0.0, -2.0, 0.0, 0.5],
        };
        assert!(matches!(
            fit(&pts, &unnormalised),
            Err(Box3dError::BadPlane(_))
        ));
    }

    /// A perfectly flat object (a sheet on the table): a valid box of height 0 with its
    /// footprint, marked flat.
    #[test]
    fn a_flat_object_gives_a_flat_box() {
        let (plane, axes) = table(0.6, 45.0);
        let mut pts = Vec::new();
        for i in 0..40 {
            for j in 0..30 {
                let (a, b) = (-0.1 + 0.2 * i as f64 / 39.0, 0.5 + 0.15 * j as f64 / 29.0);
                pts.push(at(&axes, 0.6, [a, b, 0.0]));
            }
        }
        let got = fit(&pts, &plane).unwrap();
        assert_eq!(got.caveat, Some(Caveat::Flat));
        assert!(got.size_m[2] < 1e-4, "{got:?}");
        assert!((got.size_m[0] - 0.2).abs() < 1e-3 && (got.size_m[1] - 0.15).abs() < 1e-3);
        assert!(got
            .center_m
            .iter()
            .chain(&got.orientation_xyzw)
            .all(|v| v.is_finite()));
        let truth = at(&axes, 0.6, [0.0, 0.575, 0.0]);
        assert!(dist(got.center_m, truth) < 1e-3, "{got:?}");
        // Points below the plane (noise under a flat sheet) are flat too, never negative.
        let below: Vec<[f32; 3]> = pts
            .iter()
            .map(|p| add(*p, scale(axes[2], -0.002)))
            .collect();
        let got = fit(&below, &plane).unwrap();
        assert_eq!((got.caveat, got.size_m[2]), (Some(Caveat::Flat), 0.0));
    }

    /// Points on one line of the plane (a thin wire seen end on): no footprint, an error.
    #[test]
    fn collinear_points_have_no_footprint() {
        let (plane, axes) = table(0.6, 45.0);
        let pts: Vec<[f32; 3]> = (0..20)
            .map(|k| at(&axes, 0.6, [0.01 * k as f64, 0.6, 0.05]))
            .collect();
        assert_eq!(fit(&pts, &plane), Err(Box3dError::NoFootprint(20)));
    }

    /// An object wider than the frame: its segment touches the image border, and its box
    /// (of what is in view) says so.
    #[test]
    fn an_object_cut_by_the_border_is_marked() {
        let cam = Camera::new(100.0, 100.0, 31.5, 23.5).unwrap();
        let (plane, axes) = table(0.6, 45.0);
        let (w, h) = (64usize, 48usize);
        // Depth of a raised slab 5 cm above the table, wider than the view.
        let lifted = Plane::new([
            plane.coeffs[0],
            plane.coeffs[1],
            plane.coeffs[2],
            plane.coeffs[3] - 0.05,
        ])
        .unwrap();
        let n = [lifted.coeffs[0], lifted.coeffs[1], lifted.coeffs[2]];
        let mut data = vec![0.0f32; w * h];
        for (i, z) in data.iter_mut().enumerate() {
            let ray = cam.backproject((i % w) as f32, (i / w) as f32, 1.0);
            *z = -lifted.coeffs[3] / dot(n, ray);
        }
        let depth = Depth {
            width: w,
            height: h,
            data,
        };
        let seg = Segment {
            id: 0,
            kind: SegmentKind::Component,
            support: 0,
            bbox: BBox::new(0.0, 10.0, w as f32, 40.0),
            mask_origin: (0, 10),
            mask_width: w,
            mask: vec![true; w * 30],
            pixels: w * 30,
            centroid_m: [0.0; 3],
            height_above_support_m: 0.05,
            extent_m: [0.0; 3],
            mean_depth_m: 0.8,
            valid_fraction: 1.0,
        };
        let got = of_segment(&seg, &depth, &cam, 1, &plane).unwrap();
        assert_eq!(got.caveat, Some(Caveat::CutByBorder));
        assert!((got.size_m[2] - 0.05).abs() < 1e-3, "{got:?}");
        let _ = axes;
        // Inside the frame, no caveat; on a grid of step 2, a quarter of the points.
        let inner = Segment {
            bbox: BBox::new(10.0, 10.0, 50.0, 40.0),
            mask_origin: (10, 10),
            mask_width: 40,
            mask: vec![true; 40 * 30],
            pixels: 1200,
            ..seg
        };
        assert_eq!(segment_points(&inner, &depth, &cam, 2).len(), 20 * 15);
        assert_eq!(
            of_segment(&inner, &depth, &cam, 2, &plane).unwrap().caveat,
            None
        );
        // Missing depth everywhere: an error, not a panic.
        let empty = Depth {
            width: w,
            height: h,
            data: vec![0.0; w * h],
        };
        assert!(matches!(
            of_segment(&inner, &empty, &cam, 1, &plane),
            Err(Box3dError::TooFewPoints { found: 0, .. })
        ));
    }

    #[test]
    fn corners_are_on_the_plane_and_at_the_top() {
        let (pts, plane, _) = visible(0.6, 40.0, [0.02, 0.7], 0.5, [0.2, 0.1, 0.12], None, 0.0, 3);
        let b = fit(&pts, &plane).unwrap();
        let c = b.corners();
        for (k, p) in c.iter().enumerate() {
            let want = if k < 4 { 0.0 } else { b.size_m[2] };
            assert!(
                (plane.height(*p) - want).abs() < 1e-4,
                "{k}: {}",
                plane.height(*p)
            );
        }
        for (i, j) in Box3d::EDGES {
            let l = dist(c[i], c[j]);
            assert!(
                b.size_m.iter().any(|s| (s - l).abs() < 1e-4),
                "edge {i}-{j}: {l}"
            );
        }
    }
}
