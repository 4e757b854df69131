//! Tests of the whole scene stage ([`SceneGeometry::analyse`]) on synthetic table tops with
//! exact ground truth ([`depthprior::synth::tabletop`]) and on hand-made bad or degenerate input.
//!
//! Frames are 320×240 (analysed at full resolution: the default `downsample` follows the
//! width, [`grid_step`]), so pixel thresholds stated at 640×480 are divided by 4 here.

use depthprior::geometry::{Camera, Plane};
use depthprior::raster::Depth;
use depthprior::scene::*;
use depthprior::synth::tabletop::{
    generate_tabletop, Layout, Solid, Support, TabletopConfig, TabletopFrame,
};
use proptest::prelude::*;

/// 150 px at 640×480, scaled to 320×240.
const MIN_AREA: u32 = 40;
const FRAMES: usize = 6;

fn config(layout: Layout, seed: u64) -> TabletopConfig {
    TabletopConfig {
        width: 320,
        height: 240,
        seed,
        layout,
        noise: true,
        ..Default::default()
    }
}

fn frame(layout: Layout, index: usize) -> TabletopFrame {
    generate_tabletop(&config(layout, 0), index)
}

fn analyse(f: &TabletopFrame) -> SceneGeometry {
    SceneGeometry::analyse(Some(&f.depth), &f.camera, None, &SceneParams::default())
}

/// The scene stage on a frame's depth, grey and colour image, with `p`.
fn analyse_with_image(f: &TabletopFrame, p: &SceneParams) -> SceneGeometry {
    SceneGeometry::analyse_rgbd(
        Some(&f.depth),
        Some(&f.gray),
        Some(&f.rgb),
        &f.camera,
        None,
        p,
    )
}

/// Full-resolution mask of object `k`.
fn object_mask(f: &TabletopFrame, k: usize) -> Vec<bool> {
    let v = f.objects[k].mask_value;
    f.mask.as_raw().iter().map(|&m| m == v).collect()
}

/// Mask IoU of a segment with a full-resolution mask of an image `w` wide.
fn mask_iou(s: &Segment, mask: &[bool], w: usize) -> f32 {
    let mut inter = 0usize;
    for (i, &m) in mask.iter().enumerate() {
        if m && s.contains_pixel(i % w, i / w) {
            inter += 1;
        }
    }
    let area = mask.iter().filter(|&&m| m).count();
    let union = area + s.pixels - inter;
    inter as f32 / union.max(1) as f32
}

/// Best box IoU of any segment with `b`, and that segment's id.
fn best_iou(g: &SceneGeometry, b: &depthprior::geometry::BBox) -> (f32, Option<usize>) {
    g.segments
        .iter()
        .map(|s| (s.bbox.iou(b), Some(s.id)))
        .fold((0.0, None), |a, c| if c.0 > a.0 { c } else { a })
}

/// Objects, where their pixels went (component labels), and the segments: for failure messages.
fn describe(f: &TabletopFrame, g: &SceneGeometry) -> String {
    let w = f.depth.width;
    let mut s = format!("frame {} ({}), planes:", f.index, f.name);
    for p in &g.planes {
        s += &format!(" {:?} ({} inliers)", p.plane.coeffs, p.inliers);
    }
    s += &format!("; truth table {:?}\n", f.table.coeffs);
    for (k, o) in f.objects.iter().enumerate() {
        let m = object_mask(f, k);
        let mut by_label = std::collections::BTreeMap::<Option<u32>, usize>::new();
        for (i, _) in m.iter().enumerate().filter(|(_, &b)| b) {
            *by_label.entry(g.labels[i]).or_default() += 1;
        }
        let (iou, id) = best_iou(g, &o.bbox);
        s +=
            &format!(
            "  obj {k} {:?} area {} box ({},{})-({},{}) top {:.3} extent {:?} on {:?}: best box \
             IoU {iou:.2} (seg {id:?}); pixels by component label {by_label:?}\n",
            o.class, o.area, o.bbox.x0, o.bbox.y0, o.bbox.x1, o.bbox.y1, o.top_height_m,
            o.extent_m, o.support,
        );
    }
    for sg in &g.segments {
        let mi: Vec<String> = (0..f.objects.len())
            .map(|k| format!("{:.2}", mask_iou(sg, &object_mask(f, k), w)))
            .collect();
        s += &format!(
            "  seg {} {:?} on {} box ({},{})-({},{}) px {} h {:.3} extent {:?}; mask IoU with \
             objects [{}]\n",
            sg.id,
            sg.kind,
            sg.support,
            sg.bbox.x0,
            sg.bbox.y0,
            sg.bbox.x1,
            sg.bbox.y1,
            sg.pixels,
            sg.height_above_support_m,
            sg.extent_m,
            mi.join(", "),
        );
    }
    s
}

/// The structural invariants of a result for a `w × h` depth map: labels cover the image,
/// ids are indices, at most `max_segments`, supports exist, every mask is the size its box
/// says and lies inside the image, `pixels` counts it, heights lie in the band, measurements
/// are finite, and the label image names each component segment on exactly its pixels.
fn check_invariants(g: &SceneGeometry, w: usize, h: usize, p: &SceneParams) -> Result<(), String> {
    let sp = &p.segments;
    if g.labels.len() != w * h {
        return Err(format!("labels {} for {w}×{h}", g.labels.len()));
    }
    if g.segments.len() > sp.max_segments {
        return Err(format!(
            "{} segments > {}",
            g.segments.len(),
            sp.max_segments
        ));
    }
    if !g.planes.is_empty()
        && g.planes
            .iter()
            .any(|pl| pl.plane.coeffs.iter().any(|c| !c.is_finite()))
    {
        return Err("a non-finite plane".into());
    }
    for (k, s) in g.segments.iter().enumerate() {
        let e = |m: String| Err(format!("segment {k}: {m}"));
        if s.id != k {
            return e(format!("id {}", s.id));
        }
        if s.support >= g.planes.len() {
            return e(format!(
                "support {} of {} planes",
                s.support,
                g.planes.len()
            ));
        }
        let mw = s.mask_width;
        if mw == 0 || s.mask.is_empty() || s.mask.len() % mw != 0 {
            return e(format!("mask {} for width {mw}", s.mask.len()));
        }
        let mh = s.mask.len() / mw;
        let (ox, oy) = s.mask_origin;
        if ox + mw > w || oy + mh > h {
            return e(format!("mask ({ox},{oy}) {mw}×{mh} outside {w}×{h}"));
        }
        let b = s.bbox;
        if (b.x0, b.y0, b.x1, b.y1) != (ox as f32, oy as f32, (ox + mw) as f32, (oy + mh) as f32) {
            return e(format!("box {b:?} is not the mask's ({ox},{oy}) {mw}×{mh}"));
        }
        let count = s.mask.iter().filter(|&&m| m).count();
        if count != s.pixels || count == 0 {
            return e(format!("pixels {} but mask holds {count}", s.pixels));
        }
        let hg = s.height_above_support_m;
        if !(sp.min_height_m - 1e-4..=sp.max_height_m + 1e-4).contains(&hg) {
            return e(format!("height {hg} outside the band"));
        }
        if (s.extent_m[2] - hg).abs() > 1e-6 {
            return e(format!("extent height {} vs height {hg}", s.extent_m[2]));
        }
        let finite = s
            .centroid_m
            .iter()
            .chain(&s.extent_m)
            .all(|v| v.is_finite())
            && s.extent_m.iter().all(|&v| v >= 0.0)
            && s.extent_m[0] >= s.extent_m[1]
            && s.mean_depth_m > 0.0
            && (0.0..=1.0).contains(&s.valid_fraction);
        if !finite {
            return e(format!(
                "measurements {:?} {:?} {} {}",
                s.centroid_m, s.extent_m, s.mean_depth_m, s.valid_fraction
            ));
        }
    }
    for (i, l) in g.labels.iter().enumerate() {
        if let Some(l) = *l {
            let s = g
                .segments
                .get(l as usize)
                .ok_or(format!("label {l} at {i}: no such segment"))?;
            if s.kind != SegmentKind::Component || !s.contains_pixel(i % w, i / w) {
                return Err(format!(
                    "label {l} at pixel {i}: {:?} without that pixel",
                    s.kind
                ));
            }
        }
    }
    for s in g
        .segments
        .iter()
        .filter(|s| s.kind == SegmentKind::Component)
    {
        let (ox, oy) = s.mask_origin;
        for (j, &m) in s.mask.iter().enumerate() {
            let (x, y) = (ox + j % s.mask_width, oy + j / s.mask_width);
            if m && g.labels[y * w + x] != Some(s.id as u32) {
                return Err(format!(
                    "component {} pixel ({x},{y}) labelled {:?}",
                    s.id,
                    g.labels[y * w + x]
                ));
            }
        }
    }
    Ok(())
}

fn assert_invariants(g: &SceneGeometry, w: usize, h: usize, p: &SceneParams) {
    if let Err(e) = check_invariants(g, w, h, p) {
        panic!("{e}\n{g:#?}");
    }
}

const LAYOUTS: [Layout; 4] = [
    Layout::Isolated,
    Layout::Touching,
    Layout::Stacked,
    Layout::CylinderAgainstBox,
];

/// Item 1: objects of ≥ 150 px (at 640×480) have a segment with box IoU ≥ 0.5.
///
/// Measured (seed 0, frames 0–5 of each layout, 320×240): Isolated 19/19 at 0.5 (0.947 at
/// 0.7), Touching 15/17 (0.765), Stacked 16/16 (0.750), CylinderAgainstBox 16/17 (0.765).
/// After the support-plane fix (no plane through object tops), measured: Isolated 19/19
/// (1.000 at 0.7), Touching 15/17 (0.824), Stacked 14/16 (0.688), CylinderAgainstBox 17/17
/// (0.882). The test asserts full recall for isolated objects and against-box cylinders and
/// at most two misses for the other layouts, whose limits are:
/// - Touching frames 1 and 4: two boxes side by side whose tops are at the same height
///   within 5 mm are one component, and no crease separates their coplanar tops: the
///   smaller box is found only inside the merged segment (best IoU 0.23 and 0.32). Depth
///   alone cannot separate them.
/// - Stacked frames 3 and 4: small stacked boxes (about 550 px each at 320×240, so about 140
///   at the half resolution the stage analyses) give no crease between the two boxes that
///   the ±2-pixel normal test resolves: the pair is one component (best IoUs 0.42–0.48).
///   The bogus raised plane of [`a_raised_copy_of_the_table_is_not_a_support`] used to
///   split some of these by accident. A box standing on a box needs the lower box's top
///   face as a support of its own: not done yet.
#[test]
fn every_visible_object_has_a_segment() {
    let mut report = String::new();
    let mut failures = String::new();
    for (layout, allowed) in LAYOUTS.into_iter().zip([0, 2, 2, 0]) {
        let (mut n, mut at5, mut at7) = (0, 0, 0);
        for i in 0..FRAMES {
            let f = frame(layout, i);
            let g = analyse(&f);
            assert_invariants(&g, f.depth.width, f.depth.height, &SceneParams::default());
            let mut missed = false;
            for o in f.objects.iter().filter(|o| o.area >= MIN_AREA) {
                let (iou, _) = best_iou(&g, &o.bbox);
                n += 1;
                at5 += (iou >= 0.5) as usize;
                at7 += (iou >= 0.7) as usize;
                missed |= iou < 0.5;
            }
            if missed {
                failures += &describe(&f, &g);
            }
        }
        report += &format!(
            "{layout:?}: {n} objects, {:.3} at IoU 0.5, {:.3} at 0.7; ",
            at5 as f32 / n as f32,
            at7 as f32 / n as f32
        );
        if n - at5 > allowed {
            failures += &format!("{layout:?}: {} misses > {allowed}\n", n - at5);
        }
    }
    println!("{report}");
    assert!(
        !failures.contains("misses >"),
        "{report}\nmissed:\n{failures}"
    );
}

/// Item 1: the two objects of a touching, stacked or cylinder-against-box pair are each found
/// by a segment of their own: two different segments, each with box IoU ≥ 0.5 with its
/// object and a larger mask IoU with it than with the partner (so one merged segment over
/// both does not count, even when the boxes overlap so much that it has box IoU ≥ 0.5 with
/// each).
///
/// Measured after the support-plane fix: Touching 4/6 pairs apart, Stacked 3/6, CylinderAgainstBox 6/6; asserted as
/// floors. The pairs not apart: Touching 1 and 4 (tops within 5 mm, see
/// [`every_visible_object_has_a_segment`]); Stacked 1 (the lower box, its top mostly
/// covered, is found only as its front face, box IoU 0.45; its visible top rim joins the
/// upper box's front face); Stacked 4 and CylinderAgainstBox 5 (the bogus raised plane of
/// [`a_raised_copy_of_the_table_is_not_a_support`]).
#[test]
fn touching_and_stacked_objects_are_found_apart() {
    let mut report = String::new();
    let mut failures = String::new();
    let mut short = false;
    for (layout, floor) in [
        (Layout::Touching, 4),
        (Layout::Stacked, 3),
        (Layout::CylinderAgainstBox, 5),
    ] {
        let (ok, n, why) = pairs_apart(layout, None);
        failures += &why;
        report += &format!("{layout:?}: {ok}/{n} pairs apart; ");
        short |= ok < floor;
    }
    println!("{report}");
    assert!(!short, "{report}\n{failures}");
}

/// Issue 11's split hypotheses: with `split_above_m` just above the largest object of each
/// frame (as the detector sets it from its models' size priors: too large for any class),
/// a merged pair of touching boxes is also offered as its two halves, so more pairs are
/// found apart than without (4 of 6), and none is lost.
#[test]
fn split_hypotheses_separate_touching_boxes() {
    let (plain, n, _) = pairs_apart(Layout::Touching, None);
    let (split, _, why) = pairs_apart(Layout::Touching, Some(1.15));
    println!("Touching: {plain}/{n} pairs apart without splits, {split}/{n} with");
    assert!(
        split > plain,
        "{split} of {n} with splits, {plain} without\n{why}"
    );
}

/// Largest horizontal dimension of a synthetic object, metres.
fn footprint_m(o: &depthprior::synth::tabletop::TabletopObject) -> f32 {
    match o.solid {
        Solid::Cuboid { size, .. } => size[0].max(size[1]),
        Solid::Cylinder { radius, .. } => 2.0 * radius,
        Solid::Posed { .. } => o.extent_m[0].max(o.extent_m[1]),
    }
}

/// Pairs of `layout`'s frames found apart (see the test above): (apart, pairs, why not).
/// With `split` = k, each frame is analysed with `split_above_m` = k × its largest object's
/// footprint.
fn pairs_apart(layout: Layout, split: Option<f32>) -> (usize, usize, String) {
    let mut failures = String::new();
    let (mut n, mut ok) = (0, 0);
    for i in 0..FRAMES {
        let f = frame(layout, i);
        // At 160×120 (every second pixel), as a 640×480 frame's objects twice as far away
        // are seen: there plain segmentation merges most touching pairs, so what the splits
        // add shows (at 320×240 it already separates 5 of the 6).
        let mut p = SceneParams {
            downsample: 2,
            ..SceneParams::default()
        };
        if let Some(k) = split {
            p.segments.split_above_m = k * f.objects.iter().map(footprint_m).fold(0.0, f32::max);
        }
        let g = SceneGeometry::analyse(Some(&f.depth), &f.camera, None, &p);
        let w = f.depth.width;
        for r in &f.relations {
            let (a, b) = (&f.objects[r.a], &f.objects[r.b]);
            if a.area < MIN_AREA || b.area < MIN_AREA {
                continue;
            }
            let (ma, mb) = (object_mask(&f, r.a), object_mask(&f, r.b));
            let own = |s: &Segment,
                       o: &depthprior::synth::tabletop::TabletopObject,
                       mo: &[bool],
                       mp: &[bool]| {
                s.bbox.iou(&o.bbox) >= 0.5 && mask_iou(s, mo, w) > mask_iou(s, mp, w)
            };
            let sa: Vec<usize> = g
                .segments
                .iter()
                .filter(|s| own(s, a, &ma, &mb))
                .map(|s| s.id)
                .collect();
            let sb: Vec<usize> = g
                .segments
                .iter()
                .filter(|s| own(s, b, &mb, &ma))
                .map(|s| s.id)
                .collect();
            let apart = sa.iter().any(|x| sb.iter().any(|y| x != y));
            n += 1;
            if apart {
                ok += 1;
            } else {
                failures += &format!(
                    "{layout:?} frame {i}: {:?} pair {}+{} (tops {:.3}, {:.3}) not apart: own \
                     segments {sa:?} / {sb:?}\n{}",
                    r.kind,
                    r.a,
                    r.b,
                    a.top_height_m,
                    b.top_height_m,
                    describe(&f, &g)
                );
            }
        }
    }
    (ok, n, failures)
}

/// Whether object `k`'s mask touches another object's mask or the image border.
fn isolated_in_view(f: &TabletopFrame, k: usize) -> bool {
    let (w, h) = (f.depth.width, f.depth.height);
    let m = f.mask.as_raw();
    let v = f.objects[k].mask_value;
    let b = f.objects[k].bbox;
    if b.x0 < 2.0 || b.y0 < 2.0 || b.x1 > (w - 2) as f32 || b.y1 > (h - 2) as f32 {
        return false;
    }
    (0..w * h).all(|i| {
        m[i] != v || {
            let (x, y) = (i % w, i / w);
            [
                (x + 1, y),
                (x.wrapping_sub(1), y),
                (x, y + 1),
                (x, y.wrapping_sub(1)),
            ]
            .iter()
            .all(|&(a, c)| a >= w || c >= h || m[c * w + a] < 2 || m[c * w + a] == v)
        }
    })
}

/// Item 2: on isolated boxes standing on the table, fully in view and touching nothing, the
/// best-matching segment measures the box. The true table is given as the support, so that
/// this tests the measurements, not the plane search (see
/// [`a_raised_copy_of_the_table_is_not_a_support`] for what an estimated plane can do).
/// - Height above the support and `extent_m[2]`: within 1.5 cm of the true top height.
/// - Centroid: within 2 cm of the mean of the object's visible points (back-projected from
///   the frame's depth under its ground-truth mask): the segment sees the visible surface,
///   not the solid, so the solid's centroid is not the oracle.
/// - Footprint: the camera is above the table looking down, so an unoccluded box's top face
///   is seen whole and the visible points span the whole footprint; the visible points all
///   lie inside it. So the larger extent is at most the footprint's diagonal (any axis), and
///   when the box is clearly oblong (sides differ by ≥ 25 %, so that the principal axes are
///   the box's sides) the larger extent is within 2 cm of the longer side and the smaller one
///   within 2 cm of the shorter. (A near-square footprint has no stable principal axes; its
///   spread along a diagonal can exceed the side.)
#[test]
fn an_isolated_box_is_measured() {
    let (mut n, mut oblong) = (0, 0);
    let (mut max_dh, mut max_dc, mut max_dl, mut max_dw) = (0.0f32, 0.0f32, 0.0f32, 0.0f32);
    let mut lines = String::new();
    let mut bad = String::new();
    for i in 0..12 {
        let f = frame(Layout::Isolated, i);
        let g = SceneGeometry::analyse(
            Some(&f.depth),
            &f.camera,
            Some(f.table),
            &SceneParams::default(),
        );
        let (w, cam) = (f.depth.width, f.camera);
        for (k, o) in f.objects.iter().enumerate() {
            let Solid::Cuboid { size, .. } = o.solid else {
                continue;
            };
            if o.support != Support::Table || o.area < 400 || !isolated_in_view(&f, k) {
                continue;
            }
            let (iou, id) = best_iou(&g, &o.bbox);
            if iou < 0.7 {
                bad += &format!("frame {i} box {k} best IoU {iou}\n{}", describe(&f, &g));
                continue;
            }
            let s = &g.segments[id.unwrap()];
            // The oracle: mean of the visible points.
            let mut sum = [0.0f64; 3];
            let mut cnt = 0.0f64;
            for (j, &m) in object_mask(&f, k).iter().enumerate() {
                let z = f.depth.data[j];
                if m && z > 0.0 {
                    let p = cam.backproject((j % w) as f32, (j / w) as f32, z);
                    for (acc, v) in sum.iter_mut().zip(p) {
                        *acc += v as f64;
                    }
                    cnt += 1.0;
                }
            }
            let mean = sum.map(|v| (v / cnt) as f32);
            let dc = (0..3)
                .map(|c| (s.centroid_m[c] - mean[c]).powi(2))
                .sum::<f32>()
                .sqrt();
            let dh = (s.height_above_support_m - o.top_height_m).abs();
            let (long, short) = (size[0].max(size[1]), size[0].min(size[1]));
            let diag = (long * long + short * short).sqrt();
            n += 1;
            max_dh = max_dh.max(dh);
            max_dc = max_dc.max(dc);
            lines += &format!(
                "frame {i} box {k}: size {size:?} extent {:?} height err {dh:.4} centroid err \
                 {dc:.4}\n",
                s.extent_m
            );
            let mut ok = dh <= 0.015
                && (s.extent_m[2] - o.top_height_m).abs() <= 0.015
                && dc <= 0.02
                && s.extent_m[0] <= diag + 0.01;
            if long >= 1.25 * short {
                oblong += 1;
                let (dl, dw) = (s.extent_m[0] - long, s.extent_m[1] - short);
                max_dl = max_dl.max(dl.abs());
                max_dw = max_dw.max(dw.abs());
                ok &= dl.abs() <= 0.02 && dw.abs() <= 0.02;
            }
            if !ok {
                bad += &format!("frame {i} box {k} out of tolerance (see above)\n");
            }
        }
    }
    println!(
        "{n} boxes ({oblong} oblong): max height err {max_dh:.4}, centroid err {max_dc:.4}, \
         long side err {max_dl:.4}, short side err {max_dw:.4}\n{lines}"
    );
    assert!(bad.is_empty(), "{lines}{bad}");
    assert!(
        n >= 5 && oblong >= 2,
        "only {n} boxes, {oblong} oblong\n{lines}"
    );
}

fn angle_deg(a: [f32; 4], b: [f32; 4]) -> f32 {
    (a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

/// Item 3: the first support plane is the table: normal within 2°, offset within 1 cm.
/// A stereo camera's hole (no texture to match) cut as a 3-pixel column of missing depth
/// through the middle of every isolated object splits its connected component in two (the
/// occlusion merges offer the halves together, but as a guess); with the default gap filling
/// ([`gaps::GapFill::DEFAULT`]) the object is one component again, measured as before.
#[test]
fn a_short_hole_across_an_object_is_bridged() {
    let (mut n, mut whole_off, mut whole_on) = (0, 0, 0);
    let mut bad = String::new();
    for i in 0..12 {
        let f = frame(Layout::Isolated, i);
        for (k, o) in f.objects.iter().enumerate() {
            if o.support != Support::Table || o.area < 400 || !isolated_in_view(&f, k) {
                continue;
            }
            let (w, h) = (f.depth.width, f.depth.height);
            let cx = ((o.bbox.x0 + o.bbox.x1) / 2.0) as usize;
            let mut holed = f.depth.clone();
            for y in 0..h {
                for x in cx.saturating_sub(1)..(cx + 2).min(w) {
                    holed.data[y * w + x] = 0.0;
                }
            }
            let run = |gaps: gaps::GapFill| {
                let p = SceneParams {
                    gaps,
                    ..SceneParams::default()
                };
                SceneGeometry::analyse(Some(&holed), &f.camera, Some(f.table), &p)
            };
            n += 1;
            let (off, on) = (run(gaps::GapFill::OFF), run(gaps::GapFill::DEFAULT));
            assert_eq!(
                on.gaps,
                gaps::GapFill::DEFAULT,
                "the scene keeps its setting"
            );
            // Best box IoU of a whole connected component, and its id.
            let component = |g: &SceneGeometry| {
                g.segments
                    .iter()
                    .enumerate()
                    .filter(|(_, s)| s.kind == SegmentKind::Component)
                    .map(|(id, s)| (s.bbox.iou(&o.bbox), Some(id)))
                    .fold((0.0f32, None), |a, b| if b.0 > a.0 { b } else { a })
            };
            if component(&off).0 >= 0.7 {
                whole_off += 1;
            }
            let (iou, id) = component(&on);
            if iou < 0.7 {
                bad += &format!("frame {i} object {k}: best IoU {iou} with the gap filled\n");
                continue;
            }
            whole_on += 1;
            let s = &on.segments[id.unwrap()];
            let dh = (s.height_above_support_m - o.top_height_m).abs();
            if dh > 0.015 {
                bad += &format!("frame {i} object {k}: height error {dh} m\n");
            }
        }
    }
    assert!(n >= 5, "only {n} isolated objects");
    assert!(bad.is_empty(), "{bad}");
    assert_eq!(whole_on, n);
    // The hole does cut: without filling, most objects' components fall apart.
    assert!(
        whole_off * 2 < n,
        "{whole_off} of {n} objects whole without filling"
    );
}

#[test]
fn the_table_is_the_first_support_plane() {
    let mut worst = (0.0f32, 0.0f32);
    for layout in LAYOUTS {
        for i in 0..3 {
            let f = frame(layout, i);
            let g = analyse(&f);
            assert!(!g.planes.is_empty(), "{}", describe(&f, &g));
            let (p, t) = (g.planes[0].plane.coeffs, f.table.coeffs);
            let (da, dd) = (angle_deg(p, t), (p[3] - t[3]).abs());
            worst = (worst.0.max(da), worst.1.max(dd));
            assert!(!g.planes[0].given);
            assert!(da < 2.0 && dd < 0.01, "{da}° {dd} m\n{}", describe(&f, &g));
        }
    }
    println!("worst table plane: {:.3}°, {:.4} m", worst.0, worst.1);
}

/// Was a bug (support.rs, sequential RANSAC; fixed by rejecting a later plane parallel to an
/// earlier one and at most `max_raise_m` above it): after the table's inliers are removed, the second
/// RANSAC plane can be a copy of the table raised onto the objects' top faces (plus the wall
/// strip), tilted a few degrees: its ~5 % of the frame passes `min_frame_fraction`. Seed 0,
/// 320×240, frames 0–5 of the four layouts: 14 of 24 frames have such a plane (0.9–23° off
/// the table, 7–38 cm above it in offset). Isolated frame 4, plane 1 is 15.5 cm above the table and 2.7° off it (493
/// sampled inliers); Touching 4, 15.8 cm and 3.5°; Stacked 4, 16.8 cm and 10°;
/// CylinderAgainstBox 5, 8.7 cm and 1.9°. `segments` then gives each object pixel "the lowest
/// support it stands in the band above": a box's top face goes to the raised plane and its
/// front face to the table, and as `jump_ok` links only pixels of one support, the box is cut
/// into two components (Isolated 4: box 0 found at IoU 0.61 only; CylinderAgainstBox 5: the
/// mug merged with the box's front face). The scenes hold only the table and the floor (and a
/// wall, no support): every plane found must be one of those two. A fix might reject a later
/// plane that is near-parallel to an earlier one and lies within the object height band above
/// it when its inliers are not one connected surface, or assign a point to the support whose
/// hull it lies in and that is found first; that is for the owner of support.rs.
#[test]
fn a_raised_copy_of_the_table_is_not_a_support() {
    let mut bad = String::new();
    for layout in LAYOUTS {
        for i in 0..FRAMES {
            let f = frame(layout, i);
            let g = analyse(&f);
            for (k, pl) in g.planes.iter().enumerate() {
                let c = pl.plane.coeffs;
                let is =
                    |t: &Plane| angle_deg(c, t.coeffs) < 3.0 && (c[3] - t.coeffs[3]).abs() < 0.03;
                if !is(&f.table) && !is(&f.other_planes[0]) {
                    bad += &format!(
                        "{layout:?} frame {i}: plane {k} {c:?} is {:.3} m above the table, {:.1}° off\n",
                        f.table.coeffs[3] - c[3],
                        angle_deg(c, f.table.coeffs)
                    );
                }
            }
        }
    }
    assert!(bad.is_empty(), "{bad}");
}

/// Item 3: a given plane is used as given, the only support; objects are still found on it.
#[test]
fn a_given_plane_is_used_as_given() {
    let f = frame(Layout::Isolated, 1);
    let p = SceneParams::default();
    let g = SceneGeometry::analyse(Some(&f.depth), &f.camera, Some(f.table), &p);
    assert_eq!(g.planes.len(), 1);
    assert!(g.planes[0].given);
    assert_eq!(g.planes[0].plane, f.table);
    assert_invariants(&g, f.depth.width, f.depth.height, &p);
    for o in f.objects.iter().filter(|o| o.area >= MIN_AREA) {
        assert!(best_iou(&g, &o.bbox).0 >= 0.5, "{}", describe(&f, &g));
    }
}

/// Deterministic Gaussian noise for hand-made depth maps.
struct Noise(u64);

impl Noise {
    fn unit(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 40) as f32 + 0.5) / (1u64 << 24) as f32
    }
    fn gauss(&mut self) -> f32 {
        let (a, b) = (self.unit(), self.unit());
        (-2.0 * a.ln()).sqrt() * (std::f32::consts::TAU * b).cos()
    }
}

/// Depth of the table plane alone seen from `cam_h` metres above it, pitched down by
/// `pitch_deg` (no objects), Kinect-like noise; the plane `[n, d]`, normal up.
fn table_only(w: usize, h: usize, cam_h: f32, pitch_deg: f32) -> (Depth, Camera, Plane) {
    let cam = Camera::kinect_default(w, h);
    let p = pitch_deg.to_radians();
    let up = [0.0, -p.cos(), -p.sin()];
    let mut noise = Noise(7);
    let data = (0..w * h)
        .map(|i| {
            let r = cam.backproject((i % w) as f32, (i / w) as f32, 1.0);
            let den = up[0] * r[0] + up[1] * r[1] + up[2] * r[2];
            let z = -cam_h / den;
            if den < 0.0 && z < 4.0 {
                z + 0.0015 * z * z * noise.gauss()
            } else {
                0.0
            }
        })
        .collect();
    let plane = Plane::new([up[0], up[1], up[2], cam_h]).unwrap();
    (Depth::from_metres(w, h, data), cam, plane)
}

/// Item 4: no depth: nothing (and no label image: without depth there is no image size).
#[test]
fn no_depth_gives_nothing() {
    let g = SceneGeometry::analyse(
        None,
        &Camera::kinect_default(64, 48),
        None,
        &SceneParams::default(),
    );
    assert!(g.planes.is_empty() && g.segments.is_empty() && g.labels.is_empty());
}

/// Item 4: all-zero depth: no planes, no segments, an empty label image of the right size.
#[test]
fn all_zero_depth_gives_nothing() {
    let (w, h) = (320, 240);
    let p = SceneParams::default();
    let g = SceneGeometry::analyse(
        Some(&Depth::missing(w, h)),
        &Camera::kinect_default(w, h),
        None,
        &p,
    );
    assert!(g.planes.is_empty() && g.segments.is_empty());
    assert_invariants(&g, w, h, &p);
    assert!(g.labels.iter().all(Option::is_none));
}

/// Item 4: a table with nothing on it: one support plane, the table, and no segments.
#[test]
fn an_empty_table_gives_a_plane_and_no_segments() {
    let (w, h) = (320, 240);
    let (depth, cam, truth) = table_only(w, h, 0.6, 45.0);
    let p = SceneParams::default();
    let g = SceneGeometry::analyse(Some(&depth), &cam, None, &p);
    assert_invariants(&g, w, h, &p);
    assert!(!g.planes.is_empty());
    let (a, d) = (
        angle_deg(g.planes[0].plane.coeffs, truth.coeffs),
        (g.planes[0].plane.coeffs[3] - truth.coeffs[3]).abs(),
    );
    assert!(a < 2.0 && d < 0.01, "{:?} vs {truth:?}", g.planes[0].plane);
    assert!(g.segments.is_empty(), "{:#?}", g.segments);
}

/// Item 4: a camera facing a wall (a fronto-parallel plane, with noise): walls are not
/// supports, so no plane and no segments.
#[test]
fn a_wall_is_no_support() {
    let (w, h) = (320, 240);
    let mut noise = Noise(3);
    let data = (0..w * h)
        .map(|_| 1.5 + 0.0015 * 2.25 * noise.gauss())
        .collect();
    let depth = Depth::from_metres(w, h, data);
    let p = SceneParams::default();
    let g = SceneGeometry::analyse(Some(&depth), &Camera::kinect_default(w, h), None, &p);
    assert_invariants(&g, w, h, &p);
    assert!(g.planes.is_empty(), "{:?}", g.planes);
    assert!(g.segments.is_empty());
}

/// Item 4: the table seen edge-on: the camera at table height, pitch 0, so the table is the
/// single image row through the principal point (at 1 m); a wall at 2 m above the horizon and
/// the floor 0.7 m below the table below it. Whatever comes out must be consistent, with and
/// without the edge-on table given as the support.
#[test]
fn an_edge_on_table_does_not_break_anything() {
    let (w, h) = (320, 241);
    let cam = Camera::kinect_default(w, h); // cy = 120 exactly
    let data = (0..w * h)
        .map(|i| {
            let v = (i / w) as f32;
            if v == cam.cy {
                1.0
            } else if v > cam.cy {
                (0.7 * cam.fy / (v - cam.cy)).min(2.0)
            } else {
                2.0
            }
        })
        .collect();
    let depth = Depth::from_metres(w, h, data);
    let p = SceneParams::default();
    let g = SceneGeometry::analyse(Some(&depth), &cam, None, &p);
    assert_invariants(&g, w, h, &p);
    let edge_on = Plane::new([0.0, -1.0, 0.0, 0.0]).unwrap();
    let g = SceneGeometry::analyse(Some(&depth), &cam, Some(edge_on), &p);
    assert_invariants(&g, w, h, &p);
    // One row of 241 lies on it, fewer than `min_given_fraction`: ignored (issue 28 item 4).
    assert!(g.planes.iter().all(|q| !q.given));
}

/// Item 4: `Depth::from_metres` turns NaN, ±inf, negative, tiny and huge values into missing
/// ones; a frame with 5 % of its pixels so spoilt still yields the table and its objects.
#[test]
fn invalid_depth_values_are_sanitised_and_harmless() {
    let f = frame(Layout::Isolated, 2);
    let (w, h) = (f.depth.width, f.depth.height);
    let bad = [
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        -1.0,
        1e30,
        1e-9,
        f32::MAX,
    ];
    // 5 % of the pixels, scattered (a hash of the index; every 20th pixel in raster order
    // would be whole missing columns at this width, which cut objects into strips).
    let spoilt = |i: usize| ((i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 32) % 20 == 7;
    let mut data = f.depth.data.clone();
    let mut n = 0;
    for (i, z) in data.iter_mut().enumerate() {
        if spoilt(i) {
            *z = bad[n % bad.len()];
            n += 1;
        }
    }
    assert!((n as f32 / data.len() as f32 - 0.05).abs() < 0.005, "{n}");
    let depth = Depth::from_metres(w, h, data.clone());
    assert!(depth.data.iter().all(|&z| z == 0.0 || Depth::is_valid(z)));
    let p = SceneParams::default();
    let g = SceneGeometry::analyse(Some(&depth), &f.camera, None, &p);
    assert_invariants(&g, w, h, &p);
    assert!(!g.planes.is_empty());
    for o in f.objects.iter().filter(|o| o.area >= MIN_AREA) {
        assert!(best_iou(&g, &o.bbox).0 >= 0.5, "{}", describe(&f, &g));
    }
}

/// Item 4: the same spoilt values put straight into a `Depth` (its fields are public, so the
/// sanitising constructor can be bypassed): no panic, and the result is consistent.
#[test]
fn unsanitised_invalid_depth_does_not_panic() {
    let f = frame(Layout::Isolated, 2);
    let (w, h) = (f.depth.width, f.depth.height);
    let bad = [
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        -1.0,
        1e30,
        f32::MAX,
    ];
    let mut depth = f.depth.clone();
    for (i, z) in depth.data.iter_mut().enumerate() {
        if i % 20 == 7 {
            *z = bad[(i / 20) % bad.len()];
        }
    }
    let p = SceneParams::default();
    let g = SceneGeometry::analyse(Some(&depth), &f.camera, None, &p);
    assert_invariants(&g, w, h, &p);
}

/// A support given as the plane 1 m in front of the camera (`height = 1 − z`), so that depth
/// 0.9 m is 10 cm above it: a way to make object pixels on any image, however small.
fn wall_support() -> Plane {
    Plane::new([0.0, 0.0, -1.0, 1.0]).unwrap()
}

/// Item 4: tiny and one-pixel-wide images, with estimated planes and with a given support
/// that puts every pixel 10 cm above it: no panic, consistent results. No point lies on that
/// support, so it is ignored (issue 28 item 4): a flat wall of depth has no segment.
/// (`odd_sizes_map_back_to_the_image` checks a segment's box clipped to the image.)
#[test]
fn tiny_and_thin_images() {
    let p = SceneParams::default();
    for (w, h) in [
        (1, 1),
        (3, 2),
        (2, 3),
        (7, 5),
        (1, 240),
        (240, 1),
        (1, 2),
        (5, 7),
    ] {
        let cam = Camera::kinect_default(w, h);
        for z in [0.0, 0.9, 1.5] {
            let depth = Depth::from_metres(w, h, vec![z; w * h]);
            let g = SceneGeometry::analyse(Some(&depth), &cam, None, &p);
            assert_invariants(&g, w, h, &p);
            let g = SceneGeometry::analyse(Some(&depth), &cam, Some(wall_support()), &p);
            assert_invariants(&g, w, h, &p);
            // Every pixel 10 cm above the given plane: no point lies on it, so it is ignored
            // (issue 28 item 4) and the segments are the estimated planes' (none).
            assert!(g.planes.iter().all(|q| !q.given));
            assert!(g.segments.is_empty(), "{w}×{h} at {z}: {:#?}", g.segments);
        }
    }
}

/// Item 4: odd sizes: a 641×481 image whose bottom-right 41×41 corner is 10 cm above a given
/// support: the mapped-back segment is exactly that corner, clipped to the image; and a
/// 641×481 table-top frame gives a consistent result.
#[test]
fn odd_sizes_map_back_to_the_image() {
    let (w, h) = (641, 481);
    let p = SceneParams::default();
    let data = (0..w * h)
        .map(|i| {
            if i % w >= 600 && i / w >= 440 {
                0.9
            } else {
                1.0
            }
        })
        .collect();
    let depth = Depth::from_metres(w, h, data);
    let g = SceneGeometry::analyse(
        Some(&depth),
        &Camera::kinect_default(w, h),
        Some(wall_support()),
        &p,
    );
    assert_invariants(&g, w, h, &p);
    assert_eq!(g.segments.len(), 1, "{:#?}", g.segments);
    let s = &g.segments[0];
    assert_eq!(
        (s.bbox.x0, s.bbox.y0, s.bbox.x1, s.bbox.y1),
        (600.0, 440.0, 641.0, 481.0)
    );
    assert_eq!(s.pixels, 41 * 41);
    let f = generate_tabletop(
        &TabletopConfig {
            width: 641,
            height: 481,
            ..config(Layout::Mixed, 5)
        },
        3,
    );
    let g = analyse(&f);
    assert_invariants(&g, w, h, &p);
    assert!(!g.segments.is_empty(), "{}", describe(&f, &g));
}

/// Item 5: the same frame twice gives the same result (but for the time taken).
#[test]
fn analysis_is_deterministic() {
    for layout in [Layout::Touching, Layout::Mixed] {
        let f = frame(layout, 4);
        let (mut a, mut b) = (analyse(&f), analyse(&f));
        a.ms = 0.0;
        b.ms = 0.0;
        assert_eq!(a, b);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(12))]
    /// Item 6: the invariants of [`check_invariants`] on random table-top frames, at random
    /// analysis resolutions.
    #[test]
    fn random_frames_keep_the_invariants(seed in any::<u64>(), index in 0usize..1000, k in 1usize..=3) {
        let f = generate_tabletop(&config(Layout::Mixed, seed), index);
        let p = SceneParams { downsample: k, ..SceneParams::default() };
        let g = SceneGeometry::analyse(Some(&f.depth), &f.camera, None, &p);
        if let Err(e) = check_invariants(&g, f.depth.width, f.depth.height, &p) {
            return Err(TestCaseError::fail(e));
        }
    }
}

/// A camera of another resolution sees the same objects: one noise-free scene rendered at
/// 320×240, 640×480 and 1280×960 gives the same segments (boxes in proportion) and about the
/// same shape descriptors, because the scene stage and the descriptor take their pixel step
/// from the focal length ([`grid_step`]: 1, 2 and 4 here, so all three are analysed at about
/// 320×240), and the descriptor's step from the focal length and the depth. The renderings sample slightly different rays, and a ratio over a near-zero
/// extent can jump, so a few values may differ: at most 2 % of them.
#[test]
fn another_resolution_gives_the_same_segments_and_shapes() {
    use depthprior::scene::shape::{describe, N_SHAPE, SIZE_FEATURES};
    let cam = |f: f32| depthprior::geometry::Camera::new(f, f, 0.0, 0.0).unwrap();
    assert_eq!(
        (
            grid_step(&cam(262.5)),
            grid_step(&cam(525.0)),
            grid_step(&cam(1050.0))
        ),
        (1, 2, 4)
    );
    let (mut values, mut off) = (0usize, Vec::new());
    for index in 0..4 {
        let at = |w: u32, h: u32| {
            generate_tabletop(
                &TabletopConfig {
                    width: w,
                    height: h,
                    seed: 11,
                    layout: Layout::Mixed,
                    noise: false,
                    ..Default::default()
                },
                index,
            )
        };
        let frames = [at(320, 240), at(640, 480), at(1280, 960)];
        let shapes = |f: &TabletopFrame| -> Vec<(depthprior::geometry::BBox, [f32; N_SHAPE])> {
            let g =
                SceneGeometry::analyse(Some(&f.depth), &f.camera, None, &SceneParams::default());
            g.segments
                .iter()
                .filter_map(|s| {
                    let plane = g.planes.get(s.support)?.plane;
                    Some((
                        s.bbox,
                        describe(&f.depth, &f.gray, &f.camera, &plane, s, &g.gaps)?,
                    ))
                })
                .collect()
        };
        let reference = shapes(&frames[1]);
        assert!(
            !reference.is_empty(),
            "frame {index}: no segment at 640×480"
        );
        for f in [&frames[0], &frames[2]] {
            let (w, s) = (f.depth.width, f.depth.width as f32 / 640.0);
            let other = shapes(f);
            assert_eq!(other.len(), reference.len(), "frame {index} at {w}");
            for (b, x) in &reference {
                let scaled =
                    depthprior::geometry::BBox::new(b.x0 * s, b.y0 * s, b.x1 * s, b.y1 * s);
                let (iou, y) = other
                    .iter()
                    .map(|(ob, y)| (ob.iou(&scaled), y))
                    .max_by(|a, b| a.0.total_cmp(&b.0))
                    .expect("segments");
                assert!(iou >= 0.8, "frame {index} at {w}: best IoU {iou}");
                for k in 0..N_SHAPE {
                    let (a, b) = (x[k], y[k]);
                    if SIZE_FEATURES.contains(&k) {
                        // Metres: within 1 cm or 5 %.
                        assert!(
                            (a - b).abs() <= 0.01f32.max(0.05 * a),
                            "frame {index} at {w}: size {k} is {b} m against {a} m at 640×480"
                        );
                    }
                    values += 1;
                    if (a - b).abs() > 0.05f32.max(0.05 * a.abs()) {
                        off.push(format!("frame {index} at {w}: value {k} {b} against {a}"));
                    }
                }
            }
        }
    }
    assert!(
        off.len() * 50 <= values,
        "{} of {values} values differ:\n{}",
        off.len(),
        off.join("\n")
    );
}

/// The table of [`table_only`] with a `n × n` grid of small blocks standing on it: every
/// pixel whose table point falls in a block's square footprint (side `side` metres, centres
/// `pitch` metres apart, around the point 0.9 m ahead on the table) is raised toward the
/// camera by the block's height, 4 cm (a fronto-parallel stand-in for a block's top and
/// front, enough for the scene stage to see an object).
fn table_with_blocks(n: usize, side: f32, pitch: f32) -> (Depth, Camera) {
    let (d, c, _) = table_with_labelled_blocks(n, side, pitch);
    (d, c)
}

/// [`table_with_blocks`], with each pixel's block (`column + n · row` of the grid, `None` on
/// the table or off it).
fn table_with_labelled_blocks(
    n: usize,
    side: f32,
    pitch: f32,
) -> (Depth, Camera, Vec<Option<usize>>) {
    let (w, h) = (640, 480);
    let (depth, cam, plane) = table_only(w, h, 0.6, 45.0);
    let up = [plane.coeffs[0], plane.coeffs[1], plane.coeffs[2]];
    // Table axes: `fwd` along the table away from the camera, `right` across it.
    let right = [1.0f32, 0.0, 0.0];
    let fwd = [
        up[1] * right[2] - up[2] * right[1],
        up[2] * right[0] - up[0] * right[2],
        up[0] * right[1] - up[1] * right[0],
    ];
    let fwd = if fwd[2] < 0.0 { fwd.map(|v| -v) } else { fwd };
    let (u0, v0) = (w / 2, h * 11 / 20);
    let c = cam.backproject(u0 as f32, v0 as f32, depth.data[v0 * w + u0]);
    let mut block = vec![None; w * h];
    let data: Vec<f32> = (0..w * h)
        .map(|i| {
            let z = depth.data[i];
            if z <= 0.0 {
                return z;
            }
            let p = cam.backproject((i % w) as f32, (i / w) as f32, z);
            let d = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
            let (a, b) = (
                d[0] * right[0] + d[1] * right[1] + d[2] * right[2],
                d[0] * fwd[0] + d[1] * fwd[1] + d[2] * fwd[2],
            );
            let half = n as f32 * pitch / 2.0;
            let (ga, gb) = ((a + half) / pitch, (b + half) / pitch);
            let inside = (0.0..n as f32).contains(&ga)
                && (0.0..n as f32).contains(&gb)
                && ga.fract() * pitch < side
                && gb.fract() * pitch < side;
            if inside {
                block[i] = Some(ga as usize + n * gb as usize);
                // 4 cm nearer along the ray: points 1.2–50 cm above the table.
                z * (1.0 - 0.04 / z.max(0.1)).max(0.5)
            } else {
                z
            }
        })
        .collect();
    (Depth::from_metres(w, h, data), cam, block)
}

/// Issue 26, bad input: 200 objects in a frame. No fixed cap hides them any more (15 until
/// session 14), and the answer stays bounded by [`MAX_SEGMENTS`].
#[test]
fn two_hundred_objects_are_all_offered_and_bounded() {
    let (depth, cam) = table_with_blocks(15, 0.03, 0.045);
    let p = SceneParams::default();
    let g = SceneGeometry::analyse(Some(&depth), &cam, None, &p);
    assert_invariants(&g, 640, 480, &p);
    let comps = g
        .segments
        .iter()
        .filter(|s| s.kind == SegmentKind::Component)
        .count();
    assert!(comps > 100, "only {comps} components of 225 blocks");
    assert!(g.segments.len() <= segments::MAX_SEGMENTS);
}

/// Issue 26, bad input: a frame that is all small pieces (every pixel of the table raised
/// or not at random) and a wall of boxes filling the view: bounded, no panic.
#[test]
fn noise_and_a_wall_of_boxes_are_bounded() {
    let (w, h) = (640, 480);
    let (depth, cam, _) = table_only(w, h, 0.6, 45.0);
    let mut noise = Noise(11);
    let data: Vec<f32> = depth
        .data
        .iter()
        .map(|&z| {
            if z > 0.0 && noise.gauss() > 0.0 {
                z * 0.95
            } else {
                z
            }
        })
        .collect();
    let p = SceneParams::default();
    let noisy = Depth::from_metres(w, h, data);
    let g = SceneGeometry::analyse(Some(&noisy), &cam, None, &p);
    assert_invariants(&g, w, h, &p);
    assert!(g.segments.len() <= segments::MAX_SEGMENTS);
    // A wall of boxes: blocks 10 cm wide, 1 cm apart, across the whole view.
    let (wall, cam) = table_with_blocks(40, 0.1, 0.11);
    let g = SceneGeometry::analyse(Some(&wall), &cam, None, &p);
    assert_invariants(&g, w, h, &p);
    assert!(g.segments.len() <= segments::MAX_SEGMENTS);
}

/// Issue 26, bad input: focal lengths of 50 and 5000 pixels. The analysis step follows the
/// focal length (1 and 19 here), and the stage answers without panicking.
#[test]
fn extreme_focal_lengths_are_analysed() {
    let (w, h) = (320, 240);
    let (depth, _, _) = table_only(w, h, 0.6, 45.0);
    for f in [50.0f32, 5000.0] {
        let cam = Camera::new(f, f, 159.5, 119.5).unwrap();
        let p = SceneParams::default();
        let g = SceneGeometry::analyse(Some(&depth), &cam, None, &p);
        assert_invariants(&g, w, h, &p);
        assert!(g.segments.len() <= segments::MAX_SEGMENTS);
    }
    let cam = |f: f32| Camera::new(f, f, 0.0, 0.0).unwrap();
    assert_eq!((grid_step(&cam(50.0)), grid_step(&cam(5000.0))), (1, 19));
}

/// Recall at box IoU 0.5 over the objects of `frames` dense synthetic table tops at 320×240
/// (noise on), with `p`: (found, objects).
fn dense_recall(frames: usize, p: &SceneParams) -> (usize, usize) {
    let cfg = config(Layout::Dense, 7);
    let (mut found, mut n) = (0, 0);
    for i in 0..frames {
        let f = generate_tabletop(&cfg, i);
        let g = SceneGeometry::analyse(Some(&f.depth), &f.camera, None, p);
        assert_invariants(&g, f.depth.width, f.depth.height, p);
        for o in f.objects.iter().filter(|o| o.area >= MIN_AREA) {
            n += 1;
            found += (best_iou(&g, &o.bbox).0 >= 0.5) as usize;
        }
    }
    (found, n)
}

/// Issue 26 item 2: touching, leaning and stacked objects are one component, since depth is
/// continuous where they meet, but they meet in a valley: the convex pieces, cut at concave
/// creases only (LCCP's criterion on pixels 2 apart), separate them, where the crease parts
/// (cut at every crease, so faces) and their pairwise merges did not. On 16 dense frames at
/// 320×240 the convex pieces must find more objects than the same segmentation without them
/// (the concave threshold at 180°, never reached), and at least 75 % of all.
///
/// Measured (2026-12-23): 220 of 253 objects with the pieces, 209 without. The gain is
/// larger at 640×480 (`eval --proposals` on `synth --tabletop dense --count 40`: recall
/// 0.741 without, 0.843 with, `docs/accuracy.md`), where the objects span more pixels.
#[test]
fn convex_pieces_separate_objects_that_touch() {
    let on = SceneParams::default();
    let mut off = SceneParams::default();
    off.segments.concave_deg = 180.0;
    let (with, n) = dense_recall(16, &on);
    let (without, _) = dense_recall(16, &off);
    println!("dense recall@0.5: {with}/{n} with convex pieces, {without}/{n} without");
    assert!(with > without, "{with} with, {without} without, of {n}");
    assert!(4 * with >= 3 * n, "{with} of {n}");
}

/// The instance map of a synthetic frame in the grouping's convention: 0 = none, else the
/// mask value (object `k` is `k + 2`, never [`grouping::IGNORE`]).
fn instances(f: &TabletopFrame) -> Vec<u32> {
    f.mask.pixels().map(|p| p[0] as u32).collect()
}

/// Issue 26 item 2: the learned grouping, fitted on the masks of 12 dense table tops (seed
/// 11), separates touching objects of 16 others (seed 7) that the same segmentation
/// without it merges: more objects found with it, and no more than 3.5 hypotheses per
/// object. Measured (2026-12-23, at 320×240): printed by the test.
#[test]
fn learned_grouping_separates_objects_that_touch() {
    use depthprior::scene::grouping::{fit_logistic, pair_truth, patch_truth, GroupingModel};
    let train_cfg = config(Layout::Dense, 11);
    let p = SceneParams::default();
    let (mut x, mut y) = (Vec::new(), Vec::new());
    for i in 0..12 {
        let f = generate_tabletop(&train_cfg, i);
        let g = analyse_with_image(&f, &p);
        let truth = patch_truth(&g.patches, &instances(&f), f.depth.width);
        for (q, t) in g
            .patches
            .pairs
            .iter()
            .zip(pair_truth(&g.patches, &truth, 0.7))
        {
            if let Some(t) = t {
                x.push(q.rel);
                y.push(t);
            }
        }
    }
    assert!(
        y.iter().any(|&t| t) && y.iter().any(|&t| !t),
        "both kinds of pair"
    );
    let model = GroupingModel {
        weights: fit_logistic(&x, &y, 1.0),
        threshold: 0.9,
    };
    let mut on = SceneParams::default();
    on.segments.grouping = Some(model);
    let cfg = config(Layout::Dense, 7);
    let (mut with, mut without, mut n, mut hyps) = (0, 0, 0, 0);
    for i in 0..16 {
        let f = generate_tabletop(&cfg, i);
        let look = (Some(&f.gray), Some(&f.rgb));
        let a = SceneGeometry::analyse_rgbd(Some(&f.depth), look.0, look.1, &f.camera, None, &on);
        let b = SceneGeometry::analyse_rgbd(Some(&f.depth), look.0, look.1, &f.camera, None, &p);
        assert_invariants(&a, f.depth.width, f.depth.height, &on);
        hyps += a.segments.len();
        for o in f.objects.iter().filter(|o| o.area >= MIN_AREA) {
            n += 1;
            with += (best_iou(&a, &o.bbox).0 >= 0.5) as usize;
            without += (best_iou(&b, &o.bbox).0 >= 0.5) as usize;
        }
    }
    println!(
        "dense recall@0.5: {with}/{n} with the learned grouping, {without}/{n} without; {:.2} hypotheses per object",
        hyps as f64 / n as f64
    );
    assert!(with > without, "{with} with, {without} without, of {n}");
    assert!(2 * hyps <= 7 * n, "{hyps} hypotheses for {n} objects");
}

/// Without an image the grouping still runs, on the geometric relations alone (the grey
/// ones are 0), and an image of another size than the depth is ignored, not read out of
/// bounds.
#[test]
fn grouping_without_or_with_a_mismatched_image_is_safe() {
    use depthprior::raster::Gray;
    use depthprior::scene::grouping::{GroupingModel, N_REL, RELATIONS};
    let f = generate_tabletop(&config(Layout::Dense, 7), 0);
    let mut p = SceneParams::default();
    // Joined unless the boundary is concave.
    let mut weights = [0.0; N_REL + 1];
    weights[0] = -10.0;
    weights[N_REL] = 3.0;
    p.segments.grouping = Some(GroupingModel {
        weights,
        threshold: 0.5,
    });
    let none = SceneGeometry::analyse_rgbd(Some(&f.depth), None, None, &f.camera, None, &p);
    let small = Gray::filled(10, 10, 0.0);
    let small_rgb = image::RgbImage::new(10, 10);
    let odd = SceneGeometry::analyse_rgbd(
        Some(&f.depth),
        Some(&small),
        Some(&small_rgb),
        &f.camera,
        None,
        &p,
    );
    assert_eq!(none.segments, odd.segments);
    // The grey relations (4, 5, 10) and the chroma ones (11, 12) are 0 without an image.
    assert!(none
        .patches
        .pairs
        .iter()
        .all(|q| [4, 5, 10, 11, 12].iter().all(|&k| q.rel[k] == 0.0)));
    assert_eq!(RELATIONS[11], "chroma_difference");
    assert_eq!(RELATIONS[12], "boundary_chroma_step");
    assert_invariants(&none, f.depth.width, f.depth.height, &p);
}

/// Bad input for the grouping: grey noise over a table of objects cuts every component into
/// hundreds of small patches (noise of 0–33 grey levels: about half the neighbours differ
/// by more than the patch step; noise over the full range leaves no patch at all, and then
/// nothing is grouped). The stage stays bounded (average linkage over a heap,
/// `MAX_SEGMENTS`) and keeps its invariants.
#[test]
fn a_noise_image_over_dense_objects_is_bounded() {
    use depthprior::raster::Gray;
    use depthprior::scene::grouping::{GroupingModel, N_REL};
    let f = generate_tabletop(&config(Layout::Dense, 7), 1);
    let (w, h) = (f.depth.width, f.depth.height);
    let mut s = 0x9e3779b97f4a7c15u64;
    let noise: Vec<f32> = (0..w * h)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s % 34) as f32
        })
        .collect();
    let gray = Gray {
        width: w,
        height: h,
        data: noise,
    };
    let mut weights = [0.0; N_REL + 1];
    weights[0] = -10.0;
    weights[5] = -2.0;
    weights[N_REL] = 4.0;
    let mut p = SceneParams {
        downsample: 1,
        ..SceneParams::default()
    };
    p.segments.grouping = Some(GroupingModel {
        weights,
        threshold: 0.9,
    });
    let g = SceneGeometry::analyse_rgbd(Some(&f.depth), Some(&gray), None, &f.camera, None, &p);
    println!(
        "{} patches, {} pairs",
        g.patches.pixels.len(),
        g.patches.pairs.len()
    );
    assert!(
        g.patches.pixels.len() > 100,
        "{} patches",
        g.patches.pixels.len()
    );
    assert_invariants(&g, w, h, &p);
    assert!(g.segments.len() <= segments::MAX_SEGMENTS);
}

/// Four blocks side by side with no gap, of one height and one grey but two hues: the
/// depth, the normals and the grey see one surface, the colour four. With the colour image
/// no patch spans both blocks, and the pairs between them have a large chroma difference;
/// without it one patch does span both (so the test would see a colour cut that did
/// nothing). A grouping that separates patches of different chroma then offers each block.
#[test]
fn colour_cuts_patches_that_depth_and_grey_cannot() {
    use depthprior::raster::Gray;
    use depthprior::scene::grouping::{GroupingModel, N_REL};
    // 8 cm blocks on an 8 cm pitch: flush.
    let (depth, cam, block) = table_with_labelled_blocks(2, 0.08, 0.08);
    let (w, h) = (depth.width, depth.height);
    // A 2 × 2 grid in two hues, as a checkerboard: blocks that share a side differ.
    let hue = |b: usize| (b % 2) ^ (b / 2);
    // Luma 115.9 and 117.2: within the grey step; chroma 0.59 apart.
    let rgb = image::RgbImage::from_fn(w as u32, h as u32, |x, y| {
        image::Rgb(match block[y as usize * w + x as usize].map(hue) {
            Some(0) => [200, 80, 80],
            Some(_) => [60, 140, 150],
            None => [100, 100, 100],
        })
    });
    let gray = Gray::from_rgb(&rgb);
    let side = |i: usize| block[i].map(hue);
    let spanning = |g: &SceneGeometry| {
        let s = g.patches.step.max(1);
        g.patches
            .pixels
            .iter()
            .filter(|px| {
                let mut seen = [0usize; 2];
                for &i in px.iter() {
                    let (x, y) = (i as usize % g.patches.width, i as usize / g.patches.width);
                    // The analysis block's centre pixel.
                    let c = (y * s + s / 2).min(h - 1) * w + (x * s + s / 2).min(w - 1);
                    if let Some(k) = side(c) {
                        seen[k] += 1;
                    }
                }
                // Both sides, each by more than the blocks straddling the boundary.
                seen.iter().all(|&c| c > 30)
            })
            .count()
    };
    let mut p = SceneParams::default();
    let grey_only = SceneGeometry::analyse_rgbd(Some(&depth), Some(&gray), None, &cam, None, &p);
    let coloured =
        SceneGeometry::analyse_rgbd(Some(&depth), Some(&gray), Some(&rgb), &cam, None, &p);
    assert!(
        spanning(&grey_only) >= 1,
        "without colour a patch spans both hues"
    );
    assert_eq!(
        spanning(&coloured),
        0,
        "with colour no patch spans both hues"
    );
    let max_chroma = coloured
        .patches
        .pairs
        .iter()
        .map(|q| q.rel[11])
        .fold(0.0f32, f32::max);
    assert!(
        max_chroma > 2.0,
        "chroma difference {max_chroma} (units of 0.1)"
    );
    // Joined unless the chroma differs.
    let mut weights = [0.0; N_REL + 1];
    weights[11] = -10.0;
    weights[N_REL] = 5.0;
    p.segments.grouping = Some(GroupingModel {
        weights,
        threshold: 0.5,
    });
    let g = SceneGeometry::analyse_rgbd(Some(&depth), Some(&gray), Some(&rgb), &cam, None, &p);
    assert_invariants(&g, w, h, &p);
    for b in 0..4 {
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        for (i, _) in block.iter().enumerate().filter(|(_, k)| **k == Some(b)) {
            let (x, y) = (i % w, i / w);
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1));
        }
        let bbox = depthprior::geometry::BBox::new(x0 as f32, y0 as f32, x1 as f32, y1 as f32);
        let (iou, _) = best_iou(&g, &bbox);
        assert!(iou >= 0.7, "block {b}: best IoU {iou}");
    }
}

/// A table seen from `height` metres above it, pitched down `pitch_deg`, by a Kinect-like
/// `w × h` camera, with axis-aligned boxes `[lo, hi]` in (right, forward, up) metres from the
/// camera's foot on the table (a slab ray-caster), and depth noise σ = k·z² when `noise`
/// = (seed, k) is given (a Kinect's k is about 0.0015). Returns the depth (0 beyond 4 m), the camera, the table and the box
/// each pixel sees.
fn box_world(
    (w, h): (usize, usize),
    height: f32,
    pitch_deg: f32,
    boxes: &[([f32; 3], [f32; 3])],
    noise: Option<(u64, f32)>,
) -> (Depth, Camera, Plane, Vec<Option<usize>>) {
    let cam = Camera::kinect_default(w, h);
    let th = pitch_deg.to_radians();
    // World axes in the camera frame: right, horizontal forward, up.
    let (r, f, up) = (
        [1.0f32, 0.0, 0.0],
        [0.0, -th.sin(), th.cos()],
        [0.0, -th.cos(), -th.sin()],
    );
    let dot = |a: [f32; 3], b: [f32; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let mut rng = noise.map(|(seed, k)| (Noise(seed), k));
    let mut seen = vec![None; w * h];
    let data = (0..w * h)
        .map(|i| {
            let ray = cam.backproject((i % w) as f32, (i / w) as f32, 1.0);
            let d = [dot(ray, r), dot(ray, f), dot(ray, up)];
            let o = [0.0, 0.0, height];
            let mut best = if d[2] < 0.0 {
                -height / d[2]
            } else {
                f32::INFINITY
            };
            for (k, (lo, hi)) in boxes.iter().enumerate() {
                // The ray's interval inside each pair of slabs, intersected.
                let (mut t0, mut t1) = (0.0f32, f32::INFINITY);
                for a in 0..3 {
                    if d[a].abs() < 1e-9 {
                        if o[a] < lo[a] || o[a] > hi[a] {
                            t1 = -1.0;
                        }
                        continue;
                    }
                    let (p, q) = ((lo[a] - o[a]) / d[a], (hi[a] - o[a]) / d[a]);
                    t0 = t0.max(p.min(q));
                    t1 = t1.min(p.max(q));
                }
                if t0 <= t1 && t0 < best {
                    best = t0;
                    seen[i] = Some(k);
                }
            }
            if best >= 4.0 {
                seen[i] = None;
                return 0.0;
            }
            match &mut rng {
                Some((n, k)) => best + *k * best * best * n.gauss(),
                None => best,
            }
        })
        .collect();
    let table = Plane::new([up[0], up[1], up[2], height]).unwrap();
    (Depth::from_metres(w, h, data), cam, table, seen)
}

/// A table crowded with boxes of one height, seen from low over it (0.3 m, pitched down 30°,
/// 160 × 120, no noise): 9 rows of 16 boxes from 0.3 m ahead, 15 cm square and 6 cm high,
/// 2 cm apart, so that the boxes' tops are the largest plane in view. The table they stand
/// on, beneath it, is the support (before session 27 the tops were, and the boxes vanished
/// into the "surface"). Boxes 10 cm apart seen from higher up: the table is the largest
/// plane itself, and is found as before.
#[test]
fn the_table_under_a_crowd_of_boxes_is_the_support_not_their_tops() {
    use depthprior::scene::plane::fit_ransac;
    use depthprior::scene::support::find_support_planes;
    let crowd = |rows: usize, gap: f32| -> Vec<([f32; 3], [f32; 3])> {
        (0..rows)
            .flat_map(|i| {
                (-8..8).map(move |j| {
                    let (x0, y0) = (j as f32 * (0.15 + gap), 0.3 + i as f32 * (0.15 + gap));
                    ([x0, y0, 0.0], [x0 + 0.15, y0 + 0.15, 0.06])
                })
            })
            .collect()
    };
    let angle = |a: &Plane, b: &Plane| angle_deg(a.coeffs, b.coeffs);
    let params = SupportParams {
        step: 2,
        ..SupportParams::default()
    };
    let (depth, cam, table, _) = box_world((160, 120), 0.3, 30.0, &crowd(9, 0.02), None);
    let [a, b, c, d] = table.coeffs;
    let tops = Plane::new([a, b, c, d - 0.06]).unwrap();
    let cloud = PointCloud::new(&depth, &cam);
    // The premise: RANSAC alone finds the tops.
    let first = fit_ransac(&depth, &cam, &params.ransac).unwrap().plane;
    assert!(
        angle(&first, &tops) < 1.0 && (first.coeffs[3] - tops.coeffs[3]).abs() < 0.005,
        "RANSAC's largest plane is not the tops: {first:?}"
    );
    let planes = find_support_planes(&depth, &cam, &cloud, None, &params);
    let p0 = &planes[0].plane;
    assert!(
        angle(p0, &table) < 2.0 && (p0.coeffs[3] - table.coeffs[3]).abs() < 0.01,
        "support {p0:?}, table {table:?}"
    );
    // Nor is the tops plane a second support.
    assert!(
        planes[1..]
            .iter()
            .all(|q| (q.plane.coeffs[3] - tops.coeffs[3]).abs() > 0.03),
        "{planes:?}"
    );
    let (depth, cam, table, _) = box_world((160, 120), 0.8, 55.0, &crowd(6, 0.1), None);
    let cloud = PointCloud::new(&depth, &cam);
    let p0 = find_support_planes(&depth, &cam, &cloud, None, &params)[0].plane;
    assert!(
        angle(&p0, &table) < 1.0 && (p0.coeffs[3] - table.coeffs[3]).abs() < 0.005,
        "{p0:?}"
    );
}

/// A noisy table (σ = 0.012·z², the noisiest of the shape family's training copies: 1.2 cm at
/// 1 m) with a few boxes, seen from 0.8 m pitched down 50°: its points more than the inlier
/// distance beneath it hold a plane of their own, 1–2.5 cm down, on which the table's points
/// "stand". That plane is noise, not a surface beneath the table, and the table stays the
/// support (with no floor on the step, session 27's `support_beneath` moved it down).
#[test]
fn a_noisy_table_is_not_the_tops_of_a_surface_beneath_it() {
    use depthprior::scene::support::find_support_planes;
    let boxes: Vec<([f32; 3], [f32; 3])> = (0..3)
        .map(|j| {
            let x0 = -0.3 + j as f32 * 0.25;
            ([x0, 0.6, 0.0], [x0 + 0.1, 0.7, 0.12])
        })
        .collect();
    let params = SupportParams {
        step: 2,
        ..SupportParams::default()
    };
    for seed in 1..4 {
        let (depth, cam, table, _) = box_world((320, 240), 0.8, 50.0, &boxes, Some((seed, 0.012)));
        let cloud = PointCloud::new(&depth, &cam);
        let p0 = find_support_planes(&depth, &cam, &cloud, None, &params)[0].plane;
        assert!(
            angle_deg(p0.coeffs, table.coeffs) < 2.0
                && (p0.coeffs[3] - table.coeffs[3]).abs() < 0.01,
            "seed {seed}: support {p0:?}, table {table:?}"
        );
    }
}

/// Issue 26, item 2: the visible sides of an object that a nearer one cuts in two (a tin
/// behind a tube) are offered together (`SegmentParams::join_occluded`, with the shipped
/// learned grouping and colour, as the detector runs). On 10 dense table tops the join finds
/// objects that no other hypothesis does, loses none, and each of them through a `merge`.
#[test]
fn an_object_cut_in_two_by_a_nearer_one_is_offered_whole() {
    let grouping = depthprior::model::load_grouping(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/models/grouping.json"
    )))
    .expect("models/grouping.json");
    let cfg = TabletopConfig {
        width: 640,
        height: 480,
        seed: 7,
        layout: Layout::Dense,
        noise: true,
        ..Default::default()
    };
    let (mut gained, mut lost) = (Vec::new(), Vec::new());
    for i in 0..10 {
        let f = generate_tabletop(&cfg, i);
        let run = |join: bool| {
            let mut p = SceneParams::default();
            p.segments.grouping = Some(grouping);
            p.segments.join_occluded = join;
            let g = analyse_with_image(&f, &p);
            assert_invariants(&g, f.depth.width, f.depth.height, &p);
            g
        };
        let (off, on) = (run(false), run(true));
        for (k, o) in f.objects.iter().enumerate().filter(|(_, o)| o.area >= 150) {
            let (a, _) = best_iou(&off, &o.bbox);
            let (b, s) = best_iou(&on, &o.bbox);
            if a < 0.5 && b >= 0.5 {
                let kind = on.segments[s.unwrap()].kind;
                gained.push((i, k, a, b, kind));
            }
            if a >= 0.5 && b < 0.5 {
                lost.push((i, k, a, b));
            }
        }
    }
    assert!(lost.is_empty(), "lost: {lost:?}");
    assert!(!gained.is_empty(), "no object found only by the join");
    assert!(
        gained.iter().all(|g| g.4 == SegmentKind::Merge),
        "gained: {gained:?}"
    );
    println!("gained: {gained:?}");
}
