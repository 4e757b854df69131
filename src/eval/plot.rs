//! Precision/recall plots as PNG bytes (no file I/O).
//!
//! Lines are drawn by plotters into an in-memory RGB buffer; text comes from [`crate::draw`]
//! because this build of plotters has no font support.

use image::{Rgb, RgbImage};
use plotters::prelude::*;

use crate::draw;

/// Smallest plot side accepted, pixels (smaller requests are enlarged).
pub const MIN_SIDE: u32 = 160;
/// Largest plot side accepted, pixels (larger requests are reduced).
pub const MAX_SIDE: u32 = 4096;

/// Line colours, in order of the curves (repeating).
pub const COLORS: [[u8; 3]; 8] = [
    [31, 119, 180],
    [214, 39, 40],
    [44, 160, 44],
    [255, 127, 14],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [23, 190, 207],
];

const MARGIN_L: u32 = 44;
const MARGIN_B: u32 = 30;
const MARGIN_T: u32 = 18;
const MARGIN_R: u32 = 12;

/// A precision (y) over recall (x) plot of labelled curves, as PNG bytes. Each curve is a list
/// of `(recall, precision)` points in `[0, 1]`; non-finite points are skipped and values are
/// clamped to `[0, 1]`. `width` and `height` are clamped to `[MIN_SIDE, MAX_SIDE]`.
pub fn plot_pr(curves: &[(String, Vec<(f32, f32)>)], width: u32, height: u32) -> Vec<u8> {
    plot_xy(curves, width, height, "RECALL", "PRECISION")
}

/// The same plot with other axis labels (for example a reliability diagram: mean score of a
/// bin against the observed precision).
pub fn plot_xy(
    curves: &[(String, Vec<(f32, f32)>)],
    width: u32,
    height: u32,
    x_label: &str,
    y_label: &str,
) -> Vec<u8> {
    let w = width.clamp(MIN_SIDE, MAX_SIDE);
    let h = height.clamp(MIN_SIDE, MAX_SIDE);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    let (x0, y0) = (MARGIN_L as i32, MARGIN_T as i32);
    let (x1, y1) = ((w - MARGIN_R) as i32, (h - MARGIN_B) as i32);
    let to_px = |r: f32, p: f32| -> (i32, i32) {
        let r = r.clamp(0.0, 1.0);
        let p = p.clamp(0.0, 1.0);
        (
            x0 + (r * (x1 - x0) as f32).round() as i32,
            y1 - (p * (y1 - y0) as f32).round() as i32,
        )
    };
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        let grid = RGBColor(225, 225, 225);
        // Drawing into an in-memory buffer of the right size cannot fail; errors are ignored
        // rather than unwrapped so that no input can panic here.
        for k in 1..10 {
            let t = k as f32 / 10.0;
            let _ = root.draw(&PathElement::new(vec![to_px(t, 0.0), to_px(t, 1.0)], grid));
            let _ = root.draw(&PathElement::new(vec![to_px(0.0, t), to_px(1.0, t)], grid));
        }
        let _ = root.draw(&Rectangle::new([(x0, y0), (x1, y1)], BLACK));
        for (i, (_, pts)) in curves.iter().enumerate() {
            let c = COLORS[i % COLORS.len()];
            let style = RGBColor(c[0], c[1], c[2]).stroke_width(2);
            let px: Vec<(i32, i32)> = pts
                .iter()
                .filter(|(r, p)| r.is_finite() && p.is_finite())
                .map(|&(r, p)| to_px(r, p))
                .collect();
            if px.len() == 1 {
                let _ = root.draw(&Circle::new(px[0], 3, style.filled()));
            } else if !px.is_empty() {
                let _ = root.draw(&PathElement::new(px, style));
            }
        }
        let _ = root.present();
    }
    let mut img = RgbImage::from_raw(w, h, buf).expect("buffer is w*h*3");
    let ink = Rgb([40, 40, 40]);
    for (t, s) in [(0.0, "0"), (0.5, "0.5"), (1.0, "1")] {
        let (px, py) = to_px(t, 0.0);
        let (tw, _) = draw::text_size(s, 1);
        draw::draw_text(
            &mut img,
            (px - tw as i32 / 2) as i64,
            (py + 5) as i64,
            s,
            1,
            ink,
        );
        let (px, py) = to_px(0.0, t);
        draw::draw_text(
            &mut img,
            (px - tw as i32 - 5) as i64,
            (py - 3) as i64,
            s,
            1,
            ink,
        );
    }
    let (tw, _) = draw::text_size(x_label, 1);
    draw::draw_text(
        &mut img,
        ((x0 + x1) / 2 - tw as i32 / 2) as i64,
        (h - 11) as i64,
        x_label,
        1,
        ink,
    );
    draw::draw_text(&mut img, 4, 5, y_label, 1, ink);
    // Legend, top right inside the axes, one line per curve.
    let longest = curves
        .iter()
        .map(|(l, _)| l.chars().count())
        .max()
        .unwrap_or(0);
    let (lw, _) = draw::text_size(&"X".repeat(longest.max(1)), 1);
    let lx = (x1 - lw as i32 - 20) as i64;
    for (i, (label, _)) in curves.iter().enumerate() {
        let ly = (y0 + 6 + 11 * i as i32) as i64;
        let c = COLORS[i % COLORS.len()];
        draw::fill_rect(&mut img, lx, ly, 10, 7, Rgb(c));
        draw::draw_text(&mut img, lx + 14, ly, label, 1, ink);
    }
    let mut png = Vec::new();
    image::DynamicImage::ImageRgb8(img)
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .expect("PNG encoding into memory cannot fail");
    png
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode(png: &[u8]) -> RgbImage {
        image::load_from_memory(png).unwrap().to_rgb8()
    }

    #[test]
    fn plot_is_a_png_with_the_curves() {
        let curves = vec![
            (
                "mug 0.83".to_string(),
                vec![(0.0, 1.0), (0.5, 1.0), (1.0, 0.66)],
            ),
            (
                "box".to_string(),
                vec![(0.2, 0.3), (f32::NAN, 0.5), (0.9, 0.2)],
            ),
        ];
        let img = decode(&plot_pr(&curves, 400, 300));
        assert_eq!(img.dimensions(), (400, 300));
        for c in &COLORS[..2] {
            let n = img.pixels().filter(|p| p.0 == *c).count();
            assert!(n > 50, "colour {c:?} has {n} pixels");
        }
        // The third colour is not used.
        assert_eq!(img.pixels().filter(|p| p.0 == COLORS[2]).count(), 0);
        // The high-precision curve passes near the top-left corner of the axes.
        let (x, y) = (MARGIN_L + 20, MARGIN_T);
        let near = (y.saturating_sub(2)..y + 3).any(|yy| img.get_pixel(x, yy).0 == COLORS[0]);
        assert!(near);
    }

    #[test]
    fn degenerate_inputs_do_not_panic() {
        let img = decode(&plot_pr(&[], 0, 0));
        assert_eq!(img.dimensions(), (MIN_SIDE, MIN_SIDE));
        let one = vec![("x".to_string(), vec![(2.0, -1.0)])];
        let a = plot_pr(&one, 200, 200);
        assert_ne!(a, plot_pr(&[], 200, 200));
    }
}
