//! Per-frame features, computed once and shared by every model and window.

use std::sync::{Arc, Mutex, OnceLock};

use crate::raster::dt::{distance_transform, DistanceMap};
use crate::raster::edges::{detect_edges, EdgeMap, EdgeParams};
use crate::raster::integral::DepthIntegrals;
use crate::raster::Frame;
use crate::scene::shape::{describe, N_SHAPE};

/// Edge map and distance transform for chamfer scoring.
#[derive(Debug)]
pub struct ChamferFeatures {
    /// Edges with orientation.
    pub edges: EdgeMap,
    /// Distance transform with nearest-edgel labels.
    pub dt: DistanceMap,
    /// Per pixel, the hot-path lookup: `[distance to the nearest edgel in 1/4 px, clipped at
    /// 255 = "far" (≥ 63.75 px), that edgel's orientation in units of π/256]`. Two bytes per
    /// pixel keep a 640×480 table (600 KB) in L2: measured 3× faster than `[f32; 3]` per
    /// window on this machine (`depthprior bench`), for a quantisation of ≤ 0.125 px and
    /// 0.35°.
    pub packed: Vec<[u8; 2]>,
    /// Per pixel, the depth at the nearest edgel (0 = missing), for the depth-deviation term.
    pub nearest_depth: Vec<f32>,
}

/// Everything a frame's windows are scored from. Expensive parts are computed on first use.
/// Edges (and everything built on them) are computed once per distinct [`EdgeParams`], so
/// every chamfer model is scored on the edges it was built with, whatever other models run
/// beside it.
#[derive(Debug)]
pub struct FrameFeatures<'a> {
    /// The frame.
    pub frame: &'a Frame,
    /// Integral images of valid depth (None without depth).
    pub depth: Option<DepthIntegrals>,
    chamfer: Mutex<Vec<(EdgeParams, Arc<ChamferFeatures>)>>,
    /// The object segments' contours as edges (see [`FrameFeatures::set_silhouettes`]).
    silhouette: OnceLock<Arc<ChamferFeatures>>,
    /// The object segments' shape descriptors (see [`FrameFeatures::shape_descriptors`]).
    shapes: OnceLock<Arc<Vec<Option<[f32; N_SHAPE]>>>>,
    /// Each image network's boxes on this frame, by the network's key (see
    /// [`FrameFeatures::image_boxes`]).
    images: Mutex<Vec<(String, Arc<ImageBoxes>)>>,
}

/// One box of an image detector (the `onnx` family) on the frame, before any class map.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImageBox {
    /// The image model's class index, 0-based.
    pub class: usize,
    /// Box, frame pixels.
    pub bbox: crate::geometry::BBox,
    /// The image model's probability, in `[0, 1]`.
    pub score: f32,
}

/// An image network's answer on one frame, computed once whatever the number of classes
/// (models) read it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImageBoxes {
    /// Boxes, after the network's own NMS.
    pub boxes: Vec<ImageBox>,
    /// The network's own time on the frame (letterbox, inference, decode), milliseconds.
    pub ms: f64,
}

impl<'a> FrameFeatures<'a> {
    /// Prepare the features of `frame`; depth integrals are built now (cheap), edges lazily.
    pub fn new(frame: &'a Frame) -> FrameFeatures<'a> {
        FrameFeatures {
            frame,
            depth: frame.depth.as_ref().map(DepthIntegrals::new),
            chamfer: Mutex::new(Vec::new()),
            silhouette: OnceLock::new(),
            shapes: OnceLock::new(),
            images: Mutex::new(Vec::new()),
        }
    }

    /// The boxes of the image network called `key` on this frame: `run` computes them on the
    /// first call (under a lock, so two models of one network never run it twice), later
    /// calls share them. An error is not cached.
    pub fn image_boxes<E>(
        &self,
        key: &str,
        run: impl FnOnce() -> Result<ImageBoxes, E>,
    ) -> Result<Arc<ImageBoxes>, E> {
        let mut cache = self.images.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((_, b)) = cache.iter().find(|(k, _)| k == key) {
            return Ok(Arc::clone(b));
        }
        let b = Arc::new(run()?);
        cache.push((key.to_string(), Arc::clone(&b)));
        Ok(b)
    }

    /// The time the image networks took on this frame, milliseconds (0 without one).
    pub fn image_ms(&self) -> f64 {
        let cache = self.images.lock().unwrap_or_else(|e| e.into_inner());
        cache.iter().map(|(_, b)| b.ms).sum()
    }

    /// The shape descriptor ([`crate::scene::shape::describe`]) of each of the scene's
    /// segments, in segment order (`None`: too few points), computed once per frame whatever
    /// the number of shape models. One scene per frame: the first call's wins.
    pub fn shape_descriptors(
        &self,
        scene: &crate::scene::SceneGeometry,
    ) -> Arc<Vec<Option<[f32; N_SHAPE]>>> {
        self.shapes
            .get_or_init(|| {
                let Some(depth) = self.frame.depth.as_ref() else {
                    return Arc::new(vec![None; scene.segments.len()]);
                };
                Arc::new(
                    scene
                        .segments
                        .iter()
                        .map(|s| {
                            let plane = scene.planes.get(s.support)?.plane;
                            describe(
                                depth,
                                &self.frame.gray,
                                &self.frame.camera,
                                &plane,
                                s,
                                &scene.gaps,
                            )
                        })
                        .collect(),
                )
            })
            .clone()
    }

    /// Give the frame's object segments: their exterior contours become a second edge map
    /// ([`crate::raster::silhouette::silhouette_edge_map`]) that chamfer models can be scored
    /// against (`SearchParams::silhouette`), a clean silhouette where the image has weak
    /// edges. The first call wins.
    pub fn set_silhouettes(&self, segments: &[crate::scene::Segment]) {
        use crate::raster::silhouette::{silhouette_edge_map, MaskPart};
        self.silhouette.get_or_init(|| {
            let parts: Vec<MaskPart> = segments
                .iter()
                .map(|s| MaskPart {
                    origin: s.mask_origin,
                    width: s.mask_width,
                    mask: &s.mask,
                })
                .collect();
            let (w, h) = (self.frame.gray.width, self.frame.gray.height);
            Arc::new(features_of_edges(
                self.frame,
                silhouette_edge_map(w, h, &parts),
            ))
        });
    }

    /// The segments' contour features, if [`FrameFeatures::set_silhouettes`] was called.
    pub fn silhouette(&self) -> Option<Arc<ChamferFeatures>> {
        self.silhouette.get().cloned()
    }

    /// Edges with settings `p`, their distance transform and the packed lookup table:
    /// computed on the first call with these settings, shared afterwards.
    pub fn chamfer(&self, p: &EdgeParams) -> Arc<ChamferFeatures> {
        // A handful of settings at most: a linear scan under a lock held while computing, so
        // two models with the same settings never compute them twice.
        let mut cache = self.chamfer.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((_, cf)) = cache.iter().find(|(q, _)| q == p) {
            return Arc::clone(cf);
        }
        let cf = Arc::new(chamfer_features(self.frame, p));
        cache.push((*p, Arc::clone(&cf)));
        cf
    }

    /// How many distinct edge settings have been computed for this frame.
    pub fn edge_settings_computed(&self) -> usize {
        self.chamfer.lock().unwrap_or_else(|e| e.into_inner()).len()
    }
}

fn chamfer_features(f: &Frame, p: &EdgeParams) -> ChamferFeatures {
    features_of_edges(f, detect_edges(&f.gray, f.depth.as_ref(), p))
}

/// The distance transform and lookup tables of an edge map of frame `f`.
fn features_of_edges(f: &Frame, edges: EdgeMap) -> ChamferFeatures {
    let dt = distance_transform(edges.width, edges.height, &edges.edges);
    let packed = dt
        .dist
        .iter()
        .zip(&dt.nearest)
        .map(|(&d, &n)| {
            if n == u32::MAX {
                [DIST_FAR, 0]
            } else {
                [
                    quantize_dist(d),
                    quantize_theta(edges.orientation[n as usize]),
                ]
            }
        })
        .collect();
    let nearest_depth = match &f.depth {
        Some(dm) => dt
            .nearest
            .iter()
            .map(|&n| {
                if n == u32::MAX {
                    0.0
                } else {
                    dm.data[n as usize]
                }
            })
            .collect(),
        None => Vec::new(),
    };
    ChamferFeatures {
        edges,
        dt,
        packed,
        nearest_depth,
    }
}

/// Distance quantisation step, pixels.
pub const DIST_UNIT_PX: f32 = 0.25;
/// The quantised distance meaning "no edgel within 63.75 px".
pub const DIST_FAR: u8 = 255;

/// A distance in pixels as a multiple of [`DIST_UNIT_PX`], rounded, clipped to [`DIST_FAR`].
#[inline]
pub fn quantize_dist(d: f32) -> u8 {
    let q = (d / DIST_UNIT_PX).round();
    if q >= DIST_FAR as f32 || q.is_nan() {
        DIST_FAR
    } else {
        q as u8
    }
}

/// An orientation in `[0, π)` in units of π/256 (wrapping, so π maps to 0).
#[inline]
pub fn quantize_theta(t: f32) -> u8 {
    ((t / std::f32::consts::PI * 256.0).round() as i32).rem_euclid(256) as u8
}

/// The orientation term of one edgel, `2/π · Δφ`, from two quantised orientations: the
/// circular distance in π/256 units over 128, in `[0, 1]`.
#[inline]
pub fn orient_cost_q(a: u8, b: u8) -> f32 {
    let k = a.wrapping_sub(b);
    let c = k.min(k.wrapping_neg());
    c as f32 * (1.0 / 128.0)
}
