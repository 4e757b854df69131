//! Evaluation plots as PNG bytes (no file I/O): precision/recall curves (one panel, or one
//! small panel per class) and reliability diagrams.
//!
//! Lines are drawn by plotters into an in-memory RGB buffer; text and filled bars come from
//! [`crate::draw`] because this build of plotters has no font support. Drawing into a buffer
//! of the right size cannot fail, so plotters' errors are ignored rather than unwrapped: no
//! input can panic here.

use image::{Rgb, RgbImage};
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::draw;
use crate::eval::reliability::{expected_calibration_error, Bin};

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

/// One text line of the 5×7 font, with spacing.
const LINE: i32 = 11;
const INK: Rgb<u8> = Rgb([40, 40, 40]);
const GRID: RGBColor = RGBColor(225, 225, 225);

/// Fill of a reliability bar and its outline.
const BAR: Rgb<u8> = Rgb([158, 202, 225]);
const BAR_EDGE: RGBColor = RGBColor(49, 130, 189);
/// The gap between a bin's mean score and its observed precision.
const GAP: RGBColor = RGBColor(214, 39, 40);
/// The diagonal (perfect calibration).
const IDEAL: RGBColor = RGBColor(120, 120, 120);

/// Largest number of panels drawn side by side.
const MAX_COLS: usize = 4;

/// An axes rectangle in image pixels (`x0 < x1`, `y0 < y1`), mapping `[0, 1]²` onto it with y
/// up.
#[derive(Clone, Copy, Debug)]
struct Axes {
    x0: i32,
    y0: i32,
    x1: i32,
    y1: i32,
}

impl Axes {
    /// Pixel of `(x, y)`, both clamped to `[0, 1]`.
    fn px(&self, x: f32, y: f32) -> (i32, i32) {
        let x = x.clamp(0.0, 1.0);
        let y = y.clamp(0.0, 1.0);
        (
            self.x0 + (x * (self.x1 - self.x0) as f32).round() as i32,
            self.y1 - (y * (self.y1 - self.y0) as f32).round() as i32,
        )
    }

    /// Grid lines every 0.1 and the frame.
    fn grid(&self, root: &DrawingArea<BitMapBackend<'_>, Shift>) {
        for k in 1..10 {
            let t = k as f32 / 10.0;
            let _ = root.draw(&PathElement::new(
                vec![self.px(t, 0.0), self.px(t, 1.0)],
                GRID,
            ));
            let _ = root.draw(&PathElement::new(
                vec![self.px(0.0, t), self.px(1.0, t)],
                GRID,
            ));
        }
        self.frame(root);
    }

    fn frame(&self, root: &DrawingArea<BitMapBackend<'_>, Shift>) {
        let _ = root.draw(&Rectangle::new(
            [(self.x0, self.y0), (self.x1, self.y1)],
            BLACK,
        ));
    }

    /// Tick labels 0, 0.5, 1: with `x_ticks` under the x axis, with `y_ticks` left of the y
    /// axis.
    fn ticks(&self, img: &mut RgbImage, x_ticks: bool, y_ticks: bool) {
        for (t, s) in [(0.0, "0"), (0.5, "0.5"), (1.0, "1")] {
            let (tw, _) = draw::text_size(s, 1);
            if x_ticks {
                let (px, py) = self.px(t, 0.0);
                text(img, px - tw as i32 / 2, py + 5, s);
            }
            if y_ticks {
                let (px, py) = self.px(0.0, t);
                text(img, px - tw as i32 - 5, py - 3, s);
            }
        }
    }
}

/// `n` cells of `cell_w × cell_h` pixels in rows of at most [`MAX_COLS`], under a header
/// `header` pixels high; the whole image is `w × h` (at most [`MAX_SIDE`] high).
struct Grid {
    cols: usize,
    cell_w: u32,
    cell_h: u32,
    header: u32,
    w: u32,
    h: u32,
}

impl Grid {
    fn new(n: usize, cell_w: u32, cell_h: u32, header: u32) -> Grid {
        let cols = n.clamp(1, MAX_COLS);
        let rows = n.max(1).div_ceil(cols);
        Grid {
            cols,
            cell_w,
            cell_h,
            header,
            w: cols as u32 * cell_w,
            h: (header + rows as u32 * cell_h).min(MAX_SIDE),
        }
    }

    /// Top-left pixel of cell `k`.
    fn origin(&self, k: usize) -> (i32, i32) {
        (
            (k % self.cols) as i32 * self.cell_w as i32,
            self.header as i32 + (k / self.cols) as i32 * self.cell_h as i32,
        )
    }

    /// A white RGB buffer of the whole image.
    fn buffer(&self) -> Vec<u8> {
        vec![255u8; (self.w * self.h * 3) as usize]
    }
}

fn text(img: &mut RgbImage, x: i32, y: i32, s: &str) {
    draw::draw_text(img, x as i64, y as i64, s, 1, INK);
}

fn text_centred(img: &mut RgbImage, cx: i32, y: i32, s: &str) {
    let (tw, _) = draw::text_size(s, 1);
    text(img, cx - tw as i32 / 2, y, s);
}

/// Run `f` with a plotters drawing area over the RGB buffer `buf` (`w × h × 3`).
fn with_plotters(
    buf: &mut [u8],
    w: u32,
    h: u32,
    f: impl FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>),
) {
    let root = BitMapBackend::with_buffer(buf, (w, h)).into_drawing_area();
    f(&root);
    let _ = root.present();
}

/// Run `f` on the buffer seen as an image (for text and filled rectangles).
fn with_image(buf: &mut Vec<u8>, w: u32, h: u32, f: impl FnOnce(&mut RgbImage)) {
    let mut img = RgbImage::from_raw(w, h, std::mem::take(buf)).expect("buffer is w*h*3");
    f(&mut img);
    *buf = img.into_raw();
}

fn png(buf: Vec<u8>, w: u32, h: u32) -> Vec<u8> {
    let img = RgbImage::from_raw(w, h, buf).expect("buffer is w*h*3");
    let mut out = Vec::new();
    image::DynamicImage::ImageRgb8(img)
        .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .expect("PNG encoding into memory cannot fail");
    out
}

/// A curve's finite points in pixels; one point is a dot, several a line.
fn draw_curve(
    root: &DrawingArea<BitMapBackend<'_>, Shift>,
    axes: &Axes,
    pts: &[(f32, f32)],
    colour: [u8; 3],
) {
    let style = RGBColor(colour[0], colour[1], colour[2]).stroke_width(2);
    let px: Vec<(i32, i32)> = pts
        .iter()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .map(|&(x, y)| axes.px(x, y))
        .collect();
    if px.len() == 1 {
        let _ = root.draw(&Circle::new(px[0], 3, style.filled()));
    } else if !px.is_empty() {
        let _ = root.draw(&PathElement::new(px, style));
    }
}

/// A precision (y) over recall (x) plot of labelled curves, as PNG bytes. Each curve is a list
/// of `(recall, precision)` points in `[0, 1]`; non-finite points are skipped and values are
/// clamped to `[0, 1]`. `width` and `height` are clamped to `[MIN_SIDE, MAX_SIDE]`.
pub fn plot_pr(curves: &[(String, Vec<(f32, f32)>)], width: u32, height: u32) -> Vec<u8> {
    plot_xy(curves, width, height, "RECALL", "PRECISION")
}

/// The same plot with other axis labels.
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
    let axes = Axes {
        x0: MARGIN_L as i32,
        y0: MARGIN_T as i32,
        x1: (w - MARGIN_R) as i32,
        y1: (h - MARGIN_B) as i32,
    };
    with_plotters(&mut buf, w, h, |root| {
        axes.grid(root);
        for (i, (_, pts)) in curves.iter().enumerate() {
            draw_curve(root, &axes, pts, COLORS[i % COLORS.len()]);
        }
    });
    with_image(&mut buf, w, h, |img| {
        axes.ticks(img, true, true);
        text_centred(img, (axes.x0 + axes.x1) / 2, h as i32 - 11, x_label);
        text(img, 4, 5, y_label);
        // Legend, top right inside the axes, one line per curve.
        let longest = curves
            .iter()
            .map(|(l, _)| l.chars().count())
            .max()
            .unwrap_or(0);
        let (lw, _) = draw::text_size(&"X".repeat(longest.max(1)), 1);
        let lx = axes.x1 - lw as i32 - 20;
        for (i, (label, _)) in curves.iter().enumerate() {
            let ly = axes.y0 + 6 + LINE * i as i32;
            let c = COLORS[i % COLORS.len()];
            draw::fill_rect(img, lx as i64, ly as i64, 10, 7, Rgb(c));
            text(img, lx + 14, ly, label);
        }
    });
    png(buf, w, h)
}

/// One labelled curve of a panel: `(panel, label, points)`.
pub type PanelCurve = (String, String, Vec<(f32, f32)>);

/// Precision (y) over recall (x), one small panel per distinct `panel` name (in order of first
/// appearance; a class, say), each with its curves (a run each: with and without the priors)
/// and a legend under it. The `i`-th curve of a panel has the `i`-th colour, so curves from
/// the same run share a colour across panels when every panel lists its runs in the same
/// order. At most four panels a row, each `panel_side` pixels wide (clamped to
/// `[MIN_SIDE, MAX_SIDE / 4]`). Points as in [`plot_pr`].
pub fn plot_pr_panels(curves: &[PanelCurve], panel_side: u32) -> Vec<u8> {
    // (panel, its curves as (label, points)), in order of first appearance.
    type Curves<'a> = Vec<(&'a str, &'a [(f32, f32)])>;
    let mut panels: Vec<(&str, Curves<'_>)> = Vec::new();
    for (panel, label, pts) in curves {
        match panels.iter_mut().find(|(p, _)| p == panel) {
            Some((_, list)) => list.push((label, pts)),
            None => panels.push((panel, vec![(label, pts)])),
        }
    }
    let legend = panels.iter().map(|(_, l)| l.len()).max().unwrap_or(0) as u32;
    let side = panel_side.clamp(MIN_SIDE, MAX_SIDE / MAX_COLS as u32);
    // Title, axes (side − margins), ticks, then the legend's lines.
    let grid = Grid::new(
        panels.len(),
        side,
        side + legend * LINE as u32,
        2 * LINE as u32 + 4,
    );
    let (w, h, cols) = (grid.w, grid.h, grid.cols);
    let mut buf = grid.buffer();
    let axes_of = |k: usize| {
        let (cx, cy) = grid.origin(k);
        Axes {
            x0: cx + MARGIN_L as i32,
            y0: cy + MARGIN_T as i32,
            x1: cx + (side - MARGIN_R) as i32,
            y1: cy + (side - MARGIN_B) as i32,
        }
    };
    with_plotters(&mut buf, w, h, |root| {
        for (k, (_, list)) in panels.iter().enumerate() {
            let axes = axes_of(k);
            axes.grid(root);
            for (i, (_, pts)) in list.iter().enumerate() {
                draw_curve(root, &axes, pts, COLORS[i % COLORS.len()]);
            }
        }
    });
    with_image(&mut buf, w, h, |img| {
        text(
            img,
            6,
            4,
            "PRECISION (Y) OVER RECALL (X), ONE PANEL PER CLASS",
        );
        for (k, (panel, list)) in panels.iter().enumerate() {
            let axes = axes_of(k);
            text_centred(img, (axes.x0 + axes.x1) / 2, axes.y0 - LINE, panel);
            axes.ticks(img, true, k % cols == 0);
            for (i, (label, _)) in list.iter().enumerate() {
                let ly = axes.y1 + 17 + LINE * i as i32;
                draw::fill_rect(
                    img,
                    axes.x0 as i64,
                    ly as i64,
                    10,
                    7,
                    Rgb(COLORS[i % COLORS.len()]),
                );
                text(img, axes.x0 + 14, ly, label);
            }
        }
    });
    png(buf, w, h)
}

/// A count in at most five characters: `35126`, `123K`, `4.2M`.
fn short_count(n: usize) -> String {
    match n {
        0..=99_999 => n.to_string(),
        100_000..=999_999 => format!("{}K", n / 1000),
        _ => format!("{:.1}M", n as f64 / 1e6),
    }
}

/// Reliability diagrams, one panel per `(title, bins)` side by side (at most four a row, each
/// `panel_width` pixels wide, clamped to `[MIN_SIDE, MAX_SIDE / 4]`). In each panel, for every
/// non-empty bin of scores `[lo, hi)`: a bar as high as the observed precision of its
/// detections, a dot at (their mean score, that precision) with a red line down or up to the
/// diagonal (the calibration gap), and the diagonal itself (perfect calibration). Under the
/// axes, the number of detections in each bin, written out and as a bar on a log scale. The
/// title carries the expected calibration error of the bins.
pub fn plot_reliability(panels: &[(String, Vec<Bin>)], panel_width: u32) -> Vec<u8> {
    let side = panel_width.clamp(MIN_SIDE, MAX_SIDE / MAX_COLS as u32);
    let axes_side = side as i32 - MARGIN_L as i32 - MARGIN_R as i32;
    // Title line, square axes, count numbers, the log-count strip, ticks and the x label.
    let strip = 40;
    let cell_h = (MARGIN_T as i32 + axes_side + 4 + LINE + strip + 6 + 2 * LINE + 4) as u32;
    let grid = Grid::new(panels.len(), side, cell_h, 3 * LINE as u32 + 4);
    let (w, h) = (grid.w, grid.h);
    let mut buf = grid.buffer();
    let layout = |k: usize| {
        let (cx, cy) = grid.origin(k);
        let main = Axes {
            x0: cx + MARGIN_L as i32,
            y0: cy + MARGIN_T as i32,
            x1: cx + MARGIN_L as i32 + axes_side,
            y1: cy + MARGIN_T as i32 + axes_side,
        };
        let counts = Axes {
            x0: main.x0,
            y0: main.y1 + 4 + LINE,
            x1: main.x1,
            y1: main.y1 + 4 + LINE + strip,
        };
        (main, counts)
    };
    let log_max = panels
        .iter()
        .flat_map(|(_, b)| b.iter().map(|b| b.count))
        .max()
        .map(|m| (m as f64 + 1.0).log10() as f32)
        .unwrap_or(1.0)
        .max(1e-6);
    let log_h = |count: usize| (count as f64 + 1.0).log10() as f32 / log_max;
    // Bars first, under the grid lines' frame and the curves.
    with_image(&mut buf, w, h, |img| {
        for (k, (_, bins)) in panels.iter().enumerate() {
            let (main, counts) = layout(k);
            for b in bins.iter().filter(|b| b.count > 0) {
                for (axes, top, fill) in [
                    (&main, b.precision, BAR),
                    (&counts, log_h(b.count), Rgb([200, 200, 200])),
                ] {
                    let (xa, ya) = axes.px(b.lo, top);
                    let (xb, yb) = axes.px(b.hi, 0.0);
                    let (wb, hb) = ((xb - xa).max(0) as u32, (yb - ya).max(0) as u32);
                    draw::fill_rect(img, xa as i64, ya as i64, wb, hb, fill);
                }
            }
        }
    });
    with_plotters(&mut buf, w, h, |root| {
        for (k, (_, bins)) in panels.iter().enumerate() {
            let (main, counts) = layout(k);
            for t in 1..10 {
                let t = t as f32 / 10.0;
                let _ = root.draw(&PathElement::new(
                    vec![main.px(0.0, t), main.px(1.0, t)],
                    GRID,
                ));
            }
            for b in bins.iter().filter(|b| b.count > 0) {
                let (xa, ya) = main.px(b.lo, b.precision);
                let (xb, yb) = main.px(b.hi, 0.0);
                let _ = root.draw(&Rectangle::new([(xa, ya), (xb, yb)], BAR_EDGE));
            }
            let _ = root.draw(&PathElement::new(
                vec![main.px(0.0, 0.0), main.px(1.0, 1.0)],
                IDEAL.stroke_width(2),
            ));
            for b in bins.iter().filter(|b| b.count > 0) {
                if !(b.mean_score.is_finite() && b.precision.is_finite()) {
                    continue;
                }
                let _ = root.draw(&PathElement::new(
                    vec![
                        main.px(b.mean_score, b.mean_score),
                        main.px(b.mean_score, b.precision),
                    ],
                    GAP.stroke_width(2),
                ));
                let _ = root.draw(&Circle::new(
                    main.px(b.mean_score, b.precision),
                    3,
                    BLACK.filled(),
                ));
            }
            main.frame(root);
            counts.frame(root);
        }
    });
    with_image(&mut buf, w, h, |img| {
        text(
            img,
            6,
            4,
            "RELIABILITY: OBSERVED PRECISION (BARS, Y) OF THE DETECTIONS IN EACH SCORE BIN (X).",
        );
        text(
            img,
            6,
            4 + LINE,
            "DOT: MEAN SCORE OF THE BIN, RED: ITS GAP TO THE DIAGONAL (PERFECT CALIBRATION).",
        );
        text(
            img,
            6,
            4 + 2 * LINE,
            "UNDER EACH PANEL: DETECTIONS PER BIN (NUMBER, AND GREY BAR ON A LOG SCALE).",
        );
        for (k, (title, bins)) in panels.iter().enumerate() {
            let (main, counts) = layout(k);
            let ece = expected_calibration_error(bins);
            text_centred(
                img,
                (main.x0 + main.x1) / 2,
                main.y0 - LINE,
                &format!("{title}  ECE {ece:.3}"),
            );
            // The x ticks go under the count strip, below the row of counts.
            main.ticks(img, false, true);
            counts.ticks(img, true, false);
            for b in bins.iter().filter(|b| b.count > 0) {
                let (x, _) = main.px((b.lo + b.hi) / 2.0, 0.0);
                text_centred(img, x, main.y1 + 3, &short_count(b.count));
            }
            let (px, _) = counts.px(0.0, 0.0);
            text(img, px - 12, counts.y0 + strip / 2 - 3, "N");
            text_centred(img, (main.x0 + main.x1) / 2, counts.y1 + 6 + LINE, "SCORE");
            text(img, main.x0 - 40, main.y0 - LINE, "PREC.");
        }
    });
    png(buf, w, h)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::reliability;

    fn decode(png: &[u8]) -> RgbImage {
        image::load_from_memory(png).unwrap().to_rgb8()
    }

    fn count(img: &RgbImage, c: [u8; 3]) -> usize {
        img.pixels().filter(|p| p.0 == c).count()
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
            let n = count(&img, *c);
            assert!(n > 50, "colour {c:?} has {n} pixels");
        }
        // The third colour is not used.
        assert_eq!(count(&img, COLORS[2]), 0);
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
        let _ = decode(&plot_pr_panels(&[], 0));
        let _ = decode(&plot_reliability(&[], 0));
        let nan = vec![(
            "x".to_string(),
            vec![Bin {
                lo: 0.0,
                hi: 1.0,
                mean_score: f32::NAN,
                precision: f32::INFINITY,
                count: usize::MAX,
            }],
        )];
        let _ = decode(&plot_reliability(&nan, 300));
    }

    #[test]
    fn one_panel_per_class_with_a_colour_per_run() {
        let mut curves = Vec::new();
        for class in ["bowl", "box", "can", "mug", "pot"] {
            curves.push((
                class.to_string(),
                "no prior".to_string(),
                vec![(0.0, 0.5), (1.0, 0.1)],
            ));
            curves.push((
                class.to_string(),
                "prior".to_string(),
                vec![(0.0, 1.0), (0.8, 0.6)],
            ));
        }
        let img = decode(&plot_pr_panels(&curves, 240));
        // Five panels: four in the first row, one in the second.
        assert_eq!(img.width(), 4 * 240);
        assert!(img.height() > 2 * 240);
        // Two colours only, the same in every panel.
        assert!(count(&img, COLORS[0]) > 5 * 100);
        assert!(count(&img, COLORS[1]) > 5 * 100);
        assert_eq!(count(&img, COLORS[2]), 0);
        // The fifth panel (second row, first column) has both curves; the cell to its right is
        // empty (white).
        let row2 = (img.height() * 3 / 4) as u32;
        let has = |c: [u8; 3], x0: u32, x1: u32| {
            (x0..x1).any(|x| (row2 - 80..img.height()).any(|y| img.get_pixel(x, y).0 == c))
        };
        assert!(has(COLORS[0], 0, 240) && has(COLORS[1], 0, 240));
        assert!(!has(COLORS[0], 240, 480));
    }

    #[test]
    fn reliability_diagram_has_bars_gaps_and_the_diagonal() {
        let mut s = Vec::new();
        for i in 0..200 {
            // Scores 0.05..0.95, right half as often as the score says, minus 0.2.
            let score = 0.05 + 0.9 * (i as f32 / 199.0);
            s.push((score, (i % 10) as f32 / 10.0 < score - 0.2));
        }
        let bins = reliability(&s, 10);
        let img = decode(&plot_reliability(
            &[("calibrated".into(), bins.clone())],
            400,
        ));
        assert_eq!(img.width(), 400);
        let bar = count(&img, BAR.0);
        assert!(bar > 2000, "bars: {bar}");
        // Over-confident scores: red gaps.
        assert!(count(&img, [GAP.0, GAP.1, GAP.2]) > 50);
        assert!(count(&img, [IDEAL.0, IDEAL.1, IDEAL.2]) > 300);
        // An empty bin draws no bar: a diagram of one bin has fewer bar pixels.
        let one: Vec<Bin> = bins
            .iter()
            .map(|b| {
                if b.lo < 0.85 {
                    Bin { count: 0, ..*b }
                } else {
                    *b
                }
            })
            .collect();
        let img1 = decode(&plot_reliability(&[("x".into(), one)], 400));
        assert!(count(&img1, BAR.0) * 4 < bar);
    }

    #[test]
    fn short_counts_fit_five_characters() {
        assert_eq!(short_count(35126), "35126");
        assert_eq!(short_count(123_456), "123K");
        assert_eq!(short_count(4_200_000), "4.2M");
    }
}
