//! Issue 28, item 1: the object's 3D box ([`depthprior::scene::box3d`]) on ray-cast table tops
//! ([`depthprior::synth::tabletop`], isolated boxes and cylinders with exact 3D ground
//! truth: yaw, size, position), seen by cameras pitched 30°, 45° and 60° at 0.4–0.7 m above the
//! table, with the generator's depth noise. The scene stage finds the table and the
//! segments itself (no plane is given); the box is fitted on each segment's points as the
//! facade fits it.
//!
//! Targets: centre within 1 cm, yaw within 5° (modulo 180° for a box, modulo 90° for a box
//! whose sides differ by less than 10 %, none for a cylinder), every size within 10 %.

use depthprior::scene::box3d::{self, Box3d, Footprint};
use depthprior::scene::{grid_step, SceneGeometry, SceneParams, Segment};
use depthprior::synth::tabletop::{
    generate_tabletop, Layout, Solid, Support, TabletopConfig, TabletopFrame,
};

/// Object `k`'s ground-truth mask, and whether it is fully in view and touches no other
/// object (no occlusion: the camera sees its whole near side).
fn lone_mask(f: &TabletopFrame, k: usize) -> (Vec<bool>, bool) {
    let (w, h) = (f.depth.width, f.depth.height);
    let m = f.mask.as_raw();
    let v = f.objects[k].mask_value;
    let mine: Vec<bool> = m.iter().map(|&x| x == v).collect();
    let b = f.objects[k].bbox;
    let inside = b.x0 >= 2.0 && b.y0 >= 2.0 && b.x1 <= (w - 2) as f32 && b.y1 <= (h - 2) as f32;
    let other = |x: usize, y: usize| m[y * w + x] >= 2 && m[y * w + x] != v;
    let touches = (1..h - 1).any(|y| {
        (1..w - 1).any(|x| {
            mine[y * w + x]
                && (other(x + 1, y) || other(x - 1, y) || other(x, y + 1) || other(x, y - 1))
        })
    });
    (mine, inside && !touches)
}

/// The segment whose mask overlaps `mask` best, with that IoU.
fn best_segment<'g>(g: &'g SceneGeometry, mask: &[bool], w: usize) -> Option<(&'g Segment, f32)> {
    let area = mask.iter().filter(|&&b| b).count();
    g.segments
        .iter()
        .map(|s| {
            let inter = mask
                .iter()
                .enumerate()
                .filter(|&(i, &b)| b && s.contains_pixel(i % w, i / w))
                .count();
            (s, inter as f32 / (area + s.pixels - inter).max(1) as f32)
        })
        .max_by(|a, b| a.1.total_cmp(&b.1))
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm(a: [f32; 3]) -> f32 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

/// Angle between two lines (directions modulo `period` degrees: 180 for a line, 90 for a
/// square's sides), degrees.
fn line_angle(a: [f32; 3], b: [f32; 3], period: f32) -> f32 {
    let c = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]) / (norm(a) * norm(b));
    let t = c.clamp(-1.0, 1.0).acos().to_degrees() % period;
    t.min(period - t)
}

/// One object's errors.
#[derive(Debug)]
struct Errors {
    round: bool,
    footprint: Footprint,
    centre_m: f32,
    yaw_deg: f32,
    /// Relative size errors: length, width, height.
    size: [f32; 3],
    /// The same for the segment's visible-surface facts (`centroid_m` and `extent_m`): the
    /// baseline the box replaces.
    centroid_m: f32,
    extent: [f32; 3],
}

/// The box of object `k` against its ground truth, if it is a lone box or cylinder on the
/// table with a segment (mask IoU ≥ 0.5).
fn measure(f: &TabletopFrame, g: &SceneGeometry, k: usize) -> Option<(Errors, Box3d)> {
    let o = &f.objects[k];
    if o.support != Support::Table {
        return None;
    }
    let (mask, lone) = lone_mask(f, k);
    if !lone {
        return None;
    }
    let (seg, iou) = best_segment(g, &mask, f.depth.width)?;
    assert!(
        iou >= 0.5,
        "{}: object {k} has no segment (best IoU {iou})",
        f.name
    );
    let plane = &g.planes[seg.support].plane;
    let b = box3d::of_segment(seg, &f.depth, &f.camera, grid_step(&f.camera), plane)
        .unwrap_or_else(|e| panic!("{}: object {k}: {e}", f.name));
    let c = &f.coords;
    let (truth_centre, truth_size, major, round) = match o.solid {
        Solid::Cuboid {
            center,
            yaw,
            size,
            base,
        } => {
            let x = [0, 1, 2].map(|i| yaw.cos() * c.right[i] + yaw.sin() * c.forward[i]);
            let y = [0, 1, 2].map(|i| -yaw.sin() * c.right[i] + yaw.cos() * c.forward[i]);
            let major = if size[0] >= size[1] { x } else { y };
            let centre = c.to_camera([center[0], center[1], base + 0.5 * size[2]]);
            let sorted = [size[0].max(size[1]), size[0].min(size[1]), size[2]];
            (centre, sorted, major, false)
        }
        Solid::Cylinder {
            center,
            radius,
            height,
            base,
        } => {
            let centre = c.to_camera([center[0], center[1], base + 0.5 * height]);
            (centre, [2.0 * radius, 2.0 * radius, height], c.right, true)
        }
        Solid::Posed { .. } => return None,
    };
    let ax = b.axes();
    let yaw_deg = if round {
        0.0
    } else {
        let square = truth_size[1] > 0.9 * truth_size[0];
        line_angle(ax[0], major, if square { 90.0 } else { 180.0 })
    };
    let size = [0, 1, 2].map(|i| (b.size_m[i] - truth_size[i]).abs() / truth_size[i]);
    Some((
        Errors {
            round,
            footprint: b.footprint,
            centre_m: norm(sub(b.center_m, truth_centre)),
            yaw_deg,
            size,
            centroid_m: norm(sub(seg.centroid_m, truth_centre)),
            extent: [0, 1, 2].map(|i| (seg.extent_m[i] - truth_size[i]).abs() / truth_size[i]),
        },
        b,
    ))
}

fn config(pitch: f32, seed: u64) -> TabletopConfig {
    TabletopConfig {
        seed,
        layout: Layout::Isolated,
        pitch_range: Some((pitch, pitch)),
        ..Default::default()
    }
}

/// Every lone box and cylinder of `frames` frames at each pitch: the errors, worst first in
/// the message.
fn errors(pitches: &[f32], frames: usize) -> Vec<(String, Errors)> {
    let mut out = Vec::new();
    for &pitch in pitches {
        for i in 0..frames {
            let f = generate_tabletop(&config(pitch, 28), i);
            let g =
                SceneGeometry::analyse(Some(&f.depth), &f.camera, None, &SceneParams::default());
            for k in 0..f.objects.len() {
                if let Some((e, _)) = measure(&f, &g, k) {
                    let h = f.coords.camera_height;
                    out.push((
                        format!("pitch {pitch}° height {h:.2} m {} object {k}", f.name),
                        e,
                    ));
                }
            }
        }
    }
    out
}

fn summary(errs: &[(String, Errors)], round: bool) -> String {
    let sel: Vec<&Errors> = errs
        .iter()
        .map(|e| &e.1)
        .filter(|e| e.round == round)
        .collect();
    let max = |f: &dyn Fn(&Errors) -> f32| sel.iter().map(|e| f(e)).fold(0.0f32, f32::max);
    let mean = |f: &dyn Fn(&Errors) -> f32| {
        sel.iter().map(|e| f(e)).sum::<f32>() / sel.len().max(1) as f32
    };
    let right = sel
        .iter()
        .filter(|e| (e.footprint == Footprint::Circle) == round)
        .count();
    format!(
        "{} {}: footprint right {right}/{}; centre mean {:.1} mm max {:.1} mm; yaw mean {:.2}° max {:.2}°; \
         size mean [{:.1} {:.1} {:.1}] % max [{:.1} {:.1} {:.1}] %; \
         baseline (visible centroid, extent_m): centre mean {:.1} mm, size mean [{:.1} {:.1} {:.1}] %",
        sel.len(),
        if round { "cylinders" } else { "boxes" },
        sel.len(),
        1e3 * mean(&|e| e.centre_m),
        1e3 * max(&|e| e.centre_m),
        mean(&|e| e.yaw_deg),
        max(&|e| e.yaw_deg),
        100.0 * mean(&|e| e.size[0]),
        100.0 * mean(&|e| e.size[1]),
        100.0 * mean(&|e| e.size[2]),
        100.0 * max(&|e| e.size[0]),
        100.0 * max(&|e| e.size[1]),
        100.0 * max(&|e| e.size[2]),
        1e3 * mean(&|e| e.centroid_m),
        100.0 * mean(&|e| e.extent[0]),
        100.0 * mean(&|e| e.extent[1]),
        100.0 * mean(&|e| e.extent[2]),
    )
}

/// The targets of issue 28 on lone boxes and cylinders at pitches 30°, 45° and 60°.
#[test]
fn boxes_and_cylinders_on_a_table_get_their_3d_box() {
    let errs = errors(&[30.0, 45.0, 60.0], 8);
    let report = format!("{}\n{}", summary(&errs, false), summary(&errs, true));
    eprintln!("{report}");
    let boxes = errs.iter().filter(|e| !e.1.round).count();
    assert!(
        boxes >= 10 && errs.len() - boxes >= 10,
        "too few lone objects: {report}"
    );
    let mut bad = Vec::new();
    for (name, e) in &errs {
        let kind_ok = (e.footprint == Footprint::Circle) == e.round;
        if !kind_ok || e.centre_m > 0.01 || e.yaw_deg > 5.0 || e.size.iter().any(|&s| s > 0.10) {
            bad.push(format!("{name}: {e:?}"));
        }
    }
    assert!(bad.is_empty(), "{report}\n{}", bad.join("\n"));
}

/// The box stands on the estimated table: its z axis is the table's normal and its bottom face
/// lies on the table, at any pitch, including 45°.
#[test]
fn the_box_stands_upright_on_the_table() {
    let f = generate_tabletop(&config(45.0, 7), 0);
    let g = SceneGeometry::analyse(Some(&f.depth), &f.camera, None, &SceneParams::default());
    let mut seen = 0;
    for k in 0..f.objects.len() {
        let Some((_, b)) = measure(&f, &g, k) else {
            continue;
        };
        seen += 1;
        let z = b.axes()[2];
        let up = f.coords.up;
        let tilt = (z[0] * up[0] + z[1] * up[1] + z[2] * up[2])
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees();
        assert!(tilt < 2.0, "box axis {tilt}° off the table normal: {b:?}");
        for (i, p) in b.corners().iter().enumerate().take(4) {
            let h = f.table.height(*p);
            assert!(
                h.abs() < 0.01,
                "bottom corner {i} is {h} m off the table: {b:?}"
            );
        }
    }
    assert!(seen > 0, "no lone object in {}", f.name);
}

/// A quaternion `[x, y, z, w]` applied to the box's z axis `(0, 0, 1)`.
#[cfg(feature = "ros2")]
fn rotate_z(q: [f64; 4]) -> [f64; 3] {
    let [x, y, z, w] = q;
    [
        2.0 * (x * z + y * w),
        2.0 * (y * z - x * w),
        1.0 - 2.0 * (x * x + y * y),
    ]
}

/// Issue 28: with a camera pitched 45°, the ROS `Detection3D` used to put the extent along
/// the camera's axes (the height on camera y) with an identity orientation. It now publishes
/// the box: centre, the orientation whose z is the table's normal, size = (length, width,
/// height) along the box's own axes.
#[cfg(feature = "ros2")]
fn detections_at_45_degrees() -> (TabletopFrame, Vec<depthprior::detect::Detection>) {
    use depthprior::detect::Detection;
    let f = generate_tabletop(&config(45.0, 7), 0);
    let g = SceneGeometry::analyse(Some(&f.depth), &f.camera, None, &SceneParams::default());
    let mut dets = Vec::new();
    for k in 0..f.objects.len() {
        let Some((_, b)) = measure(&f, &g, k) else {
            continue;
        };
        let o = &f.objects[k];
        dets.push(Detection {
            class: o.class.name().into(),
            model: "m".into(),
            template: "t".into(),
            bbox: o.bbox,
            score: 0.9,
            appearance: 0.9,
            prior: 1.0,
            depth_m: Some(b.center_m[2]),
            size_m: None,
            depth_valid_fraction: 1.0,
            segment: Some(0),
            position_m: Some(o.centroid_m),
            height_above_support_m: Some(o.top_height_m),
            extent_m: Some(o.extent_m),
            box3d: Some(b),
            fusion: None,
        });
    }
    assert!(!dets.is_empty(), "no lone object in {}", f.name);
    (f, dets)
}

#[cfg(feature = "ros2")]
#[test]
fn ros2_detection3d_publishes_the_upright_box_at_45_degrees() {
    use depthprior::ros2::convert::detection_3d_array;
    use depthprior::ros2::msg::{Header, Time};
    let (f, dets) = detections_at_45_degrees();
    let header = Header {
        stamp: Time { sec: 1, nanosec: 0 },
        frame_id: "camera_color_optical_frame".into(),
    };
    let msg = detection_3d_array(&header, &dets, &f.camera);
    assert_eq!(msg.detections.len(), dets.len());
    for (m, d) in msg.detections.iter().zip(&dets) {
        let b = d.box3d.unwrap();
        let q = &m.bbox.center.orientation;
        let up = rotate_z([q.x, q.y, q.z, q.w]);
        let t = f.coords.up;
        let cos = up[0] * t[0] as f64 + up[1] * t[1] as f64 + up[2] * t[2] as f64;
        assert!(cos > 0.999, "published z {up:?} vs the table's up {t:?}");
        let s = &m.bbox.size;
        assert_eq!([s.x, s.y, s.z], b.size_m.map(|v| v as f64));
        // The height is the object's, along the box's z (not the camera's y).
        assert!(
            (s.z - d.height_above_support_m.unwrap() as f64).abs() < 0.015,
            "{s:?}"
        );
        let c = &m.bbox.center.position;
        assert_eq!([c.x, c.y, c.z], b.center_m.map(|v| v as f64));
    }
}

/// Issue 28: the RViz markers. A `DELETEALL` first, then per detection with a box its 12 edges
/// as a `LINE_LIST` (24 points: the box's corners) and a label; the CDR survives a round trip.
#[cfg(feature = "ros2")]
#[test]
fn ros2_markers_draw_each_box_as_its_twelve_edges() {
    use depthprior::ros2::convert::{index_ids, marker_array};
    use depthprior::ros2::msg::{from_cdr, to_cdr, Header, Marker, MarkerArray, Time};
    let (_, dets) = detections_at_45_degrees();
    let header = Header {
        stamp: Time { sec: 1, nanosec: 0 },
        frame_id: "camera_color_optical_frame".into(),
    };
    let ids = index_ids(dets.len());
    let m = marker_array(&header, &dets, &ids);
    assert_eq!(m.markers.len(), 1 + 2 * dets.len());
    assert_eq!(m.markers[0].action, Marker::DELETEALL);
    for (i, d) in dets.iter().enumerate() {
        let (wire, label) = (&m.markers[1 + 2 * i], &m.markers[2 + 2 * i]);
        assert_eq!(
            (wire.kind, wire.ns.as_str(), wire.id),
            (Marker::LINE_LIST, "boxes", i as i32)
        );
        let c = d.box3d.unwrap().corners();
        assert_eq!(wire.points.len(), 24);
        for (k, &(a, b)) in Box3d::EDGES.iter().enumerate() {
            for (p, q) in [(&wire.points[2 * k], c[a]), (&wire.points[2 * k + 1], c[b])] {
                assert_eq!([p.x, p.y, p.z], q.map(|v| v as f64));
            }
        }
        assert!(wire.color.a > 0.0 && wire.scale.x > 0.0);
        assert_eq!(label.kind, Marker::TEXT_VIEW_FACING);
        assert!(label.text.starts_with(&d.class), "{}", label.text);
        // The label stands above the box's top (camera y points down).
        let top = c.iter().map(|p| p[1]).fold(f32::INFINITY, f32::min) as f64;
        assert!(label.pose.position.y < top);
    }
    let back: MarkerArray = from_cdr(&to_cdr(&m).unwrap()).unwrap();
    assert_eq!(back, m);
}
