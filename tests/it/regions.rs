//! The depth-first search on ray-cast table-top scenes (objects standing on a support plane):
//! where it looks, what it reports, when it falls back to the window search.

use depthprior::detect::{detect, DetectOutput, DetectParams, DetectWarning, SearchMode};
use depthprior::raster::{Depth, Frame};
use depthprior::synth::tabletop::{generate_tabletop, TabletopConfig};
use depthprior::window::Regions;

use super::detector::registry;

fn params(search: SearchMode) -> DetectParams {
    DetectParams {
        min_score: 0.01,
        max_detections: 50,
        search,
        ..DetectParams::default()
    }
}

fn table_frame(i: usize) -> Frame {
    generate_tabletop(&TabletopConfig::default(), i).to_frame()
}

fn run(frame: &Frame, p: &DetectParams) -> DetectOutput {
    detect(registry(), &[], frame, p).expect("detect")
}

/// On frames with objects on a table, `auto` runs the region search: it scores only windows
/// the segments allow, far fewer than the window search, and every detection it ties to a
/// segment carries that segment's 3D measurements.
#[test]
fn auto_searches_regions_on_a_table_and_reports_3d_facts() {
    let mut tied = 0;
    for i in 0..4 {
        let f = table_frame(i);
        let regions = run(&f, &params(SearchMode::Auto));
        assert_eq!(regions.search, SearchMode::Regions, "frame {i}");
        assert!(regions.warnings.is_empty(), "{:?}", regions.warnings);
        let scene = regions.scene.as_ref().expect("scene analysed");
        assert!(!scene.planes.is_empty() && !scene.segments.is_empty());
        let windows = run(&f, &params(SearchMode::Windows));
        assert_eq!(windows.search, SearchMode::Windows);
        assert!(windows.scene.is_none());
        assert!(regions.stats.outside_regions > 0);
        assert!(
            regions.stats.evaluated * 2 < windows.stats.evaluated,
            "frame {i}: regions evaluated {} vs windows {}",
            regions.stats.evaluated,
            windows.stats.evaluated
        );
        for d in &regions.detections {
            assert!(d.position_m.is_some() || d.depth_m.is_none());
            if let Some(id) = d.segment {
                tied += 1;
                let s = &scene.segments[id];
                assert_eq!(s.id, id);
                assert_eq!(d.bbox, s.bbox, "snapped to its segment's box");
                assert_eq!(d.position_m, Some(s.centroid_m));
                assert_eq!(d.height_above_support_m, Some(s.height_above_support_m));
                assert_eq!(d.extent_m, Some(s.extent_m));
            }
        }
    }
    assert!(
        tied > 0,
        "no detection was tied to a segment on four table frames"
    );
}

/// Without snapping, every detection's window is one the regions allow.
#[test]
fn unsnapped_region_detections_lie_in_the_regions() {
    let f = table_frame(1);
    let p = DetectParams {
        snap_to_segment: false,
        ..params(SearchMode::Regions)
    };
    let out = run(&f, &p);
    let scene = out.scene.as_ref().unwrap();
    let r = Regions::around(scene.segments.iter().map(|s| s.bbox).collect());
    assert!(
        !out.detections.is_empty(),
        "nothing detected on table frame 1"
    );
    for d in &out.detections {
        assert!(r.allows(&d.bbox), "{:?} outside every region", d.bbox);
    }
}

/// A camera facing a wall sees no support surface: `auto` falls back to the window search
/// and says so; `regions` finds nothing; without depth there is nothing to analyse.
#[test]
fn without_a_support_surface_auto_falls_back_to_windows() {
    let f = table_frame(0);
    let (w, h) = (f.gray.width, f.gray.height);
    let wall = Frame::new(
        f.gray.clone(),
        Some(Depth::from_metres(w, h, vec![1.5; w * h])),
        f.camera,
    )
    .unwrap();
    let out = run(&wall, &params(SearchMode::Auto));
    assert_eq!(out.search, SearchMode::Windows);
    assert_eq!(out.warnings, vec![DetectWarning::NoSupportSurface]);
    assert!(out.scene.as_ref().is_some_and(|g| g.segments.is_empty()));
    let forced = run(&wall, &params(SearchMode::Regions));
    assert_eq!(forced.search, SearchMode::Regions);
    assert!(forced.detections.is_empty());
    assert_eq!(forced.stats.evaluated, 0);
    let bare = Frame {
        depth: None,
        ..f.clone()
    };
    let out = run(&bare, &params(SearchMode::Auto));
    assert_eq!(out.search, SearchMode::Windows);
    assert_eq!(out.warnings, vec![DetectWarning::DepthMissing]);
}

/// The region search's answer on fixed table-top scenes, pinned. Regenerate, after a
/// deliberate change, with `UPDATE_GOLDEN=1 cargo test --test it golden`.
#[test]
fn golden_region_detections_on_table_scenes() {
    for i in [1usize, 2] {
        let out = run(&table_frame(i), &params(SearchMode::Auto));
        let got: Vec<serde_json::Value> = out
            .detections
            .iter()
            .take(10)
            .map(|d| {
                serde_json::json!({
                    "class": d.class, "template": d.template,
                    "box": [d.bbox.x0, d.bbox.y0, d.bbox.x1, d.bbox.y1],
                    "score": d.score, "segment": d.segment,
                    "position_m": d.position_m, "extent_m": d.extent_m,
                    "box3d": d.box3d.map(|b| serde_json::json!({
                        "center_m": b.center_m, "size_m": b.size_m,
                        "orientation_xyzw": b.orientation_xyzw, "footprint": b.footprint.name(),
                    })),
                })
            })
            .collect();
        super::detector::check_golden(
            &format!("tabletop_{i}.json"),
            &serde_json::Value::Array(got),
        );
    }
}
