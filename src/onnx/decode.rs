//! The two output layouts an image detector's ONNX export may have, the letterbox each one
//! expects, and their decoders. Pure functions over slices: no tract, no I/O.
//!
//! - [`Layout::Yolox`]: YOLOX's raw head (`Megvii-BaseDetection/YOLOX`, `demo_utils.py`):
//!   output `1 × A × (5 + C)`, `A = Σ (S/s)²` over strides 8, 16, 32, in that order, each grid
//!   read row by row; each row `(x, y, log w, log h, objectness, C class scores)` with the
//!   sigmoid already applied to objectness and classes. Input BGR, 0–255, resized by
//!   `r = min(S/h, S/w)` into the top-left corner, padded with 114.
//! - [`Layout::Yolov8`]: Ultralytics YOLOv8/11 exports: output `1 × (4 + C) × A`, boxes
//!   `(cx, cy, w, h)` in input pixels, class scores already sigmoid, no objectness. Input RGB
//!   divided by 255, letterboxed centred, padded with 114.

use crate::geometry::BBox;

/// The strides of both layouts' three heads, in output order.
pub const STRIDES: [usize; 3] = [8, 16, 32];

/// The grey level both layouts pad the letterbox with (0–255).
pub const PAD_VALUE: f32 = 114.0;

/// The network's input, pixels: `width × height` (`1 × 3 × height × width`). An export's
/// square side, or a rectangle that fits a camera's aspect with less padding (for a 4:3
/// frame, `416x320` holds the same 416 × 312 image as the square 416 in 77 % of the pixels,
/// the rectangular inference of Ultralytics' `rect=True`). Both sides are multiples of the
/// largest stride, 32, so that each head's grid is whole.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct InputSize {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
}

/// The largest input side accepted, pixels.
pub const MAX_INPUT_SIDE: usize = 2048;

impl InputSize {
    /// A square input.
    pub fn square(side: usize) -> InputSize {
        InputSize {
            width: side,
            height: side,
        }
    }

    /// Whether both sides are equal.
    pub fn is_square(self) -> bool {
        self.width == self.height
    }

    /// Parse `S` (square) or `WxH`, each side a positive multiple of 32 up to
    /// [`MAX_INPUT_SIDE`]; the error names the rule.
    pub fn parse(s: &str) -> Result<InputSize, String> {
        let side = |v: &str| -> Result<usize, String> {
            let n: usize = v
                .trim()
                .parse()
                .map_err(|_| format!("{v:?} is not a whole number of pixels"))?;
            if n == 0 || !n.is_multiple_of(32) || n > MAX_INPUT_SIDE {
                return Err(format!(
                    "{n}: an input side must be a positive multiple of 32 up to {MAX_INPUT_SIDE}"
                ));
            }
            Ok(n)
        };
        match s.split_once(['x', 'X']) {
            Some((w, h)) => Ok(InputSize {
                width: side(w)?,
                height: side(h)?,
            }),
            None => Ok(InputSize::square(side(s)?)),
        }
    }

    /// Pixels per channel.
    pub fn area(self) -> usize {
        self.width * self.height
    }
}

impl std::fmt::Display for InputSize {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.is_square() {
            write!(f, "{}", self.width)
        } else {
            write!(f, "{}x{}", self.width, self.height)
        }
    }
}

/// Which export an ONNX detector is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// YOLOX raw head, `1 × A × (5 + C)`; BGR 0–255, top-left letterbox.
    Yolox,
    /// YOLOv8/11, `1 × (4 + C) × A`; RGB / 255, centred letterbox.
    Yolov8,
}

impl Layout {
    /// Stable name: `yolox`, `yolov8`.
    pub fn name(self) -> &'static str {
        match self {
            Layout::Yolox => "yolox",
            Layout::Yolov8 => "yolov8",
        }
    }

    /// Parse a stable name (`yolo11` is an alias of `yolov8`: the same output).
    pub fn parse(s: &str) -> Option<Layout> {
        match s {
            "yolox" => Some(Layout::Yolox),
            "yolov8" | "yolo11" => Some(Layout::Yolov8),
            _ => None,
        }
    }

    /// The number of classes of an output of this shape for an `input`-pixel input, or what
    /// is wrong with the shape (for the loader's error message).
    pub fn classes_of_shape(self, shape: &[usize], input: InputSize) -> Result<usize, String> {
        let anchors = anchor_count(input);
        match (self, shape) {
            (Layout::Yolox, &[1, a, k]) if a == anchors && k > 5 => Ok(k - 5),
            (Layout::Yolov8, &[1, k, a]) if a == anchors && k > 4 => Ok(k - 4),
            (Layout::Yolox, _) => Err(format!(
                "the yolox layout needs an output of shape [1, {anchors}, 5 + classes] at input {input} (got {shape:?})"
            )),
            (Layout::Yolov8, _) => Err(format!(
                "the yolov8 layout needs an output of shape [1, 4 + classes, {anchors}] at input {input} (got {shape:?})"
            )),
        }
    }
}

/// The number of grid cells (anchors) of the three heads at an `input`-pixel input.
pub fn anchor_count(input: InputSize) -> usize {
    STRIDES
        .iter()
        .map(|s| (input.width / s) * (input.height / s))
        .sum()
}

/// Where the frame went in the network's input: input pixel = frame pixel · `scale` + pad.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Letterbox {
    /// Input pixels per frame pixel.
    pub scale: f32,
    /// Left padding, input pixels.
    pub pad_x: usize,
    /// Top padding, input pixels.
    pub pad_y: usize,
    /// The resized frame's width in the input, pixels.
    pub width: usize,
    /// The resized frame's height in the input, pixels.
    pub height: usize,
}

impl Letterbox {
    /// The letterbox of a `w × h` frame into an `input` of `W × H` pixels for `layout`:
    /// YOLOX resizes by `r = min(H/h, W/w)` to `⌊w·r⌋ × ⌊h·r⌋` at the top-left; YOLOv8 to
    /// `round(w·r) × round(h·r)`, centred (Ultralytics' `LetterBox`, which puts the odd
    /// pixel of padding at the bottom and right). Every size is at least 1.
    pub fn new(layout: Layout, w: usize, h: usize, input: InputSize) -> Letterbox {
        let (iw, ih) = (input.width, input.height);
        let scale = (ih as f32 / h.max(1) as f32).min(iw as f32 / w.max(1) as f32);
        let fit = |n: usize, round: bool, most: usize| {
            let v = n as f32 * scale;
            let v = if round { v.round() } else { v.floor() };
            (v as usize).clamp(1, most)
        };
        match layout {
            Layout::Yolox => Letterbox {
                scale,
                pad_x: 0,
                pad_y: 0,
                width: fit(w, false, iw),
                height: fit(h, false, ih),
            },
            Layout::Yolov8 => {
                let (nw, nh) = (fit(w, true, iw), fit(h, true, ih));
                let half = |free: usize| ((free as f32 / 2.0) - 0.1).round().max(0.0) as usize;
                Letterbox {
                    scale,
                    pad_x: half(iw - nw),
                    pad_y: half(ih - nh),
                    width: nw,
                    height: nh,
                }
            }
        }
    }

    /// A box in input pixels mapped back to the frame's pixels.
    pub fn to_frame(&self, b: BBox) -> BBox {
        let (px, py, s) = (self.pad_x as f32, self.pad_y as f32, self.scale);
        BBox::new(
            (b.x0 - px) / s,
            (b.y0 - py) / s,
            (b.x1 - px) / s,
            (b.y1 - py) / s,
        )
    }
}

/// The network's input for an RGB frame (`rgb`: `w × h` interleaved R, G, B, 0–255): a
/// `3 × H × W` planar tensor (`input` is `W × H`) in `layout`'s channel order and range, the
/// frame resized bilinearly (pixel centres aligned, as OpenCV's `INTER_LINEAR`) into its
/// [`Letterbox`], the rest [`PAD_VALUE`].
///
/// # Panics
/// If `rgb.len() != 3 · w · h` or the frame is empty (the caller checks sizes).
pub fn letterbox(
    layout: Layout,
    rgb: &[u8],
    w: usize,
    h: usize,
    input: InputSize,
) -> (Vec<f32>, Letterbox) {
    assert!(
        w > 0 && h > 0 && rgb.len() == 3 * w * h,
        "rgb is not {w}x{h}x3"
    );
    let lb = Letterbox::new(layout, w, h, input);
    let (order, unit) = match layout {
        Layout::Yolox => ([2usize, 1, 0], 1.0f32),
        Layout::Yolov8 => ([0usize, 1, 2], 1.0 / 255.0),
    };
    let iw = input.width;
    let plane = input.area();
    let mut out = vec![PAD_VALUE * unit; 3 * plane];
    // Source coordinates per output column / row: (index, index + 1, weight of the second).
    let taps = |n_out: usize, n_in: usize| -> Vec<(usize, usize, f32)> {
        let ratio = n_in as f32 / n_out as f32;
        (0..n_out)
            .map(|o| {
                let s = ((o as f32 + 0.5) * ratio - 0.5).max(0.0);
                let i0 = (s.floor() as usize).min(n_in - 1);
                let i1 = (i0 + 1).min(n_in - 1);
                (i0, i1, s - i0 as f32)
            })
            .collect()
    };
    let xs = taps(lb.width, w);
    let ys = taps(lb.height, h);
    // On the path of every frame of an image model, so written by hand: rows as slices and
    // one output row per channel, so that the inner loop indexes short slices. Not timed on
    // its own; in a perf profile of `bench` it is 2.6 % of the samples (3.1 % before, at
    // the larger square input).
    let stride = 3 * w;
    let mut top = vec![0.0f32; 3 * lb.width];
    for (oy, &(y0, y1, fy)) in ys.iter().enumerate() {
        let (r0, r1) = (
            &rgb[y0 * stride..(y0 + 1) * stride],
            &rgb[y1 * stride..(y1 + 1) * stride],
        );
        for (ox, &(x0, x1, fx)) in xs.iter().enumerate() {
            let (a0, a1) = (&r0[3 * x0..3 * x0 + 3], &r0[3 * x1..3 * x1 + 3]);
            let (b0, b1) = (&r1[3 * x0..3 * x0 + 3], &r1[3 * x1..3 * x1 + 3]);
            for c in 0..3 {
                let t = f32::from(a0[c]) * (1.0 - fx) + f32::from(a1[c]) * fx;
                let b = f32::from(b0[c]) * (1.0 - fx) + f32::from(b1[c]) * fx;
                top[3 * ox + c] = (t * (1.0 - fy) + b * fy) * unit;
            }
        }
        let row = (oy + lb.pad_y) * iw + lb.pad_x;
        for (c, &src) in order.iter().enumerate() {
            let dst = &mut out[c * plane + row..c * plane + row + lb.width];
            for (d, v) in dst.iter_mut().zip(top.chunks_exact(3)) {
                *d = v[src];
            }
        }
    }
    (out, lb)
}

/// One decoded box: its image class, its box in input pixels and its score.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RawBox {
    /// Image class index, 0-based in the model's order.
    pub class: usize,
    /// Box, input pixels.
    pub bbox: BBox,
    /// Class score (YOLOX: objectness × class), in `[0, 1]`.
    pub score: f32,
}

/// The boxes of a YOLOX raw head (`out`: `anchors × (5 + classes)`, row-major, anchors in
/// the order of [`STRIDES`] at an `input`-pixel input, each grid row by row) whose score for one of
/// `wanted` classes reaches `min_score`, in anchor order then `wanted` order.
///
/// # Panics
/// If `out.len()` is not `anchor_count(input) · (5 + classes)`.
pub fn decode_yolox(
    out: &[f32],
    input: InputSize,
    classes: usize,
    wanted: &[usize],
    min_score: f32,
) -> Vec<RawBox> {
    let k = 5 + classes;
    assert_eq!(out.len(), anchor_count(input) * k, "yolox output size");
    let mut boxes = Vec::new();
    let mut a = 0;
    for s in STRIDES {
        let (gw, gh) = (input.width / s, input.height / s);
        let sf = s as f32;
        for gy in 0..gh {
            for gx in 0..gw {
                let r = &out[a * k..(a + 1) * k];
                a += 1;
                let obj = r[4];
                if obj.is_nan() || obj < min_score {
                    continue;
                }
                let cx = (r[0] + gx as f32) * sf;
                let cy = (r[1] + gy as f32) * sf;
                let bw = r[2].min(20.0).exp() * sf;
                let bh = r[3].min(20.0).exp() * sf;
                let bbox = BBox::new(cx - bw / 2.0, cy - bh / 2.0, cx + bw / 2.0, cy + bh / 2.0);
                for &c in wanted {
                    let score = obj * r[5 + c];
                    if score >= min_score && score.is_finite() {
                        boxes.push(RawBox {
                            class: c,
                            bbox,
                            score,
                        });
                    }
                }
            }
        }
    }
    boxes
}

/// The boxes of a YOLOv8/11 output (`out`: `(4 + classes) × anchors`, row-major: one row per
/// channel) whose score for one of `wanted` classes reaches `min_score`, in anchor order then
/// `wanted` order.
///
/// # Panics
/// If `out.len()` is not a multiple of `4 + classes`.
pub fn decode_yolov8(out: &[f32], classes: usize, wanted: &[usize], min_score: f32) -> Vec<RawBox> {
    let k = 4 + classes;
    assert_eq!(out.len() % k, 0, "yolov8 output size");
    let n = out.len() / k;
    let ch = |c: usize, j: usize| out[c * n + j];
    let mut boxes = Vec::new();
    for j in 0..n {
        let (cx, cy, bw, bh) = (ch(0, j), ch(1, j), ch(2, j), ch(3, j));
        let mut bbox = None;
        for &c in wanted {
            let score = ch(4 + c, j);
            if score >= min_score && score.is_finite() {
                let b = *bbox.get_or_insert_with(|| {
                    BBox::new(cx - bw / 2.0, cy - bh / 2.0, cx + bw / 2.0, cy + bh / 2.0)
                });
                boxes.push(RawBox {
                    class: c,
                    bbox: b,
                    score,
                });
            }
        }
    }
    boxes
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Slow, obvious YOLOX decode: every (anchor, class) pair, the grid recomputed from the
    /// anchor index alone.
    fn yolox_reference(
        out: &[f32],
        input: InputSize,
        classes: usize,
        wanted: &[usize],
        t: f32,
    ) -> Vec<RawBox> {
        let mut cells = Vec::new();
        for s in STRIDES {
            let (gw, gh) = (input.width / s, input.height / s);
            for i in 0..gw * gh {
                cells.push((i % gw, i / gw, s));
            }
        }
        let mut v = Vec::new();
        for (a, &(gx, gy, s)) in cells.iter().enumerate() {
            let row: Vec<f32> = (0..5 + classes)
                .map(|j| out[a * (5 + classes) + j])
                .collect();
            for &c in wanted {
                let score = row[4] * row[5 + c];
                if row[4] >= t && score >= t {
                    let cx = (row[0] + gx as f32) * s as f32;
                    let cy = (row[1] + gy as f32) * s as f32;
                    let w = row[2].exp() * s as f32;
                    let h = row[3].exp() * s as f32;
                    v.push(RawBox {
                        class: c,
                        bbox: BBox::new(cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0),
                        score,
                    });
                }
            }
        }
        v
    }

    /// Slow, obvious YOLOv8 decode: transpose first, then read rows.
    fn yolov8_reference(out: &[f32], classes: usize, wanted: &[usize], t: f32) -> Vec<RawBox> {
        let k = 4 + classes;
        let n = out.len() / k;
        let mut v = Vec::new();
        for j in 0..n {
            let col: Vec<f32> = (0..k).map(|c| out[c * n + j]).collect();
            for &c in wanted {
                if col[4 + c] >= t {
                    v.push(RawBox {
                        class: c,
                        bbox: BBox::new(
                            col[0] - col[2] / 2.0,
                            col[1] - col[3] / 2.0,
                            col[0] + col[2] / 2.0,
                            col[1] + col[3] / 2.0,
                        ),
                        score: col[4 + c],
                    });
                }
            }
        }
        v
    }

    fn close(a: &[RawBox], b: &[RawBox]) -> bool {
        a.len() == b.len()
            && a.iter().zip(b).all(|(x, y)| {
                x.class == y.class
                    && (x.score - y.score).abs() < 1e-5
                    && [
                        (x.bbox.x0, y.bbox.x0),
                        (x.bbox.y0, y.bbox.y0),
                        (x.bbox.x1, y.bbox.x1),
                        (x.bbox.y1, y.bbox.y1),
                    ]
                    .iter()
                    .all(|(p, q)| (p - q).abs() <= 1e-3 * (1.0 + p.abs()))
            })
    }

    #[test]
    fn a_hand_made_yolox_row_decodes_to_its_box() {
        // Input 64: 8×8 + 4×4 + 2×2 anchors. Put one object in the stride-16 grid at (2, 1).
        let (input, classes) = (InputSize::square(64), 3);
        let k = 5 + classes;
        let mut out = vec![0.0f32; anchor_count(input) * k];
        let a = 64 + 4 + 2; // after the 8×8 grid: row 1, column 2 of the 4×4 grid
        out[a * k..(a + 1) * k].copy_from_slice(&[
            0.5,
            0.25,
            1.0f32.ln(),
            2.0f32.ln(),
            0.8,
            0.1,
            0.9,
            0.5,
        ]);
        let got = decode_yolox(&out, input, classes, &[1, 2], 0.3);
        // centre ((0.5 + 2)·16, (0.25 + 1)·16) = (40, 20); size 16 × 32.
        assert_eq!(
            got,
            vec![
                RawBox {
                    class: 1,
                    bbox: BBox::new(32.0, 4.0, 48.0, 36.0),
                    score: 0.8 * 0.9
                },
                RawBox {
                    class: 2,
                    bbox: BBox::new(32.0, 4.0, 48.0, 36.0),
                    score: 0.8 * 0.5
                },
            ]
        );
    }

    #[test]
    fn a_hand_made_yolov8_column_decodes_to_its_box() {
        let (classes, n) = (2, 5);
        let mut out = vec![0.0f32; (4 + classes) * n];
        for (c, v) in [30.0, 40.0, 10.0, 20.0, 0.2, 0.7].into_iter().enumerate() {
            out[c * n + 3] = v;
        }
        let got = decode_yolov8(&out, classes, &[0, 1], 0.25);
        assert_eq!(
            got,
            vec![RawBox {
                class: 1,
                bbox: BBox::new(25.0, 30.0, 35.0, 50.0),
                score: 0.7
            }]
        );
    }

    proptest! {
        #[test]
        fn yolox_decode_matches_the_reference(
            seed in any::<u64>(), classes in 1usize..4, t in 0.05f32..0.9,
            w in 1usize..4, h in 1usize..4,
        ) {
            let input = InputSize { width: 32 * w, height: 32 * h };
            let n = anchor_count(input) * (5 + classes);
            let mut s = seed | 1;
            let out: Vec<f32> = (0..n).map(|_| {
                s ^= s << 13; s ^= s >> 7; s ^= s << 17;
                (s % 1000) as f32 / 1000.0
            }).collect();
            let wanted: Vec<usize> = (0..classes).rev().collect();
            let got = decode_yolox(&out, input, classes, &wanted, t);
            let want = yolox_reference(&out, input, classes, &wanted, t);
            prop_assert!(close(&got, &want), "{} vs {}", got.len(), want.len());
        }

        #[test]
        fn yolov8_decode_matches_the_reference(
            seed in any::<u64>(), classes in 1usize..4, n in 1usize..50, t in 0.05f32..0.9,
        ) {
            let len = (4 + classes) * n;
            let mut s = seed | 1;
            let out: Vec<f32> = (0..len).map(|_| {
                s ^= s << 13; s ^= s >> 7; s ^= s << 17;
                (s % 1000) as f32 / 10.0
            }).map(|v| if v > 100.0 { v } else { v / 100.0 }).collect();
            let wanted: Vec<usize> = (0..classes).collect();
            let got = decode_yolov8(&out, classes, &wanted, t);
            let want = yolov8_reference(&out, classes, &wanted, t);
            prop_assert!(close(&got, &want), "{} vs {}", got.len(), want.len());
        }

        /// Oracle: each input pixel computed on its own from the definition (inside the
        /// resized frame: bilinear at the pixel centre's source point; outside: the pad).
        #[test]
        fn letterbox_matches_a_per_pixel_reference(
            w in 1usize..40, h in 1usize..40, yolox in any::<bool>(), seed in any::<u8>(),
            wide in any::<bool>(),
        ) {
            let layout = if yolox { Layout::Yolox } else { Layout::Yolov8 };
            let size = if wide { InputSize { width: 32, height: 24 } } else { InputSize::square(32) };
            let (iw, ih) = (size.width, size.height);
            let rgb: Vec<u8> = (0..3 * w * h).map(|i| (i * 37 + seed as usize) as u8).collect();
            let (t, lb) = letterbox(layout, &rgb, w, h, size);
            prop_assert_eq!(t.len(), 3 * iw * ih);
            prop_assert!(lb.pad_x + lb.width <= iw && lb.pad_y + lb.height <= ih);
            prop_assert!(lb.width + 1 >= iw || lb.height + 1 >= ih, "one side fills the input, up to rounding");
            let unit = if yolox { 1.0 } else { 1.0 / 255.0 };
            for c in 0..3 {
                let src_c = if yolox { 2 - c } else { c };
                for y in 0..ih {
                    for x in 0..iw {
                        let inside = x >= lb.pad_x && x < lb.pad_x + lb.width
                            && y >= lb.pad_y && y < lb.pad_y + lb.height;
                        let want = if !inside {
                            PAD_VALUE
                        } else {
                            let sx = (((x - lb.pad_x) as f32 + 0.5) * w as f32 / lb.width as f32 - 0.5).max(0.0);
                            let sy = (((y - lb.pad_y) as f32 + 0.5) * h as f32 / lb.height as f32 - 0.5).max(0.0);
                            let px = |xx: f32, yy: f32| {
                                let xi = (xx as usize).min(w - 1);
                                let yi = (yy as usize).min(h - 1);
                                rgb[(yi * w + xi) * 3 + src_c] as f32
                            };
                            let (fx, fy) = (sx - sx.floor(), sy - sy.floor());
                            let (x0, y0) = (sx.floor(), sy.floor());
                            let fx = if x0 as usize >= w - 1 { 0.0 } else { fx };
                            let fy = if y0 as usize >= h - 1 { 0.0 } else { fy };
                            (px(x0, y0) * (1.0 - fx) + px(x0 + 1.0, y0) * fx) * (1.0 - fy)
                                + (px(x0, y0 + 1.0) * (1.0 - fx) + px(x0 + 1.0, y0 + 1.0) * fx) * fy
                        };
                        let got = t[c * iw * ih + y * iw + x] / unit;
                        prop_assert!((got - want).abs() < 1e-2, "c{} ({},{}) {} vs {}", c, x, y, got, want);
                    }
                }
            }
        }

        /// A box mapped into the input and back is the same box.
        #[test]
        fn letterbox_maps_boxes_back(w in 1usize..2000, h in 1usize..2000, yolox in any::<bool>(), wide in any::<bool>()) {
            let layout = if yolox { Layout::Yolox } else { Layout::Yolov8 };
            let size = if wide { InputSize { width: 416, height: 320 } } else { InputSize::square(416) };
            let lb = Letterbox::new(layout, w, h, size);
            let b = BBox::new(0.1 * w as f32, 0.2 * h as f32, 0.5 * w as f32, 0.9 * h as f32);
            let s = lb.scale;
            let inb = BBox::new(
                b.x0 * s + lb.pad_x as f32, b.y0 * s + lb.pad_y as f32,
                b.x1 * s + lb.pad_x as f32, b.y1 * s + lb.pad_y as f32,
            );
            let back = lb.to_frame(inb);
            prop_assert!((back.x0 - b.x0).abs() < 1e-2 * w as f32 && (back.y1 - b.y1).abs() < 1e-2 * h as f32);
        }
    }

    #[test]
    fn output_shapes_are_checked_per_layout() {
        let sq = InputSize::square;
        assert_eq!(anchor_count(sq(416)), 3549);
        assert_eq!(anchor_count(sq(640)), 8400);
        // 52 × 40 + 26 × 20 + 13 × 10
        let rect = InputSize {
            width: 416,
            height: 320,
        };
        assert_eq!(anchor_count(rect), 2730);
        assert_eq!(
            Layout::Yolox.classes_of_shape(&[1, 3549, 85], sq(416)),
            Ok(80)
        );
        assert_eq!(Layout::Yolox.classes_of_shape(&[1, 2730, 85], rect), Ok(80));
        assert_eq!(
            Layout::Yolov8.classes_of_shape(&[1, 84, 8400], sq(640)),
            Ok(80)
        );
        assert!(Layout::Yolov8
            .classes_of_shape(&[1, 3549, 85], sq(416))
            .is_err());
        assert!(Layout::Yolox
            .classes_of_shape(&[1, 84, 8400], sq(640))
            .is_err());
        assert!(Layout::Yolox.classes_of_shape(&[1, 1000], sq(416)).is_err());
        assert!(Layout::Yolox
            .classes_of_shape(&[1, 3549, 85], rect)
            .is_err());
        let e = Layout::Yolox
            .classes_of_shape(&[1, 10, 85], sq(416))
            .unwrap_err();
        assert!(e.contains("3549") && e.contains("[1, 10, 85]"), "{e}");
        let e = Layout::Yolox
            .classes_of_shape(&[1, 10, 85], rect)
            .unwrap_err();
        assert!(e.contains("2730") && e.contains("416x320"), "{e}");
    }

    #[test]
    fn input_sizes_parse_as_a_side_or_width_by_height() {
        assert_eq!(InputSize::parse("416"), Ok(InputSize::square(416)));
        assert_eq!(
            InputSize::parse("416x320"),
            Ok(InputSize {
                width: 416,
                height: 320
            })
        );
        assert_eq!(InputSize::parse("416x320").unwrap().to_string(), "416x320");
        assert_eq!(InputSize::square(640).to_string(), "640");
        for bad in ["0", "415", "416x", "x320", "-32", "abc", "4096", "416x300"] {
            let e = InputSize::parse(bad).unwrap_err();
            assert!(!e.is_empty(), "{bad}");
        }
        assert!(InputSize::parse("415")
            .unwrap_err()
            .contains("multiple of 32"));
    }
}
