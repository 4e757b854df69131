//! Object segments: the points in a height band above a support surface and inside its hull,
//! grouped into connected components on the pixel grid (the organised connected components of
//! Trevor et al., 2013, with a depth comparator), then split where the surface creases (the
//! normal turns sharply) into parts, and offered as hypotheses: each component, its parts,
//! and the unions of adjacent parts (a box's front and top faces form one object).
//!
//! Every hypothesis carries its mask, its box, and its 3D measurements on the support surface.

use crate::geometry::BBox;

use super::grouping::{divided_groups, partition, GroupingModel, PatchGraph, PatchPair, N_REL};
use super::support::{project, SupportPlane};
use super::{normals_where, NormalParams, PointCloud};

/// Settings of [`segment`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SegmentParams {
    /// Points at least this high above their support are object points, metres (lower ones
    /// are the surface itself, within its noise).
    pub min_height_m: f32,
    /// Points higher than this above every support are not objects on it, metres.
    pub max_height_m: f32,
    /// A component whose top comes within this of `max_height_m` is dropped, metres.
    pub ceiling_margin_m: f32,
    /// Neighbouring pixels whose depths differ by more than this fraction of the nearer one
    /// are not connected (a depth jump).
    pub depth_jump: f32,
    /// A pixel whose normals `crease_step_px` to either side (horizontally or vertically)
    /// differ by more than this angle lies on a crease, degrees.
    pub crease_deg: f32,
    /// Offset of the crease test, pixels.
    pub crease_step_px: usize,
    /// A pixel whose normals one pixel to either side (horizontally or vertically) turn
    /// *inward* (a valley, where one object meets another or the surface it leans on) by
    /// more than this angle lies on a concave crease, degrees. The components cut at
    /// concave creases only are the convex pieces ([`SegmentKind::Convex`]), as LCCP groups
    /// patches (Stein et al., 2014). The pixel is an analysis pixel ([`super::grid_step`]),
    /// so the test covers about the same millimetres with any lens at a given distance; at
    /// other distances it does not (issue 26, item 4, open).
    pub concave_deg: f32,
    /// Fewest pixels of a component at 640×480 (scaled with the image area).
    pub min_pixels: usize,
    /// Fewest pixels of a part (a piece between creases) at 640×480.
    pub min_part_pixels: usize,
    /// Occlusion merges: two components whose tops differ in height by at most this, metres,
    pub merge_height_m: f32,
    /// whose mean depths differ by at most this, metres,
    pub merge_depth_m: f32,
    /// and whose boxes are at most this far apart at their depth, metres, are also offered
    /// as one object (the two pieces of a box seen either side of a nearer one).
    pub merge_gap_m: f32,
    /// Most hypotheses per frame: a bound on the work a pathological frame can cause (a
    /// frame of noise, hundreds of objects), not a budget that ordinary scenes reach. Every
    /// component (a whole-object hypothesis) comes before any part, merge or half; within
    /// each kind the larger in square metres come first ([`Segment::area_m2`]), so a far
    /// object is not dropped before a near one for covering fewer pixels.
    pub max_segments: usize,
    /// Two hypotheses whose boxes overlap by more than this IoU are one (the first kept).
    pub dedup_iou: f32,
    /// A component whose larger extent on its support exceeds this, metres, is also offered
    /// as its two halves, cut across the footprint's principal axis at the median (touching
    /// objects that neither a depth jump nor a crease separates). Infinite by default: the
    /// detector sets it from its models' size priors, to what is too large for any of them.
    pub split_above_m: f32,
    /// Normals for the crease test.
    pub normals: NormalParams,
    /// The learned grouping of patches into objects ([`super::grouping`]): with a model, each
    /// component that it divides is also offered as its groups ([`SegmentKind::Group`]).
    /// `None` by default; the detector sets the shipped `models/grouping.json`.
    pub grouping: Option<GroupingModel>,
    /// Neighbouring pixels whose grey (the analysis block's mean, 0–255) differs by more
    /// than this are in different patches; without an image only the geometry cuts. At 10
    /// the groups that the masks' truth would form reach recall@0.5 0.941 on the 40 dense
    /// synthetic frames, at 20 0.921, without this cut 0.852 (`eval --proposals
    /// --grouping-oracle`).
    pub patch_grey_step: f32,
    /// Neighbouring pixels whose chroma ([`super::chromaticity`], the analysis block's mean
    /// colour) differs by more than this are in different patches; without a colour image
    /// only the geometry and the grey cut. With the chroma relations and a grouping trained
    /// with them, recall@0.5 on the 40 dense synthetic frames was 0.913 at 0.04, 0.910 at
    /// 0.06 and 0.1, and 0.904 without the cut (0.887 with neither); the masks' own grouping
    /// of the patches 0.935, 0.936, 0.935 and 0.932 (`eval --proposals [--grouping-oracle]`,
    /// session 25).
    pub patch_chroma_step: f32,
    /// Neighbouring pixels whose depths differ by more than this fraction of the nearer are
    /// in different patches (half the segmentation's jump: 0.941 against 0.938 at 3 %).
    pub patch_depth_jump: f32,
    /// Also offer, as one [`SegmentKind::Merge`], a learned group and another group or a
    /// whole component that look like the visible sides of one object behind a nearer one (a tin behind a tube;
    /// `occluded_pairs`). On by default: on the 40 dense synthetic frames recall@0.5 went
    /// from 0.917 to 0.923 with it, on 40 others (seed 7) from 0.891 to 0.897, at 0.4–0.5
    /// more hypotheses per frame (`docs/accuracy.md`, session 30).
    pub join_occluded: bool,
}

/// The default [`SegmentParams::max_segments`]: 400 hypotheses. Until session 14 the cap was
/// 15, ranked by pixel count, and it hid a third of the objects of frames with about 15 of
/// them (issue 26). mosd-learn's frames have 9.2 hypotheses on average and the dense
/// synthetic table tops of 10–25 objects 38.8, 2.3 per object (`eval --proposals`,
/// `docs/accuracy.md`), far below it;
/// `tests/it/scene.rs` checks that 225 blocks on a table are offered and a frame of noise
/// stays bounded.
pub const MAX_SEGMENTS: usize = 400;

impl SegmentParams {
    /// Fewest pixels of a component (or a group) in an image of `n` analysed pixels:
    /// [`SegmentParams::min_pixels`] scaled with the image area, at least 8.
    pub fn min_component_pixels(&self, n: usize) -> usize {
        let scale = (n as f32 / (640.0 * 480.0)).min(1.0);
        ((self.min_pixels as f32 * scale).round() as usize).max(8)
    }
}

impl Default for SegmentParams {
    /// The height band 1.2–50 cm and the 3 % depth jump of the plain segmentation measured on
    /// real frames (`../shared/DESIGN.md`); creases at 35° over ±3 pixels.
    fn default() -> Self {
        SegmentParams {
            min_height_m: 0.012,
            max_height_m: 0.5,
            ceiling_margin_m: 0.03,
            depth_jump: 0.03,
            crease_deg: 35.0,
            crease_step_px: 3,
            concave_deg: 20.0,
            min_pixels: 150,
            min_part_pixels: 80,
            max_segments: MAX_SEGMENTS,
            dedup_iou: 0.9,
            merge_height_m: 0.03,
            merge_depth_m: 0.08,
            merge_gap_m: 0.15,
            split_above_m: f32::INFINITY,
            normals: NormalParams::default(),
            grouping: None,
            patch_grey_step: 10.0,
            patch_chroma_step: 0.04,
            patch_depth_jump: 0.015,
            join_occluded: true,
        }
    }
}

/// How a hypothesis was formed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SegmentKind {
    /// A connected component of the points above a support (cut at depth jumps only).
    Component,
    /// A piece of a component between creases.
    Part,
    /// The union of two adjacent parts of one component.
    Merge,
    /// A piece of a component between concave creases only: the pieces are convex, as a
    /// box with its faces or a cylinder with its top, and meet where one object touches,
    /// leans on or stands on another.
    Convex,
    /// One half of a component too large for any class ([`SegmentParams::split_above_m`]).
    Split,
    /// A group of a component's patches that the learned grouping joins
    /// ([`SegmentParams::grouping`]).
    Group,
}

impl SegmentKind {
    /// Stable name: `component`, `part`, `merge`, `convex`, `split`, `group`.
    pub fn name(self) -> &'static str {
        match self {
            SegmentKind::Component => "component",
            SegmentKind::Part => "part",
            SegmentKind::Merge => "merge",
            SegmentKind::Convex => "convex",
            SegmentKind::Split => "split",
            SegmentKind::Group => "group",
        }
    }
}

/// One object hypothesis.
#[derive(Clone, Debug, PartialEq)]
pub struct Segment {
    /// Index in the frame's list, from 0.
    pub id: usize,
    /// How it was formed.
    pub kind: SegmentKind,
    /// Index of its support surface in the frame's list.
    pub support: usize,
    /// Its box, pixels (the mask's bounds).
    pub bbox: BBox,
    /// Left column and top row of `mask` in the image.
    pub mask_origin: (usize, usize),
    /// Mask columns (= the box's width in pixels).
    pub mask_width: usize,
    /// Row-major mask over the box: true where the pixel belongs to the segment.
    pub mask: Vec<bool>,
    /// Pixels in the mask.
    pub pixels: usize,
    /// Mean 3D point, camera frame, metres.
    pub centroid_m: [f32; 3],
    /// Height of its top above the support (98th percentile of its points), metres.
    pub height_above_support_m: f32,
    /// Width and length on the support (its points' 2–98 % spread along their principal axes
    /// on the plane, the larger first) and height, metres. The camera sees the near side
    /// only, so the length is a lower bound.
    pub extent_m: [f32; 3],
    /// Mean depth of its points, metres.
    pub mean_depth_m: f32,
    /// Fraction of its box's pixels with valid depth.
    pub valid_fraction: f32,
}

impl Segment {
    /// The area its pixels cover at its mean depth, square metres (each pixel `z / f` metres
    /// across for a focal length `f`): what ranks hypotheses against the bound of
    /// [`SegmentParams::max_segments`], so that distance does not decide which are kept.
    pub fn area_m2(&self, focal_px: f32) -> f32 {
        let s = self.mean_depth_m / focal_px.max(1e-3);
        self.pixels as f32 * s * s
    }

    /// How many image pixels belong to both `self` and `other` (their masks' overlap).
    pub fn shared_pixels(&self, other: &Segment) -> usize {
        let (ax, ay) = self.mask_origin;
        let (bx, by) = other.mask_origin;
        let rows = |s: &Segment| s.mask.len() / s.mask_width.max(1);
        let (x0, y0) = (ax.max(bx), ay.max(by));
        let x1 = (ax + self.mask_width).min(bx + other.mask_width);
        let y1 = (ay + rows(self)).min(by + rows(other));
        if x0 >= x1 {
            return 0;
        }
        // Row slices of both masks over the boxes' intersection: this runs for every pair of
        // nested segments in a frame (`detect::pieces`), so no per-pixel bounds arithmetic.
        fn row(s: &Segment, y: usize, x0: usize, x1: usize) -> &[bool] {
            let (ox, oy) = s.mask_origin;
            let start = (y - oy) * s.mask_width + (x0 - ox);
            &s.mask[start..start + (x1 - x0)]
        }
        (y0..y1)
            .map(|y| {
                row(self, y, x0, x1)
                    .iter()
                    .zip(row(other, y, x0, x1))
                    .filter(|(a, b)| **a && **b)
                    .count()
            })
            .sum()
    }

    /// Whether image pixel `(x, y)` belongs to the segment.
    pub fn contains_pixel(&self, x: usize, y: usize) -> bool {
        let (ox, oy) = self.mask_origin;
        if x < ox || y < oy || x >= ox + self.mask_width {
            return false;
        }
        self.mask
            .get((y - oy) * self.mask_width + (x - ox))
            .copied()
            .unwrap_or(false)
    }
}

/// Disjoint-set forest over pixel indices, with path halving.
struct UnionFind(Vec<u32>);

impl UnionFind {
    fn new(n: usize) -> Self {
        UnionFind((0..n as u32).collect())
    }
    fn find(&mut self, mut a: u32) -> u32 {
        while self.0[a as usize] != a {
            let p = self.0[self.0[a as usize] as usize];
            self.0[a as usize] = p;
            a = p;
        }
        a
    }
    fn union(&mut self, a: u32, b: u32) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            let (lo, hi) = (ra.min(rb), ra.max(rb));
            self.0[hi as usize] = lo;
        }
    }
}

const NONE: u32 = u32::MAX;

/// Label the connected components of the pixels where `on` holds, 4-connected through pairs
/// that `link` accepts; components below `min` pixels get [`NONE`]. Labels are 0.. in
/// raster order of their first pixel.
fn components(
    w: usize,
    h: usize,
    on: &[bool],
    link: impl Fn(usize, usize) -> bool,
    min: usize,
) -> (Vec<u32>, usize) {
    let mut uf = UnionFind::new(w * h);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if !on[i] {
                continue;
            }
            if x + 1 < w && on[i + 1] && link(i, i + 1) {
                uf.union(i as u32, (i + 1) as u32);
            }
            if y + 1 < h && on[i + w] && link(i, i + w) {
                uf.union(i as u32, (i + w) as u32);
            }
        }
    }
    // A parent's index is never above its child's (`union` hangs the larger root under the
    // smaller, path halving only skips ahead), so one raster pass turns every parent into the
    // root, the component's first pixel, without `find`.
    let root = &mut uf.0;
    let mut size = vec![0u32; w * h];
    for i in 0..w * h {
        if on[i] {
            let r = root[root[i] as usize];
            root[i] = r;
            size[r as usize] += 1;
        }
    }
    let mut label = vec![NONE; w * h];
    let mut n = 0usize;
    for i in 0..w * h {
        if !on[i] {
            continue;
        }
        let r = root[i] as usize;
        if (size[r] as usize) < min {
            continue;
        }
        // The root comes first in raster order: it opens the label, the others copy it.
        label[i] = if r == i {
            n += 1;
            (n - 1) as u32
        } else {
            label[r]
        };
    }
    (label, n)
}

/// Grow the labels of `label` (`w × h`, [`NONE`] = unlabelled) into the unlabelled pixels
/// `j` next to a labelled `i` where `may(i, j)`, breadth first.
fn grow(label: &mut [u32], w: usize, h: usize, may: impl Fn(usize, usize) -> bool) {
    // The first frontier: the labelled pixels with an unlabelled neighbour, in raster order.
    // The others could never label a pixel, so leaving them out changes nothing (the order
    // of those kept, which decides a contested pixel, is the same).
    let open = |i: usize| {
        let (x, y) = (i % w, i / w);
        (x > 0 && label[i - 1] == NONE)
            || (x + 1 < w && label[i + 1] == NONE)
            || (y > 0 && label[i - w] == NONE)
            || (y + 1 < h && label[i + w] == NONE)
    };
    let mut frontier: Vec<usize> = (0..w * h)
        .filter(|&i| label[i] != NONE && open(i))
        .collect();
    while !frontier.is_empty() {
        let mut next = Vec::new();
        for &i in &frontier {
            let (x, y) = (i % w, i / w);
            let mut nb = [usize::MAX; 4];
            if x > 0 {
                nb[0] = i - 1;
            }
            if x + 1 < w {
                nb[1] = i + 1;
            }
            if y > 0 {
                nb[2] = i - w;
            }
            if y + 1 < h {
                nb[3] = i + w;
            }
            for j in nb.into_iter().filter(|&j| j != usize::MAX) {
                if label[j] == NONE && may(i, j) {
                    label[j] = label[i];
                    next.push(j);
                }
            }
        }
        frontier = next;
    }
}

fn angle_deg(a: [f32; 3], b: [f32; 3]) -> f32 {
    (a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

fn quantile(v: &mut [f32], q: f32) -> f32 {
    if v.is_empty() {
        return 0.0;
    }
    let k = ((v.len() - 1) as f32 * q).round() as usize;
    let (_, x, _) = v.select_nth_unstable_by(k, f32::total_cmp);
    *x
}

/// Pixel bounds `[x0, y0, x1, y1)` of the pixels `members` of an image `w` wide.
fn bounds(members: &[u32], w: usize) -> [usize; 4] {
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    for &i in members {
        let (x, y) = (i as usize % w, i as usize / w);
        x0 = x0.min(x);
        y0 = y0.min(y);
        x1 = x1.max(x + 1);
        y1 = y1.max(y + 1);
    }
    [x0, y0, x1, y1]
}

fn bounds_box([x0, y0, x1, y1]: [usize; 4]) -> BBox {
    BBox::new(x0 as f32, y0 as f32, x1 as f32, y1 as f32)
}

/// The mean of 2D points and the unit direction of their principal axis (of largest spread).
fn principal_axis(uv: &[[f32; 2]]) -> ([f32; 2], [f32; 2]) {
    let m = uv.len().max(1) as f32;
    let mu = uv.iter().map(|q| q[0]).sum::<f32>() / m;
    let mv = uv.iter().map(|q| q[1]).sum::<f32>() / m;
    let (mut suu, mut suv, mut svv) = (0.0f32, 0.0f32, 0.0f32);
    for q in uv {
        let (a, b) = (q[0] - mu, q[1] - mv);
        suu += a * a;
        suv += a * b;
        svv += b * b;
    }
    let theta = 0.5 * (2.0 * suv).atan2(suu - svv);
    ([mu, mv], [theta.cos(), theta.sin()])
}

/// The pixels `members` cut in two across the principal axis of their points' footprint on
/// `sp`, at the median along it (pixels without a point go with neither); `None` when a half
/// would be empty.
fn halves(members: &[u32], cloud: &PointCloud, sp: &SupportPlane) -> Option<(Vec<u32>, Vec<u32>)> {
    let pts: Vec<(u32, [f32; 2])> = members
        .iter()
        .filter_map(|&i| cloud.points[i as usize].map(|p| (i, project(&sp.axes, p))))
        .collect();
    let uv: Vec<[f32; 2]> = pts.iter().map(|q| q.1).collect();
    let ([mu, mv], [c, s]) = principal_axis(&uv);
    let along: Vec<f32> = pts
        .iter()
        .map(|(_, q)| c * (q[0] - mu) + s * (q[1] - mv))
        .collect();
    let cut = quantile(&mut along.clone(), 0.5);
    let (a, b): (Vec<_>, Vec<_>) = pts.iter().zip(&along).partition(|(_, &t)| t < cut);
    let a: Vec<u32> = a.into_iter().map(|(q, _)| q.0).collect();
    let b: Vec<u32> = b.into_iter().map(|(q, _)| q.0).collect();
    (!a.is_empty() && !b.is_empty()).then_some((a, b))
}

/// The segment of the pixels `members` (indices into the image) within `bounds`
/// ([`bounds`] of them), measured.
fn measure(
    members: &[u32],
    bounds: [usize; 4],
    kind: SegmentKind,
    support: usize,
    cloud: &PointCloud,
    planes: &[SupportPlane],
) -> Segment {
    let w = cloud.width;
    let [x0, y0, x1, y1] = bounds;
    let mw = x1 - x0;
    let mut mask = vec![false; mw * (y1 - y0)];
    let sp = &planes[support];
    let mut sum = [0.0f64; 3];
    let mut heights = Vec::with_capacity(members.len());
    let mut uv = Vec::with_capacity(members.len());
    for &i in members {
        let (x, y) = (i as usize % w, i as usize / w);
        mask[(y - y0) * mw + (x - x0)] = true;
        if let Some(p) = cloud.points[i as usize] {
            for k in 0..3 {
                sum[k] += p[k] as f64;
            }
            heights.push(sp.plane.height(p));
            uv.push(project(&sp.axes, p));
        }
    }
    let n = heights.len().max(1) as f64;
    let centroid_m = sum.map(|s| (s / n) as f32);
    let height = quantile(&mut heights, 0.98).max(0.0);
    // Principal axes of the footprint on the plane.
    let ([mu, mv], [c, s]) = principal_axis(&uv);
    let mut along: Vec<f32> = uv
        .iter()
        .map(|q| c * (q[0] - mu) + s * (q[1] - mv))
        .collect();
    let mut across: Vec<f32> = uv
        .iter()
        .map(|q| -s * (q[0] - mu) + c * (q[1] - mv))
        .collect();
    let spread = |v: &mut Vec<f32>| quantile(v, 0.98) - quantile(v, 0.02);
    let (a, b) = (spread(&mut along), spread(&mut across));
    let (box_px, valid_px) = {
        let mut valid = 0usize;
        for y in y0..y1 {
            for x in x0..x1 {
                valid += cloud.points[y * w + x].is_some() as usize;
            }
        }
        (mw * (y1 - y0), valid)
    };
    Segment {
        id: 0,
        kind,
        support,
        bbox: bounds_box(bounds),
        mask_origin: (x0, y0),
        mask_width: mw,
        mask,
        pixels: members.len(),
        centroid_m,
        height_above_support_m: height,
        extent_m: [a.max(b), a.min(b), height],
        mean_depth_m: centroid_m[2],
        valid_fraction: valid_px as f32 / box_px.max(1) as f32,
    }
}

/// The object hypotheses above `planes` (see the module docs), at most `max_segments`:
/// components first (largest first), then parts and merges of components that have several
/// parts (largest first), near-duplicate boxes dropped. Also returns the per-pixel component
/// label (`None` outside every component), for drawing.
pub fn segment(
    cloud: &PointCloud,
    look: Appearance<'_>,
    planes: &[SupportPlane],
    p: &SegmentParams,
) -> (Vec<Segment>, Vec<Option<u32>>, PatchGraph) {
    let (w, h) = (cloud.width, cloud.height);
    let n = w * h;
    if planes.is_empty() || n == 0 {
        return (Vec::new(), vec![None; n], PatchGraph::default());
    }
    let gray = look.grey.filter(|g| g.len() == n);
    let chroma = look.chroma.filter(|c| c.len() == n);
    let scale = (n as f32 / (640.0 * 480.0)).min(1.0);
    let min_px = p.min_component_pixels(n);
    let min_part = ((p.min_part_pixels as f32 * scale).round() as usize).max(4);
    // Object points and their support: the lowest support they stand in the band above.
    let hulls: Vec<_> = planes.iter().map(SupportPlane::hull_test).collect();
    let mut support = vec![u8::MAX; n];
    for (s, pt) in support.iter_mut().zip(&cloud.points) {
        let Some(pt) = *pt else { continue };
        let mut best = f32::INFINITY;
        let mut on_a_surface = false;
        for (k, (sp, hull)) in planes.iter().zip(&hulls).enumerate() {
            let hgt = sp.plane.height(pt);
            if hgt >= p.min_height_m && hgt <= p.max_height_m && hgt < best && hull.contains(pt) {
                best = hgt;
                *s = k as u8;
            }
            // A point of one support's own surface (a table 40 cm above the floor) is no
            // object standing on another.
            on_a_surface |= hgt.abs() < p.min_height_m && (planes.len() > 1) && hull.contains(pt);
        }
        if on_a_surface {
            *s = u8::MAX;
        }
    }
    let on: Vec<bool> = support.iter().map(|&s| s != u8::MAX).collect();
    let z = |i: usize| cloud.points[i].map_or(0.0, |q| q[2]);
    let jump_ok = |a: usize, b: usize| {
        let (za, zb) = (z(a), z(b));
        support[a] == support[b] && (za - zb).abs() <= p.depth_jump * za.min(zb)
    };
    let (coarse, n_coarse) = components(w, h, &on, jump_ok, min_px);
    // Creases: compare normals `step` pixels to either side.
    let near: Vec<bool> = {
        let s = p.crease_step_px;
        let mut near = vec![false; n];
        for (i, &l) in coarse.iter().enumerate() {
            if l == NONE {
                continue;
            }
            let (x, y) = (i % w, i / w);
            for (xx, yy) in [
                (x.saturating_sub(s), y),
                ((x + s).min(w - 1), y),
                (x, y.saturating_sub(s)),
                (x, (y + s).min(h - 1)),
            ] {
                near[yy * w + xx] = true;
            }
            near[i] = true;
        }
        near
    };
    let nrm = normals_where(cloud, &p.normals, &near);
    let s = p.crease_step_px;
    // The pairs of pixels `s` to either side of pixel `i`, horizontally and vertically.
    let pairs_of = |i: usize| -> [Option<(usize, usize)>; 2] {
        let (x, y) = (i % w, i / w);
        [
            (x >= s && x + s < w).then(|| (i - s, i + s)),
            (y >= s && y + s < h).then(|| (i - s * w, i + s * w)),
        ]
    };
    // Where a normal is missing (near a silhouette or a hole) neither test can say: the
    // pixel is left out of the parts and rejoins them by growth, so that a crease line that
    // fades out near the silhouette does not leak one face into the next.
    let crease = |i: usize| -> bool {
        let pairs = pairs_of(i);
        pairs.iter().any(Option::is_none)
            || pairs
                .into_iter()
                .flatten()
                .any(|(a, b)| match (nrm[a], nrm[b]) {
                    (Some(na), Some(nb)) => angle_deg(na, nb) > p.crease_deg,
                    _ => true,
                })
    };
    // A concave crease: the normals either side turn toward each other, (n_a − n_b)·(p_a −
    // p_b) < 0 with normals toward the camera (LCCP's convexity criterion, on pixels 2
    // apart rather than between patch centroids, so that it holds on curved surfaces too;
    // the nearest pairs, since a valley between two touching objects is narrow: at the
    // crease test's ±2 pixels 112–117 of the 675 dense synthetic objects were missed as
    // merged, at ±1 93, `docs/accuracy.md`, "Convex pieces").
    // `Some(true)` where a pair turns inward, `Some(false)` where neither does, `None`
    // where a normal or a point is missing (or at the image border).
    let concave = |i: usize| -> Option<bool> {
        let (x, y) = (i % w, i / w);
        let pairs = [
            (x >= 1 && x + 1 < w).then(|| (i - 1, i + 1)),
            (y >= 1 && y + 1 < h).then(|| (i - w, i + w)),
        ];
        let mut any = false;
        for pair in pairs {
            let (a, b) = pair?;
            let (na, nb, pa, pb) = (nrm[a]?, nrm[b]?, cloud.points[a]?, cloud.points[b]?);
            let turn: f32 = (0..3).map(|k| (na[k] - nb[k]) * (pa[k] - pb[k])).sum();
            any |= turn < 0.0 && angle_deg(na, nb) > p.concave_deg;
        }
        Some(any)
    };
    let same_comp = |a: usize, b: usize| coarse[a] == coarse[b] && jump_ok(a, b);
    let flat: Vec<bool> = (0..n).map(|i| coarse[i] != NONE && !crease(i)).collect();
    let (mut part, _) = components(w, h, &flat, same_comp, min_part);
    grow(&mut part, w, h, |i, j| coarse[j] != NONE && same_comp(i, j));
    // Where the test cannot say (a normal missing), the pixel is left out and rejoins by
    // growth, as for the crease parts.
    let convex_on: Vec<bool> = (0..n)
        .map(|i| coarse[i] != NONE && concave(i) == Some(false))
        .collect();
    let (mut convex, n_convex) = components(w, h, &convex_on, same_comp, min_part);
    grow(&mut convex, w, h, |i, j| {
        coarse[j] != NONE && same_comp(i, j)
    });
    // Patches: the pieces that neither a crease nor a concave valley crosses, and the
    // relations of adjacent ones, for the learned grouping.
    let comp_on: Vec<bool> = coarse.iter().map(|&l| l != NONE).collect();
    let (mut patch, n_patch) = components(
        w,
        h,
        &comp_on,
        |a, b| {
            same_comp(a, b)
                && part[a] == part[b]
                && convex[a] == convex[b]
                && gray.is_none_or(|g| (g[a] - g[b]).abs() <= p.patch_grey_step)
                && chroma.is_none_or(|c| chroma_step(c[a], c[b]) <= p.patch_chroma_step)
                && {
                    let (za, zb) = (z(a), z(b));
                    (za - zb).abs() <= p.patch_depth_jump * za.min(zb)
                }
        },
        (min_part / 2).max(4),
    );
    grow(&mut patch, w, h, |i, j| {
        coarse[j] != NONE && same_comp(i, j)
    });
    let height_of = |i: usize| {
        cloud.points[i].map_or(0.0, |q| {
            planes
                .get(support[i] as usize)
                .map_or(0.0, |sp| sp.plane.height(q))
        })
    };
    let graph = patch_graph(PatchInputs {
        w,
        h,
        patch: &patch,
        n_patch,
        coarse: &coarse,
        same: &same_comp,
        concave: &concave,
        flat: &flat,
        normals: &nrm,
        cloud,
        height: &height_of,
        gray,
        chroma,
        depth_jump: p.depth_jump,
    });
    // Members of components and parts; adjacency of parts.
    let mut comp_members: Vec<Vec<u32>> = vec![Vec::new(); n_coarse];
    let n_parts = part
        .iter()
        .filter(|&&l| l != NONE)
        .max()
        .map_or(0, |&l| l as usize + 1);
    let mut part_members: Vec<Vec<u32>> = vec![Vec::new(); n_parts];
    let mut part_comp = vec![NONE; n_parts];
    let mut adjacent: Vec<(u32, u32)> = Vec::new();
    for i in 0..n {
        if coarse[i] == NONE {
            continue;
        }
        comp_members[coarse[i] as usize].push(i as u32);
        let l = part[i];
        if l == NONE {
            continue;
        }
        part_members[l as usize].push(i as u32);
        part_comp[l as usize] = coarse[i];
        for j in [i + 1, i + w] {
            if j < n && (j != i + 1 || (i + 1) % w != 0) {
                let m = part[j];
                if m != NONE && m != l && same_comp(i, j) {
                    adjacent.push((l.min(m), l.max(m)));
                }
            }
        }
    }
    adjacent.sort_unstable();
    adjacent.dedup();
    let mut convex_members: Vec<Vec<u32>> = vec![Vec::new(); n_convex];
    let mut convex_comp = vec![NONE; n_convex];
    for i in 0..n {
        let l = convex[i];
        if l != NONE && coarse[i] != NONE {
            convex_members[l as usize].push(i as u32);
            convex_comp[l as usize] = coarse[i];
        }
    }
    let mut out: Vec<Segment> = Vec::new();
    let comps: Vec<usize> = (0..n_coarse).collect();
    let focal = 0.5 * (cloud.camera.fx + cloud.camera.fy);
    // A component whose top reaches the band's ceiling continues above it: a wall, a chair
    // back, a person; not an object standing on the surface. It is dropped with its parts.
    let mut dropped = vec![false; n_coarse];
    let mut kept = Vec::with_capacity(comps.len());
    for &c in &comps {
        let m = &comp_members[c];
        let sup = support[m[0] as usize] as usize;
        let seg = measure(m, bounds(m, w), SegmentKind::Component, sup, cloud, planes);
        if seg.height_above_support_m >= p.max_height_m - p.ceiling_margin_m {
            dropped[c] = true;
            continue;
        }
        out.push(seg);
        kept.push(c);
    }
    // The larger in square metres first (ties: the first in raster order).
    let mut order: Vec<usize> = (0..out.len()).collect();
    order.sort_by(|&a, &b| {
        out[b]
            .area_m2(focal)
            .total_cmp(&out[a].area_m2(focal))
            .then(a.cmp(&b))
    });
    let comps: Vec<usize> = order.iter().map(|&k| kept[k]).collect();
    let mut out: Vec<Segment> = order.iter().map(|&k| out[k].clone()).collect();
    out.truncate(p.max_segments);
    let comps: Vec<usize> = comps[..out.len()].to_vec();
    let mut extra: Vec<(usize, Vec<u32>, SegmentKind)> = Vec::new();
    // The learned grouping's groups of each component that it divides into two or more
    // groups of at least `min_px` pixels (`grouped`).
    let mut grouped = vec![false; n_coarse];
    if let Some(model) = &p.grouping {
        let probs: Vec<f32> = graph
            .pairs
            .iter()
            .map(|q| model.probability(&q.rel))
            .collect();
        let weights: Vec<f32> = graph.pairs.iter().map(|q| q.boundary).collect();
        let group = partition(n_patch, &graph.pairs, &probs, &weights, model.threshold);
        for (c, m) in divided_groups(&graph, &group, min_px) {
            let c = c as usize;
            if !dropped[c] {
                grouped[c] = true;
                extra.push((c, m, SegmentKind::Group));
            }
        }
    }
    for c in (0..n_coarse).filter(|&c| !dropped[c]) {
        let pieces: Vec<usize> = (0..n_convex)
            .filter(|&l| convex_comp[l] == c as u32 && convex_members[l].len() >= min_px)
            .collect();
        if pieces.len() >= 2 {
            for &l in &pieces {
                extra.push((c, convex_members[l].clone(), SegmentKind::Convex));
            }
        }
        let parts: Vec<usize> = (0..n_parts)
            .filter(|&l| part_comp[l] == c as u32 && !part_members[l].is_empty())
            .collect();
        // A component that the learned grouping divides offers its groups in place of its
        // crease parts and their merges; one it leaves whole keeps them. On the 40 dense
        // synthetic frames recall@0.5 was 0.893 at 43.9 hypotheses per frame this way, 0.901
        // at 55.5 with the parts kept everywhere (`docs/accuracy.md`, "Learned grouping",
        // which also gives the shape family's mAP with each).
        if parts.len() < 2 || grouped[c] {
            continue;
        }
        for &l in &parts {
            if part_members[l].len() >= min_px {
                extra.push((c, part_members[l].clone(), SegmentKind::Part));
            }
        }
        for &(a, b) in adjacent
            .iter()
            .filter(|(a, _)| part_comp[*a as usize] == c as u32)
        {
            let mut m = part_members[a as usize].clone();
            m.extend_from_slice(&part_members[b as usize]);
            extra.push((c, m, SegmentKind::Merge));
        }
    }
    // Two components that look like the pieces of one occluded object: the same support,
    // tops at the same height, about the same depth, and close together.
    for a in 0..comps.len() {
        for b in a + 1..comps.len() {
            let (sa, sb) = (&out[a], &out[b]);
            let gap_px = (sa.bbox.x0.max(sb.bbox.x0) - sa.bbox.x1.min(sb.bbox.x1))
                .max(sa.bbox.y0.max(sb.bbox.y0) - sa.bbox.y1.min(sb.bbox.y1))
                .max(0.0);
            let z = sa.mean_depth_m.min(sb.mean_depth_m);
            let gap_m = gap_px * z / cloud.camera.fx.max(cloud.camera.fy);
            if sa.support == sb.support
                && (sa.height_above_support_m - sb.height_above_support_m).abs() <= p.merge_height_m
                && (sa.mean_depth_m - sb.mean_depth_m).abs() <= p.merge_depth_m
                && gap_m <= p.merge_gap_m
            {
                let mut m = comp_members[comps[a]].clone();
                m.extend_from_slice(&comp_members[comps[b]]);
                extra.push((comps[a], m, SegmentKind::Merge));
            }
        }
    }
    // The visible pieces of one object that a nearer one cuts in two (a tin behind a tube):
    // the learned groups, then the undivided components, joined in pairs when a nearer
    // surface lies between them (`occluded_pairs`).
    if p.join_occluded {
        let mut pieces: Vec<(usize, &[u32])> = Vec::new();
        for (c, m, kind) in &extra {
            if *kind == SegmentKind::Group {
                pieces.push((*c, m));
            }
        }
        let groups = pieces.len();
        for &c in &comps {
            if !grouped[c] {
                pieces.push((c, &comp_members[c]));
            }
        }
        let found = occluded_pairs(&pieces, groups, cloud, &support, planes, (gray, chroma), p);
        extra.extend(found.into_iter().map(|(c, m)| (c, m, SegmentKind::Merge)));
    }
    // Components too large for any class: their two halves too.
    for (k, &c) in comps.iter().enumerate() {
        if out[k].extent_m[0] > p.split_above_m {
            if let Some((a, b)) = halves(&comp_members[c], cloud, &planes[out[k].support]) {
                extra.push((c, a, SegmentKind::Split));
                extra.push((c, b, SegmentKind::Split));
            }
        }
    }
    // The larger in square metres first: pixels times the square of their component's depth
    // (a hypothesis is measured only once it is kept).
    let comp_depth: Vec<f32> = {
        let mut d = vec![0.0f32; n_coarse];
        for (k, &c) in comps.iter().enumerate() {
            d[c] = out[k].mean_depth_m;
        }
        d
    };
    extra.sort_by(|a, b| {
        let size = |e: &(usize, Vec<u32>, SegmentKind)| e.1.len() as f32 * comp_depth[e.0].powi(2);
        size(b).total_cmp(&size(a))
    });
    for (c, m, kind) in extra {
        if out.len() >= p.max_segments {
            break;
        }
        let sup = support[comp_members[c][0] as usize] as usize;
        // The box decides a duplicate: measure only the hypotheses kept.
        let b = bounds(&m, w);
        let bbox = bounds_box(b);
        if out.iter().any(|o| o.bbox.iou(&bbox) > p.dedup_iou) {
            continue;
        }
        out.push(measure(&m, b, kind, sup, cloud, planes));
    }
    out.truncate(p.max_segments);
    for (k, s) in out.iter_mut().enumerate() {
        s.id = k;
    }
    // The label image names each component's own segment (components come first in `out`).
    let mut seg_of = vec![None; n_coarse];
    for (k, &c) in comps.iter().enumerate().take(out.len()) {
        seg_of[c] = Some(k as u32);
    }
    let labels = coarse
        .iter()
        .map(|&l| if l == NONE { None } else { seg_of[l as usize] })
        .collect();
    (out, labels, graph)
}

/// Per piece of [`occluded_pairs`]: its box (analysis pixels, exclusive end), mean depth,
/// top above its support, centroid pixel and mean grey and chroma.
struct PieceStats {
    bounds: [usize; 4],
    depth: f32,
    top: f32,
    centre: [f32; 2],
    grey: Option<f32>,
    chroma: Option<[f32; 2]>,
    support: u8,
}

/// Pairs of `pieces` (component, members) that look like the two visible sides of one object
/// behind a nearer one: the same support, tops within [`SegmentParams::merge_height_m`],
/// mean depths within [`SegmentParams::merge_depth_m`], boxes at most
/// [`SegmentParams::merge_gap_m`] apart, similar grey and chroma where the image is known,
/// and, on the line between their centroids, at least [`OCC_SHARE`] of the pixels of
/// neither piece (and at least one: adjacent pieces are not joined here) nearer to the camera
/// than both by [`OCC_NEARER_M`]. Returns the unions, each with the first piece's component.
/// `pieces[..groups]` are learned groups, the rest whole components. Two whole components
/// are left to the component merge, which asks the same without an occluder and so already
/// offers every union this would. The pairs with a group are all compared, so the work
/// grows with the square of the pieces; the cheap tests come first, and
/// [`SegmentParams::max_segments`] still bounds what is kept.
fn occluded_pairs(
    pieces: &[(usize, &[u32])],
    groups: usize,
    cloud: &PointCloud,
    support: &[u8],
    planes: &[SupportPlane],
    (gray, chroma): (Option<&[f32]>, Option<&[[f32; 2]]>),
    p: &SegmentParams,
) -> Vec<(usize, Vec<u32>)> {
    let w = cloud.width;
    let n = w * cloud.height;
    let mut owner = vec![u32::MAX; n];
    let stats: Vec<PieceStats> = pieces
        .iter()
        .enumerate()
        .map(|(k, &(_, m))| {
            let sup = support[m[0] as usize];
            let mut heights = Vec::with_capacity(m.len());
            let (mut zs, mut nz) = (0.0f64, 0usize);
            let (mut cx, mut cy) = (0.0f64, 0.0f64);
            let (mut g, mut ch) = (0.0f64, [0.0f64; 2]);
            for &i in m {
                let i = i as usize;
                owner[i] = k as u32;
                cx += (i % w) as f64;
                cy += (i / w) as f64;
                if let Some(q) = cloud.points[i] {
                    zs += q[2] as f64;
                    nz += 1;
                    if let Some(sp) = planes.get(sup as usize) {
                        heights.push(sp.plane.height(q));
                    }
                }
                if let Some(gr) = gray {
                    g += gr[i] as f64;
                }
                if let Some(c) = chroma {
                    ch[0] += c[i][0] as f64;
                    ch[1] += c[i][1] as f64;
                }
            }
            let len = m.len().max(1) as f64;
            PieceStats {
                bounds: bounds(m, w),
                depth: (zs / nz.max(1) as f64) as f32,
                top: if heights.is_empty() {
                    0.0
                } else {
                    quantile(&mut heights, 0.98)
                },
                centre: [(cx / len) as f32, (cy / len) as f32],
                grey: gray.map(|_| (g / len) as f32),
                chroma: chroma.map(|_| [(ch[0] / len) as f32, (ch[1] / len) as f32]),
                support: sup,
            }
        })
        .collect();
    let f = cloud.camera.fx.max(cloud.camera.fy).max(1e-6);
    let mut out = Vec::new();
    for a in 0..groups.min(pieces.len()) {
        for b in a + 1..pieces.len() {
            let (sa, sb) = (&stats[a], &stats[b]);
            if sa.support != sb.support
                || (sa.top - sb.top).abs() > p.merge_height_m
                || (sa.depth - sb.depth).abs() > p.merge_depth_m
            {
                continue;
            }
            let gap_px = (sa.bounds[0].max(sb.bounds[0]) as f32
                - sa.bounds[2].min(sb.bounds[2]) as f32)
                .max(sa.bounds[1].max(sb.bounds[1]) as f32 - sa.bounds[3].min(sb.bounds[3]) as f32)
                .max(0.0);
            if gap_px * sa.depth.min(sb.depth) / f > p.merge_gap_m {
                continue;
            }
            if let (Some(ga), Some(gb)) = (sa.grey, sb.grey) {
                if (ga - gb).abs() > OCC_GREY {
                    continue;
                }
            }
            if let (Some(ca), Some(cb)) = (sa.chroma, sb.chroma) {
                if chroma_step(ca, cb) > OCC_CHROMA {
                    continue;
                }
            }
            // Walk the line between the centroids.
            let [ax, ay] = sa.centre;
            let [bx, by] = sb.centre;
            let steps = (bx - ax).abs().max((by - ay).abs()).ceil().max(1.0) as usize;
            let near = sa.depth.min(sb.depth) - OCC_NEARER_M;
            let (mut between, mut nearer) = (0usize, 0usize);
            for t in 0..=steps {
                let u = t as f32 / steps as f32;
                let x = (ax + u * (bx - ax)).round() as usize;
                let y = (ay + u * (by - ay)).round() as usize;
                let i = y * w + x;
                if i >= n || owner[i] == a as u32 || owner[i] == b as u32 {
                    continue;
                }
                between += 1;
                nearer += cloud.points[i].is_some_and(|q| q[2] < near) as usize;
            }
            if between == 0 || (nearer as f32) < OCC_SHARE * between as f32 {
                continue;
            }
            let mut m = pieces[a].1.to_vec();
            m.extend_from_slice(pieces[b].1);
            out.push((pieces[a].0, m));
        }
    }
    out
}

/// [`occluded_pairs`]: the two pieces' mean greys (0–255) differ by at most this,
const OCC_GREY: f32 = 25.0;
/// their mean chromas ([`chroma_step`]) by at most this,
const OCC_CHROMA: f32 = 0.06;
/// and a pixel between them is in front when it is this much nearer than both, metres,
const OCC_NEARER_M: f32 = 0.01;
/// as at least this share of the pixels between them must be.
const OCC_SHARE: f32 = 0.8;

/// What [`patch_graph`] reads, at the analysis resolution.
struct PatchInputs<'a> {
    w: usize,
    h: usize,
    /// Per pixel its patch ([`NONE`] outside).
    patch: &'a [u32],
    n_patch: usize,
    /// Per pixel its component ([`NONE`] outside).
    coarse: &'a [u32],
    /// Whether two neighbouring pixels are connected (same component, no depth jump).
    same: &'a dyn Fn(usize, usize) -> bool,
    /// Whether the surface turns inward at a pixel (`None`: cannot say).
    concave: &'a dyn Fn(usize) -> Option<bool>,
    /// Whether a pixel is off every crease.
    flat: &'a [bool],
    normals: &'a [Option<[f32; 3]>],
    cloud: &'a PointCloud,
    /// A pixel's height above its support, metres.
    height: &'a dyn Fn(usize) -> f32,
    gray: Option<&'a [f32]>,
    chroma: Option<&'a [[f32; 2]]>,
    depth_jump: f32,
}

/// What the image says at each analysis pixel, beside the depth: its grey (0–255) and its
/// chroma ([`super::chromaticity`]), each row-major at the analysis resolution. A slice of
/// another length is ignored.
#[derive(Clone, Copy, Debug, Default)]
pub struct Appearance<'a> {
    /// Grey, 0–255.
    pub grey: Option<&'a [f32]>,
    /// Chroma, each component in −1…1.
    pub chroma: Option<&'a [[f32; 2]]>,
}

/// The distance between two chroma values (Euclidean).
fn chroma_step(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// The unit of the chroma relations: a step of 0.1 in [`super::chromaticity`] is 1.
const CHROMA_UNIT: f64 = 0.1;

/// The patches' adjacency and the relations of each adjacent pair ([`super::grouping`]).
fn patch_graph(q: PatchInputs<'_>) -> PatchGraph {
    let (w, n) = (q.w, q.w * q.h);
    let np = q.n_patch;
    let mut pixels: Vec<Vec<u32>> = vec![Vec::new(); np];
    let mut component = vec![NONE; np];
    let mut nsum = vec![[0.0f32; 3]; np];
    let mut csum = vec![[0.0f64; 3]; np];
    let mut cnt = vec![0u32; np];
    let mut top = vec![f32::NEG_INFINITY; np];
    let mut g1 = vec![0.0f64; np];
    let mut g2 = vec![0.0f64; np];
    let mut c1 = vec![[0.0f64; 2]; np];
    // Per pair: boundary pairs, concave, crease, depth-step sum, grey-step sum, chroma-step
    // sum.
    let mut acc: std::collections::HashMap<(u32, u32), [f64; 6]> = Default::default();
    for i in 0..n {
        let l = q.patch[i];
        if l == NONE {
            continue;
        }
        let k = l as usize;
        pixels[k].push(i as u32);
        component[k] = q.coarse[i];
        if let Some(nv) = q.normals[i] {
            for d in 0..3 {
                nsum[k][d] += nv[d];
            }
        }
        if let Some(pt) = q.cloud.points[i] {
            for d in 0..3 {
                csum[k][d] += pt[d] as f64;
            }
            cnt[k] += 1;
            top[k] = top[k].max((q.height)(i));
        }
        if let Some(g) = q.gray {
            g1[k] += g[i] as f64;
            g2[k] += (g[i] as f64).powi(2);
        }
        if let Some(c) = q.chroma {
            c1[k][0] += c[i][0] as f64;
            c1[k][1] += c[i][1] as f64;
        }
        let x = i % w;
        for j in [i + 1, i + w] {
            if j >= n || (j == i + 1 && x + 1 == w) {
                continue;
            }
            let m = q.patch[j];
            if m == NONE || m == l || !(q.same)(i, j) {
                continue;
            }
            let e = acc.entry((l.min(m), l.max(m))).or_default();
            e[0] += 1.0;
            e[1] += ((q.concave)(i) == Some(true) || (q.concave)(j) == Some(true)) as u8 as f64;
            e[2] += (!q.flat[i] || !q.flat[j]) as u8 as f64;
            if let (Some(a), Some(b)) = (q.cloud.points[i], q.cloud.points[j]) {
                e[3] += ((a[2] - b[2]).abs() / a[2].min(b[2]).max(1e-3)) as f64;
            }
            if let Some(g) = q.gray {
                e[4] += (g[i] - g[j]).abs() as f64;
            }
            if let Some(c) = q.chroma {
                e[5] += chroma_step(c[i], c[j]) as f64;
            }
        }
    }
    let unit = |v: [f32; 3]| {
        let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        (l > 0.0).then(|| v.map(|c| c / l))
    };
    let mean_n: Vec<Option<[f32; 3]>> = nsum.iter().map(|&v| unit(v)).collect();
    let cen: Vec<[f32; 3]> = csum
        .iter()
        .zip(&cnt)
        .map(|(s, &c)| s.map(|v| (v / c.max(1) as f64) as f32))
        .collect();
    let grey = |k: usize| {
        let m = pixels[k].len().max(1) as f64;
        let mu = g1[k] / m;
        (mu, (g2[k] / m - mu * mu).max(0.0).sqrt())
    };
    let mut pairs: Vec<PatchPair> = acc
        .into_iter()
        .map(|((a, b), e)| {
            let (ka, kb) = (a as usize, b as usize);
            let c = e[0].max(1.0);
            let (na, nb) = (pixels[ka].len() as f64, pixels[kb].len() as f64);
            let (angle, convexity) = match (mean_n[ka], mean_n[kb]) {
                (Some(u), Some(v)) => {
                    let ang = angle_deg(u, v) / 90.0;
                    let t: f32 = (0..3)
                        .map(|d| (u[d] - v[d]) * (cen[ka][d] - cen[kb][d]))
                        .sum();
                    (ang, if t < 0.0 { -ang } else { ang })
                }
                _ => (0.0, 0.0),
            };
            let ((ga, sa), (gb, sb)) = (grey(ka), grey(kb));
            let has_grey = q.gray.is_some() as u8 as f64;
            let chroma_diff = if q.chroma.is_some() {
                let m = |k: usize| c1[k].map(|v| (v / pixels[k].len().max(1) as f64) as f32);
                chroma_step(m(ka), m(kb)) as f64 / CHROMA_UNIT
            } else {
                0.0
            };
            let tops = if top[ka].is_finite() && top[kb].is_finite() {
                (top[ka] - top[kb]).abs() / 0.1
            } else {
                0.0
            };
            let rel: [f32; N_REL] = [
                (e[1] / c) as f32,
                (e[2] / c) as f32,
                angle,
                convexity,
                (has_grey * (ga - gb).abs() / 64.0) as f32,
                (e[4] / c / 64.0) as f32,
                (e[3] / c / q.depth_jump.max(1e-3) as f64) as f32,
                (e[0] / na.min(nb).max(1.0).sqrt()) as f32,
                tops,
                (na.max(nb) / na.min(nb).max(1.0)).ln() as f32,
                (has_grey * (sa - sb).abs() / 32.0) as f32,
                chroma_diff as f32,
                (e[5] / c / CHROMA_UNIT) as f32,
            ];
            PatchPair {
                a,
                b,
                rel,
                boundary: e[0] as f32,
            }
        })
        .collect();
    pairs.sort_by_key(|p| (p.a, p.b));
    PatchGraph {
        width: q.w,
        height: q.h,
        step: 1,
        component,
        pixels,
        pairs,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Camera, Plane};

    const W: usize = 40;
    const H: usize = 20;

    /// A 40×20 cloud at depth `z(x)` per column, with piece A on columns 5–14 and piece B on
    /// `b_cols`, rows 5–14, and a plane whose height is `1 − z` (so equal depths are equal
    /// tops).
    fn scene(
        z: impl Fn(usize) -> f32,
        b_cols: std::ops::Range<usize>,
    ) -> (PointCloud, Vec<u32>, Vec<u32>) {
        let camera = Camera::new(100.0, 100.0, 20.0, 10.0).unwrap();
        let points = (0..W * H)
            .map(|i| Some([(i % W) as f32 * 0.01, (i / W) as f32 * 0.01, z(i % W)]))
            .collect();
        let cloud = PointCloud {
            width: W,
            height: H,
            points,
            camera,
        };
        let rect = |cols: std::ops::Range<usize>| -> Vec<u32> {
            (5..15)
                .flat_map(|y| cols.clone().map(move |x| (y * W + x) as u32))
                .collect()
        };
        (cloud, rect(5..15), rect(b_cols))
    }

    fn plane() -> Vec<SupportPlane> {
        vec![SupportPlane {
            plane: Plane {
                coeffs: [0.0, 0.0, -1.0, 1.0],
            },
            given: true,
            inliers: 0,
            footprint: BBox::new(0.0, 0.0, 0.0, 0.0),
            hull: Vec::new(),
            axes: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            margin_m: 0.0,
        }]
    }

    /// How many unions `occluded_pairs` offers for pieces `a` and `b`, the first `groups` of
    /// them learned groups.
    fn joined_as(
        cloud: &PointCloud,
        a: &[u32],
        b: &[u32],
        grey: Option<&[f32]>,
        groups: usize,
    ) -> usize {
        let support = vec![0u8; W * H];
        let pieces = [(0usize, a), (1usize, b)];
        occluded_pairs(
            &pieces,
            groups,
            cloud,
            &support,
            &plane(),
            (grey, None),
            &SegmentParams::default(),
        )
        .len()
    }

    /// [`joined_as`] with both pieces learned groups.
    fn joined(cloud: &PointCloud, a: &[u32], b: &[u32], grey: Option<&[f32]>) -> usize {
        joined_as(cloud, a, b, grey, 2)
    }

    #[test]
    fn two_sides_of_an_object_behind_a_nearer_one_are_joined() {
        // Columns 15–24 are a post 20 cm nearer than the two pieces either side of it.
        let (cloud, a, b) = scene(|x| if (15..25).contains(&x) { 0.7 } else { 0.9 }, 25..35);
        assert_eq!(joined(&cloud, &a, &b, None), 1);
        let found = occluded_pairs(
            &[(0, &a), (1, &b)],
            2,
            &cloud,
            &[0u8; W * H],
            &plane(),
            (None, None),
            &SegmentParams::default(),
        );
        assert_eq!(found[0].0, 0, "the union keeps the first piece's component");
        assert_eq!(found[0].1.len(), a.len() + b.len());
        // The same grey on both sides still joins them; a grey 60 levels apart does not.
        let same = vec![100.0f32; W * H];
        assert_eq!(joined(&cloud, &a, &b, Some(&same)), 1);
        let apart: Vec<f32> = (0..W * H)
            .map(|i| if i % W >= 25 { 160.0 } else { 100.0 })
            .collect();
        assert_eq!(joined(&cloud, &a, &b, Some(&apart)), 0);
        // A group and a whole component are joined; two whole components are left to the
        // component merge.
        assert_eq!(joined_as(&cloud, &a, &b, None, 1), 1);
        assert_eq!(joined_as(&cloud, &a, &b, None, 0), 0);
    }

    #[test]
    fn pieces_with_the_table_or_nothing_between_them_or_other_tops_stay_apart() {
        // What lies between is farther (the table behind): two objects side by side.
        let (cloud, a, b) = scene(|x| if (15..25).contains(&x) { 1.0 } else { 0.9 }, 25..35);
        assert_eq!(joined(&cloud, &a, &b, None), 0);
        // Adjacent pieces: nothing lies between them (the learned grouping decides those).
        let (cloud, a, b) = scene(|_| 0.9, 15..25);
        assert_eq!(joined(&cloud, &a, &b, None), 0);
        // A nearer post between, but the right piece's top is 10 cm lower.
        let (cloud, a, b) = scene(
            |x| match x {
                15..25 => 0.6,
                25..35 => 0.8,
                _ => 0.9,
            },
            25..35,
        );
        assert_eq!(joined(&cloud, &a, &b, None), 0);
    }
}
