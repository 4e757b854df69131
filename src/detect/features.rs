//! Per-frame features, computed once and shared by every model and window.

use std::sync::OnceLock;

use crate::raster::dt::{distance_transform, DistanceMap};
use crate::raster::edges::{detect_edges, EdgeMap, EdgeParams};
use crate::raster::integral::DepthIntegrals;
use crate::raster::Frame;

/// Edge map and distance transform for chamfer scoring.
#[derive(Debug)]
pub struct ChamferFeatures {
    /// Edges with orientation.
    pub edges: EdgeMap,
    /// Distance transform with nearest-edgel labels.
    pub dt: DistanceMap,
    /// Per pixel: distance in px to the nearest edgel, that edgel's orientation, and the depth
    /// at that edgel (0 = missing), packed for locality on the hot path.
    pub packed: Vec<[f32; 3]>,
}

/// Everything a frame's windows are scored from. Expensive parts are computed on first use.
#[derive(Debug)]
pub struct FrameFeatures<'a> {
    /// The frame.
    pub frame: &'a Frame,
    /// Edge settings.
    pub edge_params: EdgeParams,
    /// Integral images of valid depth (None without depth).
    pub depth: Option<DepthIntegrals>,
    chamfer: OnceLock<ChamferFeatures>,
}

impl<'a> FrameFeatures<'a> {
    /// Prepare the features of `frame`; depth integrals are built now (cheap), edges lazily.
    pub fn new(frame: &'a Frame, edge_params: EdgeParams) -> FrameFeatures<'a> {
        FrameFeatures {
            frame,
            edge_params,
            depth: frame.depth.as_ref().map(DepthIntegrals::new),
            chamfer: OnceLock::new(),
        }
    }

    /// Edges, distance transform and the packed lookup table.
    pub fn chamfer(&self) -> &ChamferFeatures {
        self.chamfer.get_or_init(|| {
            let f = self.frame;
            let edges = detect_edges(&f.gray, f.depth.as_ref(), &self.edge_params);
            let dt = distance_transform(edges.width, edges.height, &edges.edges);
            let packed = dt
                .dist
                .iter()
                .zip(&dt.nearest)
                .map(|(&d, &n)| {
                    if n == u32::MAX {
                        [f32::INFINITY, 0.0, 0.0]
                    } else {
                        let z = f.depth.as_ref().map_or(0.0, |dm| dm.data[n as usize]);
                        [d, edges.orientation[n as usize], z]
                    }
                })
                .collect();
            ChamferFeatures { edges, dt, packed }
        })
    }
}
