//! Silhouette templates: exterior contour edgels of a prototype, with orientations.

use crate::raster::silhouette::{boundary_edgels, fill_holes};

/// One template edgel, in template units: `u`, `v` are offsets from the template box's
/// top-left corner divided by the box *height* (so `v ∈ [0, 1]`, `u ∈ [0, aspect]`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Edgel {
    /// Horizontal offset / box height.
    pub u: f32,
    /// Vertical offset / box height.
    pub v: f32,
    /// Orientation of the contour's gradient modulo π, radians in `[0, π)`.
    pub theta: f32,
}

/// A silhouette template of one view.
#[derive(Clone, Debug, PartialEq)]
pub struct Template {
    /// Identifier, unique within its model (`view3`, `view3_mirror`).
    pub id: String,
    /// Box width / height.
    pub aspect: f32,
    /// Height of the prototype box in pixels: the model scale s_m.
    pub model_height_px: f32,
    /// Exterior contour edgels.
    pub edgels: Vec<Edgel>,
    /// Whether this is the mirrored copy of another template.
    pub mirrored: bool,
}

impl Template {
    /// The left-right mirror: u → aspect − u − 1/h, θ → π − θ (mod π). `u` is a pixel's
    /// *left* edge over the box height `h` (`model_height_px`), so the pixel in column `x` of
    /// a `W`-pixel-wide box mirrors to column `W − 1 − x`, whose left edge is
    /// `aspect − u − 1/h`.
    pub fn mirror(&self) -> Template {
        let pi = std::f32::consts::PI;
        let px = 1.0 / self.model_height_px.max(1.0);
        Template {
            id: format!("{}_mirror", self.id),
            aspect: self.aspect,
            model_height_px: self.model_height_px,
            edgels: self
                .edgels
                .iter()
                .map(|e| {
                    let t = pi - e.theta;
                    Edgel {
                        u: (self.aspect - e.u - px).max(0.0),
                        v: e.v,
                        theta: if t >= pi { t - pi } else { t },
                    }
                })
                .collect(),
            mirrored: !self.mirrored,
        }
    }
}

/// Why a template could not be extracted.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TemplateError {
    /// The mask buffer does not match the stated size.
    #[error("mask has {got} pixels, expected {width}x{height}")]
    MaskSize {
        /// Columns.
        width: usize,
        /// Rows.
        height: usize,
        /// Buffer length.
        got: usize,
    },
    /// Too few object pixels to form a contour.
    #[error("mask has {pixels} object pixels; at least {min} are needed")]
    TooSmall {
        /// Object pixels found.
        pixels: usize,
        /// The minimum.
        min: usize,
    },
}

/// Smallest object (pixels) a template is extracted from.
pub const MIN_MASK_PIXELS: usize = 64;

/// Extract the exterior silhouette of the object marked by `mask != 0` (`width × height`,
/// row-major) as a template: holes are filled first (only the exterior contour is kept, as
/// paper 000 does), boundary pixels become edgels, orientations come from the gradient of the
/// smoothed mask (the same "gradient direction modulo π" convention as image edges), and the
/// edgels are thinned to at most `max_edgels`, spread evenly.
pub fn extract_template(
    id: &str,
    width: usize,
    height: usize,
    mask: &[u8],
    max_edgels: usize,
) -> Result<Template, TemplateError> {
    if mask.len() != width * height {
        return Err(TemplateError::MaskSize {
            width,
            height,
            got: mask.len(),
        });
    }
    let pixels = mask.iter().filter(|&&m| m != 0).count();
    if pixels < MIN_MASK_PIXELS {
        return Err(TemplateError::TooSmall {
            pixels,
            min: MIN_MASK_PIXELS,
        });
    }
    let filled = fill_holes(width, height, mask);
    // Tight box of the filled mask.
    let (mut bx0, mut by0, mut bx1, mut by1) = (usize::MAX, usize::MAX, 0, 0);
    for y in 0..height {
        for x in 0..width {
            if filled[y * width + x] {
                bx0 = bx0.min(x);
                by0 = by0.min(y);
                bx1 = bx1.max(x + 1);
                by1 = by1.max(y + 1);
            }
        }
    }
    let bh = (by1 - by0) as f32;
    let bw = (bx1 - bx0) as f32;
    let boundary = boundary_edgels(width, height, &filled, (bx0, by0, bx1, by1));
    let kept = thin(&boundary, max_edgels);
    let edgels = kept
        .iter()
        .map(|&(x, y, th)| Edgel {
            u: (x - bx0) as f32 / bh,
            v: (y - by0) as f32 / bh,
            theta: th,
        })
        .collect();
    Ok(Template {
        id: id.to_string(),
        aspect: bw / bh,
        model_height_px: bh,
        edgels,
        mirrored: false,
    })
}

/// Greedy spatial thinning: grow a minimum spacing until at most `max` points remain.
fn thin(points: &[(usize, usize, f32)], max: usize) -> Vec<(usize, usize, f32)> {
    if points.len() <= max {
        return points.to_vec();
    }
    let mut r = 1.0f32;
    loop {
        let mut kept: Vec<(usize, usize, f32)> = Vec::new();
        let cell = r.max(1.0);
        let mut grid: std::collections::HashMap<(i64, i64), Vec<usize>> =
            std::collections::HashMap::new();
        for &p in points {
            let (cx, cy) = ((p.0 as f32 / cell) as i64, (p.1 as f32 / cell) as i64);
            let mut ok = true;
            'g: for gy in cy - 1..=cy + 1 {
                for gx in cx - 1..=cx + 1 {
                    if let Some(v) = grid.get(&(gx, gy)) {
                        for &k in v {
                            let q: (usize, usize, f32) = kept[k];
                            let d2 = (q.0 as f32 - p.0 as f32).powi(2)
                                + (q.1 as f32 - p.1 as f32).powi(2);
                            if d2 < r * r {
                                ok = false;
                                break 'g;
                            }
                        }
                    }
                }
            }
            if ok {
                grid.entry((cx, cy)).or_default().push(kept.len());
                kept.push(p);
            }
        }
        if kept.len() <= max {
            return kept;
        }
        r *= 1.25;
    }
}

/// An object mask from a prototype photographed on a clean background: inside `bbox`
/// (pixels, clamped), pixels whose intensity differs from the median of the box's border by
/// more than `threshold` grey levels are object. Returns a full-image mask.
pub fn mask_from_box(
    gray: &crate::raster::Gray,
    bbox: &crate::geometry::BBox,
    threshold: f32,
) -> Vec<u8> {
    let (w, h) = (gray.width, gray.height);
    let (x0, y0, x1, y1) = bbox.clamp_to_pixels(w, h);
    let mut mask = vec![0u8; w * h];
    if x1 <= x0 + 2 || y1 <= y0 + 2 {
        return mask;
    }
    let mut border: Vec<f32> = Vec::new();
    for x in x0..x1 {
        border.push(gray.at(x, y0));
        border.push(gray.at(x, y1 - 1));
    }
    for y in y0..y1 {
        border.push(gray.at(x0, y));
        border.push(gray.at(x1 - 1, y));
    }
    border.sort_by(f32::total_cmp);
    let bg = border[border.len() / 2];
    for y in y0 + 1..y1 - 1 {
        for x in x0 + 1..x1 - 1 {
            if (gray.at(x, y) - bg).abs() > threshold {
                mask[y * w + x] = 1;
            }
        }
    }
    mask
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect_mask(w: usize, h: usize, x0: usize, y0: usize, x1: usize, y1: usize) -> Vec<u8> {
        let mut m = vec![0u8; w * h];
        for y in y0..y1 {
            for x in x0..x1 {
                m[y * w + x] = 1;
            }
        }
        m
    }

    #[test]
    fn rectangle_gives_its_outline_with_orientations() {
        let m = rect_mask(80, 80, 10, 20, 50, 60);
        let t = extract_template("r", 80, 80, &m, 10_000).unwrap();
        assert_eq!(t.model_height_px, 40.0);
        assert!((t.aspect - 1.0).abs() < 1e-6);
        // 4 sides of 40 px, corners shared: 156 boundary pixels.
        assert_eq!(t.edgels.len(), 156);
        let pi = std::f32::consts::PI;
        for e in &t.edgels {
            let on_left = e.u == 0.0 && e.v > 0.1 && e.v < 0.9;
            let on_top = e.v == 0.0 && e.u > 0.1 && e.u < 0.9;
            if on_left {
                assert!(
                    e.theta.min(pi - e.theta) < 0.05,
                    "vertical side: gradient along x, θ≈0, got {}",
                    e.theta
                );
            }
            if on_top {
                assert!(
                    (e.theta - pi / 2.0).abs() < 0.05,
                    "horizontal side: θ≈π/2, got {}",
                    e.theta
                );
            }
        }
    }

    #[test]
    fn holes_are_ignored_exterior_only() {
        let mut m = rect_mask(80, 80, 10, 10, 70, 70);
        for y in 30..50 {
            for x in 30..50 {
                m[y * 80 + x] = 0;
            }
        }
        let t = extract_template("r", 80, 80, &m, 10_000).unwrap();
        assert!(t
            .edgels
            .iter()
            .all(|e| e.u < 0.05 || e.u > 0.95 || e.v < 0.05 || e.v > 0.95));
    }

    #[test]
    fn thinning_respects_the_cap_and_mirror_is_an_involution() {
        let m = rect_mask(200, 200, 10, 10, 190, 150);
        let t = extract_template("r", 200, 200, &m, 100).unwrap();
        assert!(
            t.edgels.len() <= 100 && t.edgels.len() > 50,
            "{}",
            t.edgels.len()
        );
        let mm = t.mirror().mirror();
        for (a, b) in t.edgels.iter().zip(&mm.edgels) {
            assert!(
                (a.u - b.u).abs() < 1e-5
                    && (a.v - b.v).abs() < 1e-6
                    && (a.theta - b.theta).abs() < 1e-5
            );
        }
    }

    /// Mirroring a template gives the template of the mirrored mask: the same edgels, in
    /// template units and, once scaled, on the same pixels (at the model scale and 1.5×, 2×,
    /// 3× it).
    #[test]
    fn mirror_equals_the_template_of_the_flipped_mask() {
        let (w, h) = (120usize, 100usize);
        // An L: asymmetric left-right.
        let mut m = rect_mask(w, h, 20, 10, 45, 90);
        for y in 60..90 {
            for x in 45..100 {
                m[y * w + x] = 1;
            }
        }
        let flipped: Vec<u8> = (0..w * h)
            .map(|i| m[(i / w) * w + (w - 1 - i % w)])
            .collect();
        let t = extract_template("l", w, h, &m, 100_000).unwrap().mirror();
        let f = extract_template("l", w, h, &flipped, 100_000).unwrap();
        assert_eq!(t.edgels.len(), f.edgels.len());
        assert!((t.aspect - f.aspect).abs() < 1e-6);
        let key = |e: &Edgel, s: f32| {
            // A hair up: u·h is an integer up to rounding, on both sides.
            (
                (e.u * s + 1e-3).floor() as i64,
                (e.v * s + 1e-3).floor() as i64,
            )
        };
        for scale in [1.0f32, 1.5, 2.0, 3.0] {
            let s = t.model_height_px * scale;
            let mut a: Vec<_> = t.edgels.iter().map(|e| key(e, s)).collect();
            let mut b: Vec<_> = f.edgels.iter().map(|e| key(e, s)).collect();
            a.sort();
            b.sort();
            assert_eq!(a, b, "scale {scale}");
        }
        // Orientations match edgel by edgel (the same pixel in both).
        let mut a: Vec<_> = t
            .edgels
            .iter()
            .map(|e| (key(e, t.model_height_px), e.theta))
            .collect();
        let mut b: Vec<_> = f
            .edgels
            .iter()
            .map(|e| (key(e, f.model_height_px), e.theta))
            .collect();
        a.sort_by_key(|x| x.0);
        b.sort_by_key(|x| x.0);
        for ((pa, ta), (pb, tb)) in a.iter().zip(&b) {
            assert_eq!(pa, pb);
            let d = (ta - tb).abs();
            assert!(
                d.min(std::f32::consts::PI - d) < 1e-4,
                "{pa:?}: {ta} vs {tb}"
            );
        }
    }

    #[test]
    fn rejects_tiny_and_mis_sized_masks() {
        assert!(matches!(
            extract_template("x", 10, 10, &[0u8; 5], 10),
            Err(TemplateError::MaskSize { .. })
        ));
        let m = rect_mask(20, 20, 0, 0, 3, 3);
        assert!(matches!(
            extract_template("x", 20, 20, &m, 10),
            Err(TemplateError::TooSmall { .. })
        ));
    }
}
