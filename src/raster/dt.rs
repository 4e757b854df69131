//! Exact Euclidean distance transform with the nearest edgel's index
//! (Felzenszwalb & Huttenlocher 2012).
//! STUB: the raster helper replaces the bodies; the signatures are the contract.

/// Distance to, and index of, the nearest edgel at every pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct DistanceMap {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Euclidean distance in pixels to the nearest edgel (`f32::INFINITY` if there is none).
    pub dist: Vec<f32>,
    /// Row-major index `y · width + x` of that edgel (`u32::MAX` if there is none).
    pub nearest: Vec<u32>,
}

/// The transform of a binary map (`mask[i] != 0` marks an edgel).
pub fn distance_transform(_width: usize, _height: usize, _mask: &[u8]) -> DistanceMap {
    unimplemented!("raster helper")
}
