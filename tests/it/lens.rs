//! The same object at 0.5, 1 and 2 m and through focal lengths of 260–1050 px (issue 26,
//! item 4): what the scene stage and the shape descriptor measure of it should be the
//! object's, not the camera's. Rendered noise-free by [`depthprior::synth::tabletop::stage`].

use depthprior::geometry::Camera;
use depthprior::scene::shape::{
    describe, N_SHAPE, SHAPE_FEATURES, SIZE_FEATURES, TEXTURE_FEATURES, VALID_FRACTION,
};
use depthprior::scene::*;
use depthprior::synth::tabletop::{optical_axis_on_table, stage, Shape, Solid, TabletopFrame};
use depthprior::synth::SynthClass;

const DISTANCES: [f32; 3] = [0.5, 1.0, 2.0];
const FOCALS: [f32; 3] = [260.0, 525.0, 1050.0];
const PITCH: f32 = 45.0;

/// The objects, standing at table point `at`: a box turned 0.5 rad, a can, an open mug and
/// a bowl (sizes from the middle of their category ranges, `src/synth/tabletop/dense.rs`).
fn objects(at: [f32; 2]) -> Vec<(&'static str, SynthClass, Solid)> {
    let posed = |shape: Shape, half_h: f32| Solid::Posed {
        shape,
        center: [at[0], at[1], half_h],
        axes: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    };
    vec![
        (
            "box",
            SynthClass::Box,
            Solid::Cuboid {
                center: at,
                yaw: 0.5,
                size: [0.16, 0.10, 0.20],
                base: 0.0,
            },
        ),
        (
            "can",
            SynthClass::Can,
            Solid::Cylinder {
                center: at,
                radius: 0.037,
                height: 0.12,
                base: 0.0,
            },
        ),
        (
            "mug",
            SynthClass::Mug,
            posed(
                Shape::Cup {
                    radius: 0.045,
                    height: 0.10,
                    wall: 0.004,
                },
                0.05,
            ),
        ),
        (
            "bowl",
            SynthClass::Bowl,
            posed(
                Shape::Bowl {
                    bottom: 0.045,
                    top: 0.08,
                    height: 0.07,
                    wall: 0.004,
                },
                0.035,
            ),
        ),
    ]
}

/// The frame of object `k` alone, its centre on the optical axis `distance` metres away.
fn view(k: usize, fx: f32, distance: f32) -> (&'static str, TabletopFrame) {
    let cam_h = distance * PITCH.to_radians().sin();
    let at = optical_axis_on_table(cam_h, PITCH);
    let (name, class, solid) = objects(at)[k];
    let cam = Camera::new(fx, fx, 319.5, 239.5).unwrap();
    (name, stage(&[(class, solid)], &cam, 640, 480, cam_h, PITCH))
}

/// The descriptor of the hypothesis (of any kind) that best covers the object (mask IoU), and
/// that IoU.
fn measured(f: &TabletopFrame) -> Option<(f32, [f32; N_SHAPE])> {
    let g = SceneGeometry::analyse_rgbd(
        Some(&f.depth),
        Some(&f.gray),
        None,
        &f.camera,
        None,
        &SceneParams::default(),
    );
    let w = f.depth.width;
    let mask: Vec<bool> = f.mask.as_raw().iter().map(|&m| m == 2).collect();
    let area = mask.iter().filter(|&&m| m).count();
    g.segments
        .iter()
        .filter_map(|s| {
            let inter = (0..mask.len())
                .filter(|&i| mask[i] && s.contains_pixel(i % w, i / w))
                .count();
            let iou = inter as f32 / (area + s.pixels - inter).max(1) as f32;
            let plane = g.planes.get(s.support)?.plane;
            Some((
                iou,
                describe(&f.depth, &f.gray, &f.camera, &plane, s, &g.gaps)?,
            ))
        })
        .max_by(|a, b| a.0.total_cmp(&b.0))
}

/// Whether object 0 of `f` lies wholly inside the image (its mask off the border rows and
/// columns) and is at least [`MIN_WIDTH`] analysis pixels wide: the views the tolerances
/// are stated for. A narrower object is below what the scene stage resolves (a 7.4 cm can
/// at 2 m through a 260 px lens is 10 pixels wide, and has no segment).
fn resolved(f: &TabletopFrame) -> bool {
    let b = f.objects[0].bbox;
    let (w, h) = (f.depth.width as f32, f.depth.height as f32);
    let inside = b.x0 > 0.0 && b.y0 > 0.0 && b.x1 < w && b.y1 < h;
    inside && b.width() / grid_step(&f.camera) as f32 >= MIN_WIDTH
}

/// Fewest analysis pixels across an object for the tolerances of the test below.
const MIN_WIDTH: f32 = 12.0;

/// The same object at 0.5, 1 and 2 m, through 260, 525 and 1050 px, against 1 m through
/// 525 px. Over the views it resolves ([`resolved`]: 30 of the 36), each object has a
/// hypothesis of mask IoU ≥ 0.6, and the mean absolute difference of the descriptor values
/// that are neither sizes nor image texture (30 values, most in [0, 1]) stays within
/// [`TOLERANCE`] at each distance. Through the three lenses at 1 m the sizes agree within
/// 1 cm or 5 %. Measured in session 21 (`cargo test --release --test it lens --
/// --nocapture` prints them): 0.038 at 0.5 m, 0.024 at 1 m, 0.066 at 2 m. The lens changes
/// little at a given distance; the distance changes more, because the scene stage's grid
/// follows the focal length only, so a far object has fewer cells (at 2 m the normals' 3 × 3
/// boxes span a mug's half) and a near one, seen from above at a grazing angle, shows a
/// thinner top. What the 2 m views get wrong, besides (session 23): a bowl through 1050 px is
/// its near wall and its far inside wall, and their occlusion merge (7 cm apart in depth)
/// misses the rim's analysis row on the depth jump between them (mask IoU 0.72); through
/// 260 px its near wall is 5 rows, under the size floor, and the far wall alone gives 0.66.
#[test]
fn one_object_is_described_alike_at_any_distance_and_lens() {
    let values: Vec<usize> = (0..N_SHAPE)
        .filter(|v| {
            !SIZE_FEATURES.contains(v) && !TEXTURE_FEATURES.contains(v) && *v != VALID_FRACTION
        })
        .collect();
    let mut dev = [(0.0f32, 0usize); 3];
    let mut views = 0;
    let mut table = Vec::new();
    for k in 0..objects([0.0, 0.0]).len() {
        let (name, reference) = view(k, 525.0, 1.0);
        let (iou, r) = measured(&reference).expect("a hypothesis at 1 m, 525 px");
        assert!(iou >= 0.6, "{name} at 1 m, 525 px: IoU {iou}");
        for &fx in &FOCALS {
            for (di, &d) in DISTANCES.iter().enumerate() {
                let (_, f) = view(k, fx, d);
                if !resolved(&f) {
                    println!("{name} at {d} m through {fx} px: not resolved, skipped");
                    continue;
                }
                views += 1;
                let (iou, x) = measured(&f)
                    .unwrap_or_else(|| panic!("{name} at {d} m through {fx} px: no hypothesis"));
                assert!(iou >= 0.6, "{name} at {d} m through {fx} px: IoU {iou}");
                if d == 1.0 {
                    for &v in &SIZE_FEATURES {
                        assert!(
                            (x[v] - r[v]).abs() <= 0.01f32.max(0.05 * r[v]),
                            "{name} at 1 m through {fx} px: {} {} m against {} m",
                            SHAPE_FEATURES[v],
                            x[v],
                            r[v]
                        );
                    }
                }
                if (fx, d) == (525.0, 1.0) {
                    continue;
                }
                for &v in &values {
                    dev[di].0 += (x[v] - r[v]).abs();
                    dev[di].1 += 1;
                }
                table.push((name, d, fx, iou, x));
            }
        }
    }
    for (name, d, fx, iou, x) in &table {
        let row: Vec<String> = values.iter().map(|&v| format!("{:.2}", x[v])).collect();
        println!("{name} {d} m {fx} px IoU {iou:.2}: {}", row.join(" "));
    }
    let mean: Vec<f32> = dev.iter().map(|(s, n)| s / (*n).max(1) as f32).collect();
    println!("{views} views; mean absolute difference at 0.5, 1, 2 m: {mean:?}");
    assert_eq!(views, 30, "views resolved");
    for (di, &m) in mean.iter().enumerate() {
        assert!(
            m <= TOLERANCE[di],
            "at {} m the values differ by {m} on average, more than {}",
            DISTANCES[di],
            TOLERANCE[di]
        );
    }
}

/// The stated tolerances of the test above, at 0.5, 1 and 2 m: what session 21 measured
/// (0.038, 0.024, 0.066), with about a fifth to spare.
const TOLERANCE: [f32; 3] = [0.045, 0.03, 0.08];
