//! Teaching a new object from a few RGB-D frames, with no mask drawn by hand.
//!
//! Each frame gives one view of the object: the depth segment inside the user's rough box,
//! or, without a box, the one object standing on the support surface. The segments' masks
//! then stand in for hand-drawn masks, and the model is built exactly as `build-models`
//! builds one ([`super::build::build_models`]): template views from the masks (each also
//! mirrored), a real-size prior from the measured sizes, and a logistic calibration whose
//! negatives are the same frames' background windows.

use super::build::{build_models, BuildOptions, BuildOutput, TrainFrame, TrainObject, TrainingSet};
use crate::geometry::BBox;
use crate::raster::Frame;
use crate::scene::{SceneGeometry, SceneParams, Segment, SegmentKind};

/// One frame to teach from.
#[derive(Clone, Debug)]
pub struct TeachFrame {
    /// Its name (a file name), for messages and template ids.
    pub name: String,
    /// The frame; it needs depth.
    pub frame: Frame,
    /// The user's rough box around the object, if any.
    pub rough_box: Option<BBox>,
}

/// What teaching found in one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct TeachView {
    /// The frame's name.
    pub name: String,
    /// The object's box: the tight box of its mask.
    pub bbox: BBox,
    /// Pixels in its mask.
    pub pixels: usize,
    /// IoU of `bbox` with the rough box, when one was given.
    pub rough_iou: Option<f32>,
    /// Height of its top above the support surface, metres.
    pub height_above_support_m: f32,
    /// Width, length and height on the support surface, metres (see [`Segment::extent_m`]).
    pub extent_m: [f32; 3],
}

/// Why a frame could not give a view.
#[derive(Clone, Debug, thiserror::Error, PartialEq)]
pub enum TeachError {
    /// The frame has no depth.
    #[error("{frame}: no depth; teaching needs an aligned depth map")]
    NoDepth {
        /// The frame.
        frame: String,
    },
    /// No object stands on a support surface in the frame (or in the box).
    #[error("{frame}: no object segment found{}", if *in_box { " inside the box" } else { " on a support surface" })]
    NoSegment {
        /// The frame.
        frame: String,
        /// A box was given.
        in_box: bool,
    },
    /// Without a box, several objects of similar size stand on the support.
    #[error("{frame}: {count} objects of similar size stand on the support (at {boxes}); give a box for this frame (--boxes)")]
    Ambiguous {
        /// The frame.
        frame: String,
        /// Segments of similar size.
        count: usize,
        /// Their boxes, `[x, y, w, h]` pixels.
        boxes: String,
    },
    /// No frame gave a view.
    #[error("no frame gave a view of the object ({skipped} skipped)")]
    NoViews {
        /// Frames that were skipped.
        skipped: usize,
    },
}

/// Settings of teaching.
#[derive(Clone, Debug)]
pub struct TeachOptions {
    /// The scene analysis that finds the segments.
    pub scene: SceneParams,
    /// A segment whose box lies at least this fraction inside the rough box is part of the
    /// object (an object that creases or occlusion cut into pieces).
    pub inside_fraction: f32,
    /// Otherwise the segment with the best IoU with the rough box, if at least this.
    pub min_iou: f32,
    /// Without a box: the largest segment is the object when it has at least this many
    /// times the pixels of the next largest.
    pub dominance: f32,
    /// Without a box: a segment less deep than this on the support (metres), and ten times
    /// wider than deep, is a sheet (a wall or an edge), not the object.
    pub min_depth_m: f32,
    /// The model build.
    pub build: BuildOptions,
}

impl Default for TeachOptions {
    fn default() -> Self {
        TeachOptions {
            scene: SceneParams::default(),
            inside_fraction: 0.8,
            min_iou: 0.3,
            dominance: 3.0,
            min_depth_m: 0.015,
            build: BuildOptions::default(),
        }
    }
}

/// The object's segments in one frame (see [`TeachOptions`] for the rules).
fn object_segments<'s>(
    tf: &TeachFrame,
    segments: &'s [Segment],
    o: &TeachOptions,
) -> Result<Vec<&'s Segment>, TeachError> {
    let image_size = (tf.frame.gray.width, tf.frame.gray.height);
    let frame = tf.name.clone();
    match tf.rough_box {
        Some(b) => {
            let inside: Vec<&Segment> = segments
                .iter()
                .filter(|s| s.bbox.intersection(&b) >= o.inside_fraction * s.bbox.area())
                .collect();
            if !inside.is_empty() {
                return Ok(inside);
            }
            segments
                .iter()
                .map(|s| (s, s.bbox.iou(&b)))
                .filter(|(_, iou)| *iou >= o.min_iou)
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(s, _)| vec![s])
                .ok_or(TeachError::NoSegment {
                    frame,
                    in_box: true,
                })
        }
        None => {
            // Whole objects only: the connected components, cut at depth jumps alone. The
            // pieces of one object (a box's faces, the parts between creases, their merges,
            // halves and groups) are that object, never other objects beside it; until
            // session 19 they were counted as such, and a lone box was "ambiguous" in 8 of
            // 12 synthetic frames, or taught as one face. Not the object: a sheet (a wall's
            // or the table edge's strip: much wider than it is deep, under `min_depth_m`
            // deep), or a component cut by the image border (the object to teach is in full
            // view), which takes its pieces with it.
            // Within two analysis blocks of the border is cut: the outermost rows and columns
            // have no normals, so a mask stops short of the border by a block or so.
            let (w, h) = (image_size.0 as f32, image_size.1 as f32);
            let m = 2.0 * crate::scene::grid_step(&tf.frame.camera) as f32 + 0.5;
            let object_like = |s: &&Segment| {
                let [width, length, _] = s.extent_m;
                let sheet = length < o.min_depth_m && width > 10.0 * length;
                let b = s.bbox;
                let cut = b.x0 <= m || b.y0 <= m || b.x1 >= w - m || b.y1 >= h - m;
                s.kind == SegmentKind::Component && !sheet && !cut
            };
            let mut by_size: Vec<&Segment> = segments.iter().filter(object_like).collect();
            by_size.sort_by_key(|s| std::cmp::Reverse(s.pixels));
            match by_size.as_slice() {
                [] => Err(TeachError::NoSegment {
                    frame,
                    in_box: false,
                }),
                [one] => Ok(vec![*one]),
                [first, rest @ ..] => {
                    let similar = rest
                        .iter()
                        .filter(|s| s.pixels as f32 * o.dominance > first.pixels as f32)
                        .count();
                    if similar == 0 {
                        Ok(vec![*first])
                    } else {
                        let boxes = by_size
                            .iter()
                            .filter(|s| s.pixels as f32 * o.dominance > first.pixels as f32)
                            .map(|s| {
                                let b = s.bbox;
                                format!(
                                    "[{:.0}, {:.0}, {:.0}, {:.0}]",
                                    b.x0,
                                    b.y0,
                                    b.width(),
                                    b.height()
                                )
                            })
                            .collect::<Vec<_>>()
                            .join(", ");
                        Err(TeachError::Ambiguous {
                            frame,
                            count: similar + 1,
                            boxes,
                        })
                    }
                }
            }
        }
    }
}

/// The object's full-frame mask (0/1, row-major) and what was measured of it in one frame.
pub fn find_object(tf: &TeachFrame, o: &TeachOptions) -> Result<(Vec<u8>, TeachView), TeachError> {
    let depth = tf.frame.depth.as_ref().ok_or_else(|| TeachError::NoDepth {
        frame: tf.name.clone(),
    })?;
    let scene = SceneGeometry::analyse(Some(depth), &tf.frame.camera, None, &o.scene);
    let parts = object_segments(tf, &scene.segments, o)?;
    let (w, h) = (tf.frame.gray.width, tf.frame.gray.height);
    let mut mask = vec![0u8; w * h];
    let (mut x0, mut y0, mut x1, mut y1) = (w, h, 0, 0);
    let mut pixels = 0;
    for s in &parts {
        let (ox, oy) = s.mask_origin;
        for (i, &m) in s.mask.iter().enumerate() {
            let (x, y) = (ox + i % s.mask_width, oy + i / s.mask_width);
            if m && x < w && y < h && mask[y * w + x] == 0 {
                mask[y * w + x] = 1;
                pixels += 1;
                (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1));
            }
        }
    }
    if pixels == 0 {
        return Err(TeachError::NoSegment {
            frame: tf.name.clone(),
            in_box: tf.rough_box.is_some(),
        });
    }
    let bbox = BBox::new(x0 as f32, y0 as f32, x1 as f32, y1 as f32);
    // The pieces' 3D facts: the tallest top, and the largest piece's footprint.
    let largest = parts
        .iter()
        .max_by_key(|s| s.pixels)
        .expect("at least one part");
    let height = parts
        .iter()
        .map(|s| s.height_above_support_m)
        .fold(0.0f32, f32::max);
    let view = TeachView {
        name: tf.name.clone(),
        bbox,
        pixels,
        rough_iou: tf.rough_box.map(|b| b.iou(&bbox)),
        height_above_support_m: height,
        extent_m: [largest.extent_m[0], largest.extent_m[1], height],
    };
    Ok((mask, view))
}

/// Views whose largest dimensions differ by more than this factor are probably not of one
/// object ([`view_warnings`]).
pub const SIZE_WARNING_RATIO: f32 = 1.8;

/// Warnings about the views found: a single one (the models know one side of the object),
/// or views whose largest dimensions differ by more than [`SIZE_WARNING_RATIO`] (frames of
/// two objects, or another object taken in some frame). `enough` is the number of views that
/// the caller recommends.
pub fn view_warnings(views: &[TeachView], enough: usize) -> Vec<String> {
    let mut out = Vec::new();
    if views.len() == 1 {
        out.push(format!(
            "1 view: the models know one side of the object only; teach from {enough} or \
             more frames"
        ));
    }
    let largest = |v: &TeachView| v.extent_m.iter().copied().fold(0.0f32, f32::max);
    let lo = views
        .iter()
        .min_by(|a, b| largest(a).total_cmp(&largest(b)));
    let hi = views
        .iter()
        .max_by(|a, b| largest(a).total_cmp(&largest(b)));
    if let (Some(lo), Some(hi)) = (lo, hi) {
        if largest(lo) > 0.0 && largest(hi) > SIZE_WARNING_RATIO * largest(lo) {
            out.push(format!(
                "the views differ in size: {} is {:.3} m across at its largest, {} {:.3} m \
                 (more than {SIZE_WARNING_RATIO}×); are the frames of one object? Give a box \
                 (--boxes) for each frame where another object was taken",
                lo.name,
                largest(lo),
                hi.name,
                largest(hi)
            ));
        }
    }
    out
}

/// What [`teach`] made.
#[derive(Clone, Debug)]
pub struct Taught {
    /// The model (one) and the build's notes.
    pub build: BuildOutput,
    /// The views found, in frame order.
    pub views: Vec<TeachView>,
    /// The frames skipped, and why.
    pub skipped: Vec<TeachError>,
    /// The training set built from the views (the frames with the found masks), for
    /// cross-validation or saving.
    pub training: TrainingSet,
}

/// Find the object in every frame, then build a chamfer model of class `class` from the
/// views found. Frames without a view are skipped and reported; with no view at all, or
/// when the model cannot be built, the error says why.
pub fn teach(frames: &[TeachFrame], class: &str, o: &TeachOptions) -> Result<Taught, String> {
    let mut views = Vec::new();
    let mut skipped = Vec::new();
    let mut training = TrainingSet::default();
    for (i, tf) in frames.iter().enumerate() {
        match find_object(tf, o) {
            Ok((mask, view)) => {
                training.frames.push(TrainFrame {
                    id: i as u64,
                    name: tf.name.clone(),
                    frame: tf.frame.clone(),
                    objects: vec![TrainObject {
                        class: class.to_string(),
                        bbox: view.bbox,
                        suspect: false,
                        n_parts: 1,
                        mask: Some(mask),
                    }],
                });
                views.push(view);
            }
            Err(e) => skipped.push(e),
        }
    }
    if views.is_empty() {
        return Err(TeachError::NoViews {
            skipped: skipped.len(),
        }
        .to_string()
            + &skipped
                .iter()
                .map(|e| format!("\n  {e}"))
                .collect::<String>());
    }
    let ids: Vec<u64> = training.frames.iter().map(|f| f.id).collect();
    let build = build_models(&training, &ids, &[class.to_string()], &o.build);
    if build.models.is_empty() {
        return Err(format!(
            "class {class:?}: no model could be built: {}",
            build.notes.join("; ")
        ));
    }
    Ok(Taught {
        build,
        views,
        skipped,
        training,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(name: &str, extent_m: [f32; 3]) -> TeachView {
        TeachView {
            name: name.into(),
            bbox: BBox::new(0.0, 0.0, 10.0, 10.0),
            pixels: 100,
            rough_iou: None,
            height_above_support_m: extent_m[2],
            extent_m,
        }
    }

    #[test]
    fn one_view_and_views_of_two_sizes_are_warned_of() {
        let mug = view("a", [0.08, 0.05, 0.10]);
        assert!(view_warnings(&[mug.clone(), mug.clone()], 4).is_empty());
        let one = view_warnings(std::slice::from_ref(&mug), 4);
        assert_eq!(one.len(), 1);
        assert!(
            one[0].contains("1 view") && one[0].contains("4 or more"),
            "{one:?}"
        );
        // A box 0.25 m long among mugs of 0.10: 2.5× apart.
        let w = view_warnings(&[mug.clone(), view("b", [0.25, 0.10, 0.12])], 4);
        assert_eq!(w.len(), 1);
        assert!(
            w[0].contains("a is 0.100") && w[0].contains("b 0.250"),
            "{w:?}"
        );
        // Standing and lying (height and footprint swap): one object, no warning.
        assert!(view_warnings(&[mug, view("c", [0.10, 0.08, 0.05])], 4).is_empty());
    }
}
