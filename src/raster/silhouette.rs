//! Silhouette edgels of binary masks: holes filled (only the exterior contour counts, as in
//! paper 000), boundary pixels, and at each the orientation of the smoothed mask's gradient
//! modulo π, the convention of image edges ([`super::edges::EdgeMap`]). Template extraction
//! and the silhouette edge map of a frame's object segments share it, so a template and a
//! segment's contour are described alike.

use super::edges::EdgeMap;

/// Mask with holes filled: every non-object pixel not 4-connected to the image border becomes
/// object.
pub fn fill_holes(width: usize, height: usize, mask: &[u8]) -> Vec<bool> {
    let mut outside = vec![false; width * height];
    let mut stack = Vec::new();
    for x in 0..width {
        stack.push((x, 0));
        stack.push((x, height - 1));
    }
    for y in 0..height {
        stack.push((0, y));
        stack.push((width - 1, y));
    }
    while let Some((x, y)) = stack.pop() {
        let i = y * width + x;
        if outside[i] || mask[i] != 0 {
            continue;
        }
        outside[i] = true;
        if x > 0 {
            stack.push((x - 1, y));
        }
        if x + 1 < width {
            stack.push((x + 1, y));
        }
        if y > 0 {
            stack.push((x, y - 1));
        }
        if y + 1 < height {
            stack.push((x, y + 1));
        }
    }
    outside.iter().map(|o| !o).collect()
}

/// Mean over a `(2r+1)²` square, clamped at the borders.
pub fn box_blur(width: usize, height: usize, m: &[bool], r: usize) -> Vec<f32> {
    let mut tmp = vec![0f32; width * height];
    for y in 0..height {
        for x in 0..width {
            let (a, b) = (x.saturating_sub(r), (x + r).min(width - 1));
            let s: usize = (a..=b).filter(|&k| m[y * width + k]).count();
            tmp[y * width + x] = s as f32 / (b - a + 1) as f32;
        }
    }
    let mut out = vec![0f32; width * height];
    for y in 0..height {
        let (a, b) = (y.saturating_sub(r), (y + r).min(height - 1));
        for x in 0..width {
            let s: f32 = (a..=b).map(|k| tmp[k * width + x]).sum();
            out[y * width + x] = s / (b - a + 1) as f32;
        }
    }
    out
}

/// The boundary pixels of `filled` (an object pixel with a 4-neighbour outside it, or on the
/// image border) within the box `(x0, y0, x1, y1)`, each with the orientation in `[0, π)` of
/// the gradient of the mask blurred over 5 × 5 pixels.
pub fn boundary_edgels(
    width: usize,
    height: usize,
    filled: &[bool],
    (bx0, by0, bx1, by1): (usize, usize, usize, usize),
) -> Vec<(usize, usize, f32)> {
    let smooth = box_blur(width, height, filled, 2);
    let at = |x: usize, y: usize| smooth[y * width + x];
    let inside = |x: isize, y: isize| {
        x >= 0
            && y >= 0
            && (x as usize) < width
            && (y as usize) < height
            && filled[y as usize * width + x as usize]
    };
    let mut boundary = Vec::new();
    for y in by0..by1 {
        for x in bx0..bx1 {
            if !filled[y * width + x] {
                continue;
            }
            let (xi, yi) = (x as isize, y as isize);
            if inside(xi - 1, yi) && inside(xi + 1, yi) && inside(xi, yi - 1) && inside(xi, yi + 1)
            {
                continue;
            }
            let gx = at((x + 1).min(width - 1), y) - at(x.saturating_sub(1), y);
            let gy = at(x, (y + 1).min(height - 1)) - at(x, y.saturating_sub(1));
            let mut th = gy.atan2(gx);
            if th < 0.0 {
                th += std::f32::consts::PI;
            }
            if th >= std::f32::consts::PI {
                th -= std::f32::consts::PI;
            }
            boundary.push((x, y, th));
        }
    }
    boundary
}

/// Pixels of margin around each mask when its contour is traced: room for the blur, so a
/// mask that touches its box's edge still gets outward orientations.
const TRACE_PAD: usize = 3;

/// One mask over part of an image: its top-left pixel, its width, and its row-major pixels.
pub struct MaskPart<'a> {
    /// Left column and top row in the image.
    pub origin: (usize, usize),
    /// Columns.
    pub width: usize,
    /// `width × rows` flags.
    pub mask: &'a [bool],
}

/// The exterior contours of several masks as one `width × height` edge map: each mask's
/// boundary edgels ([`boundary_edgels`], holes filled), traced on the mask alone so that two
/// touching masks both keep their contour.
pub fn silhouette_edge_map(width: usize, height: usize, parts: &[MaskPart]) -> EdgeMap {
    let mut edges = vec![0u8; width * height];
    let mut orientation = vec![0f32; width * height];
    for p in parts {
        if p.width == 0 || p.mask.is_empty() {
            continue;
        }
        let rows = p.mask.len() / p.width;
        let (lw, lh) = (p.width + 2 * TRACE_PAD, rows + 2 * TRACE_PAD);
        let mut local = vec![0u8; lw * lh];
        for (i, &m) in p.mask.iter().enumerate() {
            if m {
                local[(i / p.width + TRACE_PAD) * lw + i % p.width + TRACE_PAD] = 1;
            }
        }
        let filled = fill_holes(lw, lh, &local);
        for (x, y, th) in boundary_edgels(lw, lh, &filled, (0, 0, lw, lh)) {
            let (gx, gy) = (x + p.origin.0, y + p.origin.1);
            if gx < TRACE_PAD || gy < TRACE_PAD {
                continue;
            }
            let (gx, gy) = (gx - TRACE_PAD, gy - TRACE_PAD);
            if gx < width && gy < height {
                edges[gy * width + gx] = 1;
                orientation[gy * width + gx] = th;
            }
        }
    }
    EdgeMap {
        width,
        height,
        edges,
        orientation,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_square_masks_contour_is_its_outline_with_image_edge_orientations() {
        // A 10×10 square at (5, 4) in a 30×20 image.
        let mut m = vec![false; 10 * 10];
        m.iter_mut().for_each(|v| *v = true);
        let e = silhouette_edge_map(
            30,
            20,
            &[MaskPart {
                origin: (5, 4),
                width: 10,
                mask: &m,
            }],
        );
        // Oracle: exactly the 36 border pixels of the square are edgels.
        for y in 0..20 {
            for x in 0..30 {
                let inside = (5..15).contains(&x) && (4..14).contains(&y);
                let border = inside && (x == 5 || x == 14 || y == 4 || y == 13);
                assert_eq!(e.edges[y * 30 + x] == 1, border, "({x}, {y})");
            }
        }
        let pi = std::f32::consts::PI;
        // Left side: gradient along x, orientation ≈ 0 (mod π); top: ≈ π/2.
        let left = e.orientation[8 * 30 + 5];
        assert!(left.min(pi - left) < 0.05, "{left}");
        assert!((e.orientation[4 * 30 + 9] - pi / 2.0).abs() < 0.05);
    }

    #[test]
    fn a_ring_keeps_only_its_exterior_contour_and_touching_masks_both_keep_theirs() {
        let mut ring = vec![true; 9 * 9];
        for y in 3..6 {
            for x in 3..6 {
                ring[y * 9 + x] = false;
            }
        }
        let other = vec![true; 4 * 9];
        let e = silhouette_edge_map(
            20,
            12,
            &[
                MaskPart {
                    origin: (1, 1),
                    width: 9,
                    mask: &ring,
                },
                MaskPart {
                    origin: (10, 1),
                    width: 4,
                    mask: &other,
                },
            ],
        );
        // The hole's rim is not an edge; both touching masks have their shared side.
        assert_eq!(e.edges[5 * 20 + 3], 0);
        assert_eq!(e.edges[5 * 20 + 9], 1);
        assert_eq!(e.edges[5 * 20 + 10], 1);
    }
}
