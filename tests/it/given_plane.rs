//! Issue 28, items 2 and 4, with the shipped models on ray-cast table tops
//! ([`depthprior::synth::tabletop`]: a table with objects, the floor 0.6–0.8 m below it in
//! view at the sides): a given plane is oriented like an estimated one and is a hint beside
//! estimation; unknown objects never duplicate a classed detection.

use std::path::PathBuf;
use std::sync::OnceLock;

use depthprior::detect::unknown::{CLAIM_IOU, UNKNOWN_CLASS};
use depthprior::detect::{detect, DetectOutput, DetectParams, DetectWarning, SearchMode};
use depthprior::geometry::Plane;
use depthprior::model::Registry;
use depthprior::synth::tabletop::{
    generate_tabletop, Layout, Surface, TabletopConfig, TabletopFrame,
};

fn shipped() -> &'static Registry {
    static REG: OnceLock<Registry> = OnceLock::new();
    REG.get_or_init(|| {
        let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models");
        Registry::load_paths(&[dir]).expect("shipped models load")
    })
}

/// Frame `i`: isolated objects on a table whose edges are in view, the floor beside it.
fn frame(i: usize) -> TabletopFrame {
    frame_with(i, true)
}

fn frame_with(i: usize, noise: bool) -> TabletopFrame {
    let cfg = TabletopConfig {
        width: 320,
        height: 240,
        seed: 28,
        layout: Layout::Isolated,
        side_floor_rate: 1.0,
        noise,
        ..TabletopConfig::default()
    };
    generate_tabletop(&cfg, i)
}

/// The fraction of the frame's pixels that see the floor.
fn floor_fraction(f: &TabletopFrame) -> f32 {
    let n = f.surface.iter().filter(|&&s| s == Surface::Floor).count();
    n as f32 / f.surface.len() as f32
}

fn run(f: &TabletopFrame, plane: Option<Plane>) -> DetectOutput {
    let p = DetectParams {
        floor_plane: plane,
        ..DetectParams::default()
    };
    detect(shipped(), &[], &f.to_frame(), &p).expect("detect")
}

/// How many of the frame's objects a detection overlaps by IoU ≥ 0.5.
fn found(f: &TabletopFrame, out: &DetectOutput) -> usize {
    f.objects
        .iter()
        .filter(|o| out.detections.iter().any(|d| d.bbox.iou(&o.bbox) >= 0.5))
        .count()
}

#[test]
fn a_plane_given_pointing_down_gives_the_same_answer_as_pointing_up() {
    for i in 0..3 {
        let f = frame(i);
        let up = run(&f, Some(f.table));
        let down = run(&f, Plane::new(f.table.coeffs.map(|c| -c)));
        assert_eq!(down.detections, up.detections, "frame {i}");
        assert_eq!(down.warnings, up.warnings);
        assert!(!up.detections.is_empty(), "frame {i}: nothing found");
        assert!(up
            .detections
            .iter()
            .all(|d| d.height_above_support_m.is_none_or(|h| h > 0.0)));
    }
}

#[test]
fn objects_on_a_table_above_a_given_floor_are_still_found() {
    let (mut with_floor, mut estimated, mut objects) = (0, 0, 0);
    // Noise-free frames where the floor fills at least 5 % of the view.
    let frames: Vec<TabletopFrame> = (0..20)
        .map(|i| frame_with(i, false))
        .filter(|f| floor_fraction(f) >= 0.05)
        .take(3)
        .collect();
    assert_eq!(frames.len(), 3);
    for (i, f) in frames.iter().enumerate() {
        let floor = f.other_planes[0];
        let out = run(f, Some(floor));
        let share = floor_fraction(f);
        assert!(
            out.warnings.is_empty(),
            "frame {i} ({share}): {:?}",
            out.warnings
        );
        assert_eq!(out.search, SearchMode::Regions);
        let g = out.scene.as_ref().unwrap();
        // The floor first, as given, then the table estimated above it.
        assert!(g.planes[0].given, "frame {i}");
        let table = g.planes.get(1).expect("the table beside the given floor");
        assert!(!table.given);
        let dot: f32 = (0..3)
            .map(|k| table.plane.coeffs[k] * f.table.coeffs[k])
            .sum();
        assert!(dot > 0.99 && (table.plane.coeffs[3] - f.table.coeffs[3]).abs() < 0.03);
        assert!(g.segments.iter().any(|s| s.support == 1), "frame {i}");
        with_floor += found(f, &out);
        estimated += found(f, &run(f, None));
        objects += f.objects.len();
    }
    assert!(objects > 0);
    assert_eq!(with_floor, estimated, "of {objects} objects");
}

/// Bad input: a given plane that no depth point lies on (far below the camera, or a wall
/// far to its side) is ignored with a warning, and the planes are estimated.
#[test]
fn a_given_plane_no_point_lies_on_is_a_warning_and_estimation() {
    let f = frame(0);
    let estimated = run(&f, None);
    for coeffs in [[0.0, -1.0, 0.0, 20.0], [1.0, 0.0, 0.0, 30.0]] {
        let out = run(&f, Plane::new(coeffs));
        assert_eq!(out.warnings, vec![DetectWarning::FloorPlaneUnsupported]);
        assert_eq!(out.detections, estimated.detections, "{coeffs:?}");
        assert!(out.scene.as_ref().unwrap().planes.iter().all(|p| !p.given));
    }
}

#[test]
fn unknown_objects_never_duplicate_a_classed_detection() {
    for i in 0..3 {
        let f = frame(i);
        let on = run(&f, None);
        let off = detect(
            shipped(),
            &[],
            &f.to_frame(),
            &DetectParams {
                unknown_objects: false,
                ..DetectParams::default()
            },
        )
        .unwrap();
        let (objects, classed): (Vec<_>, Vec<_>) =
            on.detections.iter().partition(|d| d.class == UNKNOWN_CLASS);
        // The classed answer is the same either way.
        assert_eq!(classed.len(), off.detections.len());
        assert!(classed.iter().zip(&off.detections).all(|(a, b)| *a == b));
        for (k, o) in objects.iter().enumerate() {
            assert!((0.0..=1.0).contains(&o.score));
            assert!(o.segment.is_some() && o.box3d.is_some(), "{o:?}");
            for d in classed.iter().chain(&objects[..k]) {
                assert!(o.bbox.iou(&d.bbox) < CLAIM_IOU, "{o:?} duplicates {d:?}");
            }
        }
    }
}
