//! Pure drawing on `image::RgbImage`: hollow and filled rectangles, and text in a small
//! hand-made 5×7 bitmap font with integer scaling. Used for `--annotate` overlays and plot
//! labels.
//!
//! Written by hand because the project's plotters build has no font support (no font files may
//! be vendored) and imageproc's text drawing needs one too. Everything clips to the image:
//! drawing partly or wholly outside never panics.

use image::{Rgb, RgbImage};

use crate::geometry::{BBox, Camera};
use crate::scene::box3d::Box3d;

/// Glyph width in font pixels.
pub const GLYPH_W: u32 = 5;
/// Glyph height in font pixels.
pub const GLYPH_H: u32 = 7;
/// Horizontal advance per character in font pixels (glyph + 1 column of spacing).
pub const ADVANCE: u32 = GLYPH_W + 1;

/// The font: each glyph is 7 rows of 5 bits, bit 4 = leftmost column. Designed for this
/// project (uppercase, digits, `.:-_%/()=?,+` and space); lowercase folds to uppercase and
/// any other character draws as `?`.
#[rustfmt::skip]
const FONT: &[(char, [u8; 7])] = &[
    (' ', [0, 0, 0, 0, 0, 0, 0]),
    ('A', [0b01110, 0b10001, 0b10001, 0b11111, 0b10001, 0b10001, 0b10001]),
    ('B', [0b11110, 0b10001, 0b10001, 0b11110, 0b10001, 0b10001, 0b11110]),
    ('C', [0b01110, 0b10001, 0b10000, 0b10000, 0b10000, 0b10001, 0b01110]),
    ('D', [0b11100, 0b10010, 0b10001, 0b10001, 0b10001, 0b10010, 0b11100]),
    ('E', [0b11111, 0b10000, 0b10000, 0b11110, 0b10000, 0b10000, 0b11111]),
    ('F', [0b11111, 0b10000, 0b10000, 0b11110, 0b10000, 0b10000, 0b10000]),
    ('G', [0b01110, 0b10001, 0b10000, 0b10111, 0b10001, 0b10001, 0b01111]),
    ('H', [0b10001, 0b10001, 0b10001, 0b11111, 0b10001, 0b10001, 0b10001]),
    ('I', [0b01110, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110]),
    ('J', [0b00111, 0b00010, 0b00010, 0b00010, 0b00010, 0b10010, 0b01100]),
    ('K', [0b10001, 0b10010, 0b10100, 0b11000, 0b10100, 0b10010, 0b10001]),
    ('L', [0b10000, 0b10000, 0b10000, 0b10000, 0b10000, 0b10000, 0b11111]),
    ('M', [0b10001, 0b11011, 0b10101, 0b10101, 0b10001, 0b10001, 0b10001]),
    ('N', [0b10001, 0b10001, 0b11001, 0b10101, 0b10011, 0b10001, 0b10001]),
    ('O', [0b01110, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01110]),
    ('P', [0b11110, 0b10001, 0b10001, 0b11110, 0b10000, 0b10000, 0b10000]),
    ('Q', [0b01110, 0b10001, 0b10001, 0b10001, 0b10101, 0b10010, 0b01101]),
    ('R', [0b11110, 0b10001, 0b10001, 0b11110, 0b10100, 0b10010, 0b10001]),
    ('S', [0b01111, 0b10000, 0b10000, 0b01110, 0b00001, 0b00001, 0b11110]),
    ('T', [0b11111, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100]),
    ('U', [0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01110]),
    ('V', [0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01010, 0b00100]),
    ('W', [0b10001, 0b10001, 0b10001, 0b10101, 0b10101, 0b10101, 0b01010]),
    ('X', [0b10001, 0b10001, 0b01010, 0b00100, 0b01010, 0b10001, 0b10001]),
    ('Y', [0b10001, 0b10001, 0b01010, 0b00100, 0b00100, 0b00100, 0b00100]),
    ('Z', [0b11111, 0b00001, 0b00010, 0b00100, 0b01000, 0b10000, 0b11111]),
    ('0', [0b01110, 0b10001, 0b10011, 0b10101, 0b11001, 0b10001, 0b01110]),
    ('1', [0b00100, 0b01100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110]),
    ('2', [0b01110, 0b10001, 0b00001, 0b00010, 0b00100, 0b01000, 0b11111]),
    ('3', [0b11111, 0b00010, 0b00100, 0b00010, 0b00001, 0b10001, 0b01110]),
    ('4', [0b00010, 0b00110, 0b01010, 0b10010, 0b11111, 0b00010, 0b00010]),
    ('5', [0b11111, 0b10000, 0b11110, 0b00001, 0b00001, 0b10001, 0b01110]),
    ('6', [0b00110, 0b01000, 0b10000, 0b11110, 0b10001, 0b10001, 0b01110]),
    ('7', [0b11111, 0b00001, 0b00010, 0b00100, 0b01000, 0b01000, 0b01000]),
    ('8', [0b01110, 0b10001, 0b10001, 0b01110, 0b10001, 0b10001, 0b01110]),
    ('9', [0b01110, 0b10001, 0b10001, 0b01111, 0b00001, 0b00010, 0b01100]),
    ('.', [0b00000, 0b00000, 0b00000, 0b00000, 0b00000, 0b01100, 0b01100]),
    (':', [0b00000, 0b01100, 0b01100, 0b00000, 0b01100, 0b01100, 0b00000]),
    ('-', [0b00000, 0b00000, 0b00000, 0b11111, 0b00000, 0b00000, 0b00000]),
    ('_', [0b00000, 0b00000, 0b00000, 0b00000, 0b00000, 0b00000, 0b11111]),
    ('%', [0b11000, 0b11001, 0b00010, 0b00100, 0b01000, 0b10011, 0b00011]),
    ('/', [0b00000, 0b00001, 0b00010, 0b00100, 0b01000, 0b10000, 0b00000]),
    ('(', [0b00010, 0b00100, 0b01000, 0b01000, 0b01000, 0b00100, 0b00010]),
    (')', [0b01000, 0b00100, 0b00010, 0b00010, 0b00010, 0b00100, 0b01000]),
    ('=', [0b00000, 0b00000, 0b11111, 0b00000, 0b11111, 0b00000, 0b00000]),
    ('?', [0b01110, 0b10001, 0b00001, 0b00010, 0b00100, 0b00000, 0b00100]),
    (',', [0b00000, 0b00000, 0b00000, 0b00000, 0b01100, 0b00100, 0b01000]),
    ('+', [0b00000, 0b00100, 0b00100, 0b11111, 0b00100, 0b00100, 0b00000]),
];

/// The 7 bit-rows of a character's glyph (lowercase folded; unknown → `?`).
pub fn glyph(c: char) -> [u8; 7] {
    let c = c.to_ascii_uppercase();
    FONT.iter()
        .find(|(g, _)| *g == c)
        .or_else(|| FONT.iter().find(|(g, _)| *g == '?'))
        .map(|(_, rows)| *rows)
        .expect("the font has '?'")
}

/// Fill the rectangle `[x, x + w) × [y, y + h)` (pixels; may lie partly or wholly outside).
pub fn fill_rect(img: &mut RgbImage, x: i64, y: i64, w: u32, h: u32, color: Rgb<u8>) {
    let (iw, ih) = (img.width() as i64, img.height() as i64);
    let x0 = x.clamp(0, iw);
    let y0 = y.clamp(0, ih);
    let x1 = x.saturating_add(w as i64).clamp(0, iw);
    let y1 = y.saturating_add(h as i64).clamp(0, ih);
    for yy in y0..y1 {
        for xx in x0..x1 {
            img.put_pixel(xx as u32, yy as u32, color);
        }
    }
}

/// Outline the rectangle `[x, x + w) × [y, y + h)` with a border `thickness` pixels wide,
/// drawn inside the rectangle (a thickness of at least half the side fills it).
pub fn draw_rect(
    img: &mut RgbImage,
    x: i64,
    y: i64,
    w: u32,
    h: u32,
    thickness: u32,
    color: Rgb<u8>,
) {
    if w == 0 || h == 0 || thickness == 0 {
        return;
    }
    let tx = thickness.min(w);
    let ty = thickness.min(h);
    fill_rect(img, x, y, w, ty, color);
    fill_rect(img, x, y.saturating_add((h - ty) as i64), w, ty, color);
    fill_rect(img, x, y, tx, h, color);
    fill_rect(img, x.saturating_add((w - tx) as i64), y, tx, h, color);
}

/// Outline a box (rounded to whole pixels, see [`BBox::clamp_to_pixels`] for the rounding).
pub fn draw_bbox(img: &mut RgbImage, b: &BBox, thickness: u32, color: Rgb<u8>) {
    if !(b.x0.is_finite() && b.y0.is_finite() && b.x1.is_finite() && b.y1.is_finite()) {
        return;
    }
    let x0 = b.x0.round() as i64;
    let y0 = b.y0.round() as i64;
    let w = (b.x1.round() as i64 - x0).clamp(0, u32::MAX as i64) as u32;
    let h = (b.y1.round() as i64 - y0).clamp(0, u32::MAX as i64) as u32;
    draw_rect(img, x0, y0, w, h, thickness, color);
}

/// The `(width, height)` in pixels that [`draw_text`] covers for `text` at `scale`
/// (one line; no trailing spacing column).
pub fn text_size(text: &str, scale: u32) -> (u32, u32) {
    let n = text.chars().count() as u32;
    if n == 0 || scale == 0 {
        return (0, 0);
    }
    (
        (n.saturating_mul(ADVANCE) - 1).saturating_mul(scale),
        GLYPH_H.saturating_mul(scale),
    )
}

/// Draw one line of text with its top-left corner at `(x, y)`, each font pixel a
/// `scale × scale` square. Returns the covered size, as [`text_size`].
pub fn draw_text(
    img: &mut RgbImage,
    x: i64,
    y: i64,
    text: &str,
    scale: u32,
    color: Rgb<u8>,
) -> (u32, u32) {
    if scale == 0 {
        return (0, 0);
    }
    for (i, c) in text.chars().enumerate() {
        let gx = x.saturating_add((i as i64).saturating_mul(ADVANCE as i64 * scale as i64));
        for (row, bits) in glyph(c).iter().enumerate() {
            for col in 0..GLYPH_W {
                if bits & (1 << (GLYPH_W - 1 - col)) != 0 {
                    fill_rect(
                        img,
                        gx.saturating_add(col as i64 * scale as i64),
                        y.saturating_add(row as i64 * scale as i64),
                        scale,
                        scale,
                        color,
                    );
                }
            }
        }
    }
    text_size(text, scale)
}

/// Text on a filled background padded by `scale` pixels on every side (an overlay label).
/// Returns the size of the background.
#[allow(clippy::too_many_arguments)]
pub fn draw_label(
    img: &mut RgbImage,
    x: i64,
    y: i64,
    text: &str,
    scale: u32,
    fg: Rgb<u8>,
    bg: Rgb<u8>,
) -> (u32, u32) {
    let (w, h) = text_size(text, scale);
    let pad = scale.saturating_mul(2);
    let (bw, bh) = (w.saturating_add(pad), h.saturating_add(pad));
    fill_rect(img, x, y, bw, bh, bg);
    draw_text(
        img,
        x.saturating_add(scale as i64),
        y.saturating_add(scale as i64),
        text,
        scale,
        fg,
    );
    (bw, bh)
}

/// A copy of `rgb` with every detection's box, its 3D box as a wireframe projected through
/// `camera` ([`draw_box3d`]) when it has one, and a `class score` label drawn on it: the
/// overlay of `detect --annotate` and of the server's `?annotate=true`.
pub fn overlay_detections(
    rgb: &RgbImage,
    dets: &[crate::detect::Detection],
    camera: &Camera,
) -> RgbImage {
    const PALETTE: [[u8; 3]; 6] = [
        [0, 220, 0],
        [255, 64, 64],
        [64, 160, 255],
        [255, 200, 0],
        [255, 0, 255],
        [0, 255, 255],
    ];
    let mut img = rgb.clone();
    for d in dets {
        let h = d
            .class
            .bytes()
            .fold(0usize, |a, b| a.wrapping_mul(31).wrapping_add(b as usize));
        let c = Rgb(PALETTE[h % PALETTE.len()]);
        draw_bbox(&mut img, &d.bbox, 2, c);
        if let Some(b) = &d.box3d {
            draw_box3d(&mut img, b, camera, c);
        }
        let label = format!("{} {:.2}", d.class, d.score);
        let (_, th) = text_size(&label, 2);
        let y = (d.bbox.y0 as i64 - th as i64 - 4).max(0);
        draw_label(&mut img, d.bbox.x0 as i64, y, &label, 2, Rgb([0, 0, 0]), c);
    }
    img
}

/// [`overlay_detections`] drawn over the object segments ([`draw_segments`]): the overlay of
/// `detect --annotate` and of the server's `?annotate=true`. With no segments (a window
/// search), exactly [`overlay_detections`].
pub fn overlay_scene(
    rgb: &RgbImage,
    segments: &[crate::scene::Segment],
    dets: &[crate::detect::Detection],
    camera: &Camera,
) -> RgbImage {
    if segments.is_empty() {
        return overlay_detections(rgb, dets, camera);
    }
    let mut base = rgb.clone();
    draw_segments(&mut base, segments);
    overlay_detections(&base, dets, camera)
}

/// Nearest depth at which an edge is drawn, metres: the part of an edge nearer the camera
/// (or behind it) is cut off before projecting.
const NEAR_M: f32 = 0.01;

/// The 12 edges of `b` projected through `camera`, one pixel wide: each edge clipped to
/// `z ≥ NEAR_M` in 3D, then to the image in 2D, so a box partly behind the camera or far
/// outside the frame draws what is in view and never panics.
pub fn draw_box3d(img: &mut RgbImage, b: &Box3d, camera: &Camera, color: Rgb<u8>) {
    let c = b.corners();
    for (i, j) in Box3d::EDGES {
        let (mut p, mut q) = (c[i], c[j]);
        if !(p.iter().chain(&q).all(|v| v.is_finite())) || (p[2] < NEAR_M && q[2] < NEAR_M) {
            continue;
        }
        // Cut at the near plane.
        for (a, o) in [(&mut p, q), (&mut q, c[i])] {
            if a[2] < NEAR_M {
                let t = (NEAR_M - a[2]) / (o[2] - a[2]);
                *a = [0, 1, 2].map(|k| a[k] + t * (o[k] - a[k]));
            }
        }
        let proj = |v: [f32; 3]| {
            [
                camera.fx * v[0] / v[2] + camera.cx,
                camera.fy * v[1] / v[2] + camera.cy,
            ]
        };
        draw_line(img, proj(p), proj(q), color);
    }
}

/// A one-pixel line from `a` to `b` (pixel coordinates), clipped to the image first
/// (Liang–Barsky), so its length and the work are bounded by the image's diagonal.
pub fn draw_line(img: &mut RgbImage, a: [f32; 2], b: [f32; 2], color: Rgb<u8>) {
    // In f64: an end a billion pixels away (a corner just in front of the camera) leaves
    // f32 no bits for the pixels inside the image.
    let (w, h) = (img.width() as f64, img.height() as f64);
    let (a, b) = (a.map(|v| v as f64), b.map(|v| v as f64));
    if w == 0.0 || h == 0.0 || !(a.iter().chain(&b).all(|v| v.is_finite())) {
        return;
    }
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    // p · t ≤ q for each of the four sides of [0, w − 1] × [0, h − 1].
    for (p, q) in [
        (-dx, a[0]),
        (dx, w - 1.0 - a[0]),
        (-dy, a[1]),
        (dy, h - 1.0 - a[1]),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    if t0 > t1 {
        return;
    }
    let (x0, y0) = (a[0] + t0 * dx, a[1] + t0 * dy);
    let (x1, y1) = (a[0] + t1 * dx, a[1] + t1 * dy);
    let n = (x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize;
    for k in 0..=n {
        let t = if n == 0 { 0.0 } else { k as f64 / n as f64 };
        let (x, y) = ((x0 + t * (x1 - x0)).round(), (y0 + t * (y1 - y0)).round());
        if x >= 0.0 && y >= 0.0 && x < w && y < h {
            img.put_pixel(x as u32, y as u32, color);
        }
    }
}

/// Tint `img` where `segments` have masks (each segment in its own colour, half blended) and
/// outline each segment's box with a thin line and its id: the overlay of the depth-first
/// stage. Segments are drawn in list order, so later hypotheses (parts, merges) tint over
/// their components.
pub fn draw_segments(img: &mut RgbImage, segments: &[crate::scene::Segment]) {
    const TINTS: [[u8; 3]; 6] = [
        [255, 140, 0],
        [0, 200, 255],
        [180, 0, 255],
        [0, 255, 120],
        [255, 0, 120],
        [200, 255, 0],
    ];
    let (w, h) = img.dimensions();
    for s in segments {
        let t = TINTS[s.id % TINTS.len()];
        let (ox, oy) = s.mask_origin;
        for (k, _) in s.mask.iter().enumerate().filter(|(_, m)| **m) {
            let (x, y) = (ox + k % s.mask_width, oy + k / s.mask_width);
            if x as u32 >= w || y as u32 >= h {
                continue;
            }
            let p = img.get_pixel_mut(x as u32, y as u32);
            for (c, tc) in p.0.iter_mut().zip(t) {
                *c = ((*c as u16 + tc as u16) / 2) as u8;
            }
        }
        draw_bbox(img, &s.bbox, 1, Rgb(t));
        let label = format!("s{}", s.id);
        draw_label(
            img,
            s.bbox.x0 as i64,
            s.bbox.y1 as i64,
            &label,
            1,
            Rgb([0, 0, 0]),
            Rgb(t),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const BLACK: Rgb<u8> = Rgb([0, 0, 0]);
    const RED: Rgb<u8> = Rgb([255, 0, 0]);

    fn changed(img: &RgbImage) -> Vec<(u32, u32)> {
        img.enumerate_pixels()
            .filter(|(_, _, p)| **p != BLACK)
            .map(|(x, y, _)| (x, y))
            .collect()
    }

    #[test]
    fn glyphs_are_distinct_and_fit_five_columns() {
        for (i, (a, ga)) in FONT.iter().enumerate() {
            assert!(ga.iter().all(|r| *r < 32), "{a}");
            for (b, gb) in &FONT[i + 1..] {
                assert_ne!(ga, gb, "{a} and {b} look the same");
            }
        }
        assert_eq!(glyph('a'), glyph('A'));
        assert_eq!(glyph('~'), glyph('?'));
    }

    #[test]
    fn text_stays_in_its_box() {
        let mut img = RgbImage::new(200, 40);
        let (w, h) = draw_text(&mut img, 7, 5, "AP=0.83 mug(4)", 2, RED);
        assert_eq!((w, h), text_size("AP=0.83 mug(4)", 2));
        let px = changed(&img);
        assert!(px.len() > 100);
        for (x, y) in px {
            assert!(
                (7..7 + w).contains(&x) && (5..5 + h).contains(&y),
                "{x},{y}"
            );
        }
    }

    #[test]
    fn rectangles_land_where_asked() {
        let mut img = RgbImage::new(20, 20);
        draw_rect(&mut img, 3, 4, 10, 8, 2, RED);
        for (x, y, p) in img.enumerate_pixels() {
            let inside = (3..13).contains(&x) && (4..12).contains(&y);
            let interior = (5..11).contains(&x) && (6..10).contains(&y);
            assert_eq!(*p == RED, inside && !interior, "{x},{y}");
        }
        let mut img = RgbImage::new(20, 20);
        fill_rect(&mut img, 2, 3, 4, 5, RED);
        assert_eq!(changed(&img).len(), 20);
        let mut img = RgbImage::new(20, 20);
        draw_bbox(&mut img, &BBox::new(1.0, 1.0, 5.0, 5.0), 1, RED);
        assert_eq!(changed(&img).len(), 12);
    }

    #[test]
    fn lines_land_where_asked() {
        let mut img = RgbImage::new(20, 10);
        draw_line(&mut img, [2.0, 3.0], [12.0, 3.0], RED);
        assert_eq!(changed(&img), (2..=12).map(|x| (x, 3)).collect::<Vec<_>>());
        // Far outside on both ends: only the part across the image, one pixel per column.
        let mut img = RgbImage::new(20, 10);
        draw_line(&mut img, [-1e9, 5.0], [1e9, 5.0], RED);
        assert_eq!(changed(&img).len(), 20);
        let mut img = RgbImage::new(20, 10);
        draw_line(&mut img, [-5.0, -5.0], [-1.0, 30.0], RED);
        draw_line(&mut img, [f32::NAN, 0.0], [3.0, 3.0], RED);
        assert!(changed(&img).is_empty());
    }

    /// A box in front of the camera draws its wireframe around its projected centre; one
    /// straddling or behind the camera draws only what is in front, without panicking.
    #[test]
    fn box_wireframes_project_and_clip() {
        use crate::scene::box3d::Footprint;
        let cam = Camera::new(50.0, 50.0, 31.5, 23.5).unwrap();
        let mut b = Box3d {
            center_m: [0.0, 0.0, 1.0],
            size_m: [0.4, 0.2, 0.3],
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            footprint: Footprint::Rectangle,
            caveat: None,
        };
        let mut img = RgbImage::new(64, 48);
        draw_box3d(&mut img, &b, &cam, RED);
        let px = changed(&img);
        assert!(px.len() > 40, "{}", px.len());
        // The nearest face's corners project at ±0.2 / 0.85 · 50 px from the centre.
        let reach = (0.2f32 / 0.85 * 50.0).ceil() as u32 + 1;
        for (x, y) in &px {
            assert!(
                x.abs_diff(32) <= reach && y.abs_diff(24) <= reach,
                "{x},{y}"
            );
        }
        assert_eq!(
            img.get_pixel(32, 24),
            &BLACK,
            "the centre is inside, not on an edge"
        );
        for z in [0.0, -1.0, 0.05, 1e9] {
            b.center_m = [0.0, 0.0, z];
            let mut img = RgbImage::new(64, 48);
            draw_box3d(&mut img, &b, &cam, RED);
            if z < -0.5 {
                assert!(changed(&img).is_empty(), "behind the camera");
            }
        }
        b.size_m = [f32::NAN, 0.1, 0.1];
        draw_box3d(&mut RgbImage::new(8, 8), &b, &cam, RED);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn out_of_bounds_clips(x in -60i64..60, y in -60i64..60, w in 0u32..80, h in 0u32..80,
                               t in 0u32..5, s in 0u32..4) {
            let mut img = RgbImage::new(30, 20);
            fill_rect(&mut img, x, y, w, h, RED);
            // Exactly the intersection with the image is filled.
            let ix = (x.max(0)..(x + w as i64).min(30)).count();
            let iy = (y.max(0)..(y + h as i64).min(20)).count();
            prop_assert_eq!(changed(&img).len(), ix * iy);
            draw_rect(&mut img, x, y, w, h, t, RED);
            draw_text(&mut img, x, y, "Z9%", s, RED);
            draw_label(&mut img, x, y, "x", s, RED, BLACK);
            fill_rect(&mut img, i64::MAX - 3, i64::MIN, u32::MAX, u32::MAX, RED);
            draw_text(&mut img, i64::MAX - 3, 0, "ABC", 3, RED);
        }
    }
}
