//! Support surfaces: the dominant roughly horizontal planes that objects stand on (table,
//! floor, shelf), each with the image footprint of its inliers and their convex hull on the
//! plane, so that "above this surface" can mean "inside its hull" (PCL's polygonal prism).
//!
//! Planes come from sequential RANSAC ([`crate::prior::plane::fit_ransac`] on the depth map,
//! the previous planes' inliers removed), or are the caller's plane, used as given.

use crate::geometry::{BBox, Camera, Plane};
use crate::prior::plane::{fit_ransac, RansacParams};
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
}

impl Default for SupportParams {
    /// Two planes (table and floor, say); a 1.5 cm inlier band, as Kinect noise at 1.2 m is
    /// about 4 mm; a second plane must hold 5 % of the frame.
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
        let axes = plane_axes(&plane);
        let step = p.step.max(1);
        let mut pts2 = Vec::new();
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0usize, 0usize);
        for y in (0..cloud.height).step_by(step) {
            for x in (0..cloud.width).step_by(step) {
                let Some(pt) = cloud.points[y * cloud.width + x] else {
                    continue;
                };
                if plane.height(pt).abs() <= p.inlier_dist_m {
                    pts2.push(project(&axes, pt));
                    x0 = x0.min(x);
                    y0 = y0.min(y);
                    x1 = x1.max(x + 1);
                    y1 = y1.max(y + 1);
                }
            }
        }
        let footprint = if pts2.is_empty() {
            BBox::default()
        } else {
            BBox::new(x0 as f32, y0 as f32, x1 as f32, y1 as f32)
        };
        let inliers = pts2.len();
        let hull = if inliers >= 3 {
            convex_hull(pts2)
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
        (0..n).all(|i| {
            let a = self.hull[i];
            let b = self.hull[(i + 1) % n];
            let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
            let len = (ex * ex + ey * ey).sqrt();
            if len < 1e-9 {
                return true;
            }
            let cross = ex * (q[1] - a[1]) - ey * (q[0] - a[0]);
            cross / len >= -self.margin_m
        })
    }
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

/// Andrew's monotone chain, counter-clockwise, collinear points dropped.
fn convex_hull(mut pts: Vec<[f32; 2]>) -> Vec<[f32; 2]> {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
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

/// The support planes of a frame: the caller's plane alone when given (measured on the
/// cloud for its footprint), else up to `max_planes` RANSAC planes, largest first. Empty when
/// no roughly horizontal plane holds enough of the frame.
pub fn find_support_planes(
    depth: &Depth,
    camera: &Camera,
    cloud: &PointCloud,
    given: Option<Plane>,
    p: &SupportParams,
) -> Vec<SupportPlane> {
    if let Some(plane) = given {
        return vec![SupportPlane::measure(plane, true, cloud, p)];
    }
    let valid = depth.data.iter().filter(|&&z| z > 0.0).count();
    let mut rest = depth.clone();
    let mut planes: Vec<SupportPlane> = Vec::new();
    for k in 0..p.max_planes {
        let Ok(fit) = fit_ransac(&rest, camera, &p.ransac) else {
            break;
        };
        let sp = SupportPlane::measure(fit.plane, false, cloud, p);
        let step = p.step.max(1);
        let needed = p.min_frame_fraction * valid as f32 / (step * step) as f32;
        if k > 0 && (sp.inliers as f32) < needed {
            break;
        }
        // A later plane nearly parallel to an earlier one and at most `max_raise_m` above it
        // is the earlier surface's objects' tops (a table's boxes), not a new support.
        let raised = planes.iter().any(|q| {
            let (a, b) = (q.plane.coeffs, fit.plane.coeffs);
            let cos = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
            let above = a[3] - b[3];
            cos >= p.parallel_cos && above > 0.0 && above <= p.max_raise_m
        });
        // Nor is a plane most of whose inliers stand on an earlier surface (inside its hull,
        // at most `max_raise_m` above it): a tilted plane through box tops and the wall's foot.
        let on_earlier = {
            let (mut n, mut standing) = (0usize, 0usize);
            for y in (0..cloud.height).step_by(step) {
                for x in (0..cloud.width).step_by(step) {
                    let Some(pt) = cloud.points[y * cloud.width + x] else {
                        continue;
                    };
                    if fit.plane.height(pt).abs() > p.inlier_dist_m {
                        continue;
                    }
                    n += 1;
                    standing += planes.iter().any(|q| {
                        let h = q.plane.height(pt);
                        h > p.inlier_dist_m && h <= p.max_raise_m && q.contains(pt)
                    }) as usize;
                }
            }
            2 * standing > n
        };
        if raised || on_earlier {
            break;
        }
        // Remove this plane's inliers before looking for the next.
        for (i, z) in rest.data.iter_mut().enumerate() {
            if let Some(pt) = cloud.points[i] {
                if fit.plane.height(pt).abs() <= p.inlier_dist_m {
                    *z = 0.0;
                }
            }
        }
        planes.push(sp);
    }
    planes
}

#[cfg(test)]
mod tests {
    use super::*;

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

    #[test]
    fn the_table_is_found_and_contains_its_points_but_not_the_wall_beyond() {
        let (depth, cam, truth) = crate::prior::plane::tests::table_scene(40.0, 0.6, true);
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

    #[test]
    fn a_given_plane_is_used_as_given() {
        let (depth, cam, truth) = crate::prior::plane::tests::table_scene(40.0, 0.6, false);
        let cloud = PointCloud::new(&depth, &cam);
        let given = Plane::new([0.0, -1.0, 0.0, 0.3]).unwrap();
        let planes =
            find_support_planes(&depth, &cam, &cloud, Some(given), &SupportParams::default());
        assert_eq!(planes.len(), 1);
        assert!(planes[0].given);
        assert_eq!(planes[0].plane, given);
        assert_ne!(planes[0].plane, truth);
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
