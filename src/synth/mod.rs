//! Deterministic synthetic RGB-D table-top scenes with boxes, masks and scale distractors.
//!
//! Pure: [`generate_frame`] returns images in memory; `depthprior synth` writes them through
//! [`crate::dataset::DatasetWriter`]. The same `(config, index)` always gives the same frame.
//!
//! # Scene model
//! - Camera: pinhole, fx = fy = 525, cx = 319.5, cy = 239.5 at 640×480.
//! - Background: a back wall at 2.8–4 m above a random horizon row and a table plane below it
//!   coming to 2.0–2.4 m at the bottom row, covered in clutter (rectangles, lines, gradients,
//!   noise) with some deliberately textureless regions.
//! - Objects (1–4 per frame), fronto-parallel at 0.6–2.0 m, pixel size = f · real / z with an
//!   independent ±10 % real-size variation per dimension:
//!   `mug` (id 4) 0.10 m high × 0.12 m wide including a handle on a random side,
//!   `box` (id 1) 0.20 × 0.14 m with printed faces, `tin` (id 6) 0.08 × 0.20 m with rounded
//!   corners. Objects may occlude each other, but every object keeps at least half its
//!   silhouette visible in one piece.
//! - Depth is stereo-like: object pixels at the object's depth (cylinders curve back by at
//!   most a quarter of their radius), Gaussian noise σ = 0.0025 · z² m, random holes and
//!   dropouts, and no depth where the local 5×5 intensity variance is below
//!   [`TEXTURELESS_VAR`].
//! - Distractors ("posters"): in some frames, object silhouettes printed flat on the background
//!   at the wrong size for their depth (2–3× or 0.35–0.45× the real size). They are not
//!   objects: they are not annotated and not in the mask; only a depth prior can reject them.

pub mod tabletop;

use image::{GrayImage, RgbImage};

use crate::geometry::{BBox, Camera};
use crate::raster::Depth;

/// The shared taxonomy `(category id, name)` used by every dataset of the project.
pub const CATEGORIES: [(u32, &str); 11] = [
    (1, "box"),
    (2, "book"),
    (3, "bowl"),
    (4, "mug"),
    (5, "can"),
    (6, "tin"),
    (7, "pot"),
    (8, "tube"),
    (9, "bottle"),
    (10, "cap"),
    (11, "other"),
];

/// Depth noise: σ = `DEPTH_NOISE_K` · z², metres (z in metres).
pub const DEPTH_NOISE_K: f32 = 0.0025;
/// Pixels whose 5×5 grey variance (intensity², 0–255 scale) is below this get no depth.
pub const TEXTURELESS_VAR: f32 = 4.0;
/// Metres per unit of the written 16-bit depth PNGs.
pub const DEPTH_SCALE: f32 = 0.001;

/// The object classes the generator draws.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum SynthClass {
    /// A mug with a handle.
    Mug,
    /// A printed carton.
    Box,
    /// A flat round cookie tin seen from the side.
    Tin,
    /// An open bowl (table-top dense scenes only).
    Bowl,
    /// A closed drink or food can (table-top dense scenes only).
    Can,
    /// An open cooking pot (table-top dense scenes only).
    Pot,
    /// A long thin tube (table-top dense scenes only).
    Tube,
}

impl SynthClass {
    /// The classes the flat generator ([`generate_frame`]) and the sparse table-top layouts
    /// draw.
    pub const ALL: [SynthClass; 3] = [SynthClass::Mug, SynthClass::Box, SynthClass::Tin];

    /// Every shipped class: what the dense table-top layout draws.
    pub const SHIPPED: [SynthClass; 7] = [
        SynthClass::Box,
        SynthClass::Bowl,
        SynthClass::Can,
        SynthClass::Mug,
        SynthClass::Pot,
        SynthClass::Tin,
        SynthClass::Tube,
    ];

    /// Class name in the shared taxonomy.
    pub fn name(self) -> &'static str {
        match self {
            SynthClass::Mug => "mug",
            SynthClass::Box => "box",
            SynthClass::Tin => "tin",
            SynthClass::Bowl => "bowl",
            SynthClass::Can => "can",
            SynthClass::Pot => "pot",
            SynthClass::Tube => "tube",
        }
    }

    /// Category id in the shared taxonomy ([`CATEGORIES`]).
    pub fn category_id(self) -> u32 {
        match self {
            SynthClass::Mug => 4,
            SynthClass::Box => 1,
            SynthClass::Tin => 6,
            SynthClass::Bowl => 3,
            SynthClass::Can => 5,
            SynthClass::Pot => 7,
            SynthClass::Tube => 8,
        }
    }

    /// Nominal real `(height, width)` in metres.
    pub fn real_size_m(self) -> (f32, f32) {
        match self {
            SynthClass::Mug => (0.10, 0.12),
            SynthClass::Box => (0.20, 0.14),
            SynthClass::Tin => (0.08, 0.20),
            SynthClass::Bowl => (0.07, 0.18),
            SynthClass::Can => (0.13, 0.075),
            SynthClass::Pot => (0.15, 0.22),
            SynthClass::Tube => (0.20, 0.04),
        }
    }
}

/// Generator parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthConfig {
    /// Image columns, pixels.
    pub width: u32,
    /// Image rows, pixels.
    pub height: u32,
    /// Master seed; frame `i` uses a seed derived from `(seed, i)`.
    pub seed: u64,
    /// Probability that a frame carries scale distractors, in `[0, 1]`.
    pub distractor_rate: f32,
    /// Intrinsics, pixels.
    pub camera: Camera,
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            width: 640,
            height: 480,
            seed: 0,
            distractor_rate: 0.4,
            camera: Camera {
                fx: 525.0,
                fy: 525.0,
                cx: 319.5,
                cy: 239.5,
            },
        }
    }
}

/// One annotated object of a synthetic frame.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthObject {
    /// Its class.
    pub class: SynthClass,
    /// Tight box of its visible mask pixels.
    pub bbox: BBox,
    /// Depth of its front surface at its centre line, metres.
    pub depth_m: f32,
    /// Real `(height, width)` of this instance, metres.
    pub real_size_m: (f32, f32),
    /// Its pixels' value in [`SynthFrame::mask`] (≥ 2).
    pub mask_value: u8,
    /// Visible pieces (always 1: layouts that split an object are re-drawn).
    pub n_parts: u32,
    /// Visible pixels.
    pub area: u32,
    /// For mugs: the handle is on the left.
    pub handle_left: bool,
}

/// A poster: an object silhouette printed flat on the background at the wrong scale.
#[derive(Clone, Debug, PartialEq)]
pub struct Distractor {
    /// The class whose silhouette is printed.
    pub class: SynthClass,
    /// Its box, pixels.
    pub bbox: BBox,
    /// The real size it implies at the background's depth, as a multiple of the class size.
    pub implied_scale: f32,
    /// Background depth at its centre, metres.
    pub depth_m: f32,
}

/// One generated frame.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthFrame {
    /// Frame index.
    pub index: usize,
    /// File stem (`synth00042`).
    pub name: String,
    /// Colour image.
    pub rgb: RgbImage,
    /// Depth in metres, 0 = missing.
    pub depth: Depth,
    /// Instance map: 0 background (posters included), `k ≥ 2` object with `mask_value` k.
    pub mask: GrayImage,
    /// Annotated objects, in mask-value order.
    pub objects: Vec<SynthObject>,
    /// Unannotated posters.
    pub distractors: Vec<Distractor>,
}

/// A tiny deterministic PRNG (SplitMix64). Hand-written so that the generated dataset can never
/// change with a dependency's version; the byte-identical-output promise depends on it.
#[derive(Clone, Debug)]
struct Rng(u64);

impl Rng {
    fn new(seed: u64) -> Rng {
        Rng(seed)
    }
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `[0, 1)`.
    fn unit(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit()
    }
    /// Uniform integer in `[lo, hi]`.
    fn int(&mut self, lo: i32, hi: i32) -> i32 {
        lo + (self.next_u64() % (hi - lo + 1) as u64) as i32
    }
    fn chance(&mut self, p: f32) -> bool {
        self.unit() < p
    }
    /// Standard normal (Box–Muller).
    fn gauss(&mut self) -> f32 {
        let u1 = self.unit().max(1e-7);
        let u2 = self.unit();
        (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
    }
    fn color(&mut self, lo: f32, hi: f32) -> [f32; 3] {
        [self.range(lo, hi), self.range(lo, hi), self.range(lo, hi)]
    }
}

fn luma(c: [f32; 3]) -> f32 {
    0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2]
}

/// Working canvas: float colour, per-pixel noise amplitude, background depth.
struct Canvas {
    w: i32,
    h: i32,
    rgb: Vec<[f32; 3]>,
    amp: Vec<f32>,
}

impl Canvas {
    fn idx(&self, x: i32, y: i32) -> Option<usize> {
        (x >= 0 && y >= 0 && x < self.w && y < self.h).then(|| (y * self.w + x) as usize)
    }
    fn rect(&mut self, x0: i32, y0: i32, x1: i32, y1: i32, c: [f32; 3], amp: f32) {
        for y in y0.max(0)..y1.min(self.h) {
            for x in x0.max(0)..x1.min(self.w) {
                let i = (y * self.w + x) as usize;
                self.rgb[i] = c;
                self.amp[i] = amp;
            }
        }
    }
    fn line(&mut self, a: (f32, f32), b: (f32, f32), thick: i32, c: [f32; 3]) {
        let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as i32).max(1);
        for s in 0..=n {
            let t = s as f32 / n as f32;
            let x = (a.0 + t * (b.0 - a.0)) as i32;
            let y = (a.1 + t * (b.1 - a.1)) as i32;
            for dy in 0..thick {
                for dx in 0..thick {
                    if let Some(i) = self.idx(x + dx, y + dy) {
                        self.rgb[i] = c;
                    }
                }
            }
        }
    }
    fn mean_luma(&self, x0: i32, y0: i32, x1: i32, y1: i32) -> f32 {
        let (mut s, mut n) = (0.0f64, 0u32);
        for y in y0.max(0)..y1.min(self.h) {
            for x in x0.max(0)..x1.min(self.w) {
                s += luma(self.rgb[(y * self.w + x) as usize]) as f64;
                n += 1;
            }
        }
        if n == 0 {
            128.0
        } else {
            (s / n as f64) as f32
        }
    }
}

/// A rendered object or poster: silhouette and colour in a local `w × h` patch.
struct Patch {
    class: SynthClass,
    x: i32,
    y: i32,
    w: i32,
    h: i32,
    inside: Vec<bool>,
    rgb: Vec<[f32; 3]>,
    amp: f32,
    handle_left: bool,
}

impl Patch {
    fn at(&self, u: i32, v: i32) -> bool {
        self.inside[(v * self.w + u) as usize]
    }
    fn area(&self) -> usize {
        self.inside.iter().filter(|b| **b).count()
    }
    /// Normalised horizontal offset from the body's centre line, in `[-1, 1]`.
    fn body_offset(&self, u: i32) -> f32 {
        let (b0, b1) = self.body_span();
        let c = 0.5 * (b0 + b1);
        (((u as f32 + 0.5) - c) / (0.5 * (b1 - b0))).clamp(-1.0, 1.0)
    }
    /// The body's column span in local pixels (the mug body excludes its handle).
    fn body_span(&self) -> (f32, f32) {
        let w = self.w as f32;
        match self.class {
            SynthClass::Mug => {
                let bw = w * MUG_BODY_FRACTION;
                if self.handle_left {
                    (w - bw, w)
                } else {
                    (0.0, bw)
                }
            }
            _ => (0.0, w),
        }
    }
}

/// Mug body width as a fraction of the full mug width (0.085 m of 0.12 m).
const MUG_BODY_FRACTION: f32 = 0.085 / 0.12;

fn silhouette(class: SynthClass, w: i32, h: i32, handle_left: bool) -> Vec<bool> {
    let (wf, hf) = (w as f32, h as f32);
    let mut m = vec![false; (w * h) as usize];
    for v in 0..h {
        for u in 0..w {
            let (px, py) = (u as f32 + 0.5, v as f32 + 0.5);
            let inside = match class {
                SynthClass::Box => true,
                // The flat generator draws only `SynthClass::ALL`; the others look like tins.
                SynthClass::Tin
                | SynthClass::Bowl
                | SynthClass::Can
                | SynthClass::Pot
                | SynthClass::Tube => rounded_rect(px, py, wf, hf, 0.3 * hf),
                SynthClass::Mug => {
                    let bw = wf * MUG_BODY_FRACTION;
                    let (b0, b1) = if handle_left {
                        (wf - bw, wf)
                    } else {
                        (0.0, bw)
                    };
                    let r = 0.12 * bw;
                    let body =
                        px >= b0 && px < b1 && rounded_rect(px - b0, py, bw, hf, r) && py >= 0.0;
                    // Handle: half an annulus outside the body edge, centred at 45 % height.
                    let (ex, outside) = if handle_left {
                        (b0, px < b0)
                    } else {
                        (b1, px >= b1)
                    };
                    let ro = (wf - bw).min(0.38 * hf);
                    let ri = 0.55 * ro;
                    let d = ((px - ex).powi(2) + (py - 0.45 * hf).powi(2)).sqrt();
                    body || (outside && d <= ro && d >= ri)
                }
            };
            m[(v * w + u) as usize] = inside;
        }
    }
    m
}

/// Inside a `w × h` rectangle at the origin with corners rounded by `r`.
fn rounded_rect(px: f32, py: f32, w: f32, h: f32, r: f32) -> bool {
    if px < 0.0 || py < 0.0 || px >= w || py >= h {
        return false;
    }
    let cx = px.clamp(r, w - r);
    let cy = py.clamp(r, h - r);
    (px - cx).powi(2) + (py - cy).powi(2) <= r * r
}

/// Paint a patch's appearance: a colour contrasting with `bg_luma` by 45–90 grey levels,
/// cylinder shading for mugs and tins, and class-specific print.
fn make_patch(
    rng: &mut Rng,
    class: SynthClass,
    x: i32,
    y: i32,
    w: i32,
    h: i32,
    bg_luma: f32,
) -> Patch {
    let handle_left = class == SynthClass::Mug && rng.chance(0.5);
    let inside = silhouette(class, w, h, handle_left);
    let delta = rng.range(45.0, 90.0);
    let up = if bg_luma + delta > 220.0 {
        false
    } else if bg_luma - delta < 35.0 {
        true
    } else {
        rng.chance(0.5)
    };
    let target = (if up { bg_luma + delta } else { bg_luma - delta }).clamp(30.0, 225.0);
    let tint = [
        rng.range(-25.0, 25.0),
        rng.range(-25.0, 25.0),
        rng.range(-25.0, 25.0),
    ];
    let tl = luma(tint);
    let base = [0, 1, 2].map(|c| (target + tint[c] - tl).clamp(10.0, 245.0));
    let mut p = Patch {
        class,
        x,
        y,
        w,
        h,
        inside,
        rgb: vec![base; (w * h) as usize],
        amp: rng.range(4.0, 9.0),
        handle_left,
    };
    // Print features in local normalised coordinates.
    let mut feats: Vec<([f32; 4], [f32; 3])> = Vec::new();
    match class {
        SynthClass::Box => {
            for _ in 0..rng.int(2, 4) {
                let (a, b) = (rng.range(0.05, 0.7), rng.range(0.05, 0.8));
                feats.push((
                    [a, b, a + rng.range(0.1, 0.3), b + rng.range(0.05, 0.2)],
                    rng.color(20.0, 235.0),
                ));
            }
            let c = rng.color(20.0, 235.0);
            for _ in 0..rng.int(3, 8) {
                let (a, b) = (rng.range(0.1, 0.6), rng.range(0.1, 0.9));
                feats.push(([a, b, a + rng.range(0.1, 0.35), b + 0.03], c));
            }
        }
        SynthClass::Tin => {
            let c = [0, 1, 2].map(|k| base[k] * 0.7);
            feats.push(([0.0, 0.18, 1.0, 0.24], c));
            if rng.chance(0.6) {
                feats.push(([0.2, 0.45, 0.8, 0.75], rng.color(30.0, 220.0)));
            }
        }
        SynthClass::Mug => {
            if rng.chance(0.6) {
                feats.push((
                    [0.0, 0.3, 1.0, 0.3 + rng.range(0.08, 0.2)],
                    rng.color(30.0, 220.0),
                ));
            }
        }
        SynthClass::Bowl | SynthClass::Can | SynthClass::Pot | SynthClass::Tube => {}
    }
    for v in 0..h {
        for u in 0..w {
            let (fu, fv) = ((u as f32 + 0.5) / w as f32, (v as f32 + 0.5) / h as f32);
            let mut c = base;
            for (r, fc) in &feats {
                if fu >= r[0] && fu < r[2] && fv >= r[1] && fv < r[3] {
                    c = *fc;
                }
            }
            if class != SynthClass::Box {
                let s = 0.8 + 0.2 * (0.5 * std::f32::consts::PI * p.body_offset(u)).cos();
                c = c.map(|k| k * s);
            }
            p.rgb[(v * w + u) as usize] = c;
        }
    }
    p
}

fn frame_seed(seed: u64, index: usize) -> u64 {
    let mut r = Rng::new(seed ^ 0xD1B5_4A32_D192_ED03);
    let a = r.next_u64();
    let mut r = Rng::new(a ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    r.next_u64()
}

/// Generate frame `index` of the dataset described by `cfg`.
///
/// # Panics
/// If `cfg.width` or `cfg.height` is below 64 (programmer error: the scenes need room).
pub fn generate_frame(cfg: &SynthConfig, index: usize) -> SynthFrame {
    assert!(
        cfg.width >= 64 && cfg.height >= 64,
        "synth: image too small"
    );
    let mut rng = Rng::new(frame_seed(cfg.seed, index));
    let (w, h) = (cfg.width as i32, cfg.height as i32);
    let n = (w * h) as usize;
    let fx = cfg.camera.fx;
    let fy = cfg.camera.fy;

    // ---- background geometry
    let z_wall = rng.range(2.8, 4.0);
    let z_near = rng.range(2.0, 2.4);
    let horizon = rng.range(0.3, 0.6) * h as f32;
    let bg_depth = |y: i32| -> f32 {
        let yf = y as f32 + 0.5;
        if yf < horizon {
            z_wall
        } else {
            let t = (yf - horizon) / (h as f32 - horizon);
            1.0 / (1.0 / z_wall + t * (1.0 / z_near - 1.0 / z_wall))
        }
    };

    // ---- background appearance
    let mut cv = Canvas {
        w,
        h,
        rgb: vec![[0.0; 3]; n],
        amp: vec![0.0; n],
    };
    let wall = rng.color(90.0, 200.0);
    let table = rng.color(70.0, 190.0);
    let wall_amp = if rng.chance(0.5) {
        0.0
    } else {
        rng.range(2.5, 6.0)
    };
    let table_amp = rng.range(3.0, 8.0);
    let grad = rng.range(-0.25, 0.25);
    for y in 0..h {
        let (c, a) = if (y as f32 + 0.5) < horizon {
            (wall, wall_amp)
        } else {
            let s = 1.0 + grad * ((y as f32 - horizon) / (h as f32 - horizon) - 0.5);
            (table.map(|k| k * s), table_amp)
        };
        for x in 0..w {
            let i = (y * w + x) as usize;
            cv.rgb[i] = c;
            cv.amp[i] = a;
        }
    }
    for _ in 0..rng.int(6, 14) {
        let (x0, y0) = (rng.int(-40, w), rng.int(-40, h));
        let (rw, rh) = (rng.int(10, w / 3), rng.int(10, h / 3));
        let amp = if rng.chance(0.35) {
            0.0
        } else {
            rng.range(3.0, 10.0)
        };
        let c = rng.color(40.0, 220.0);
        if rng.chance(0.3) {
            // A gradient patch.
            let c2 = rng.color(40.0, 220.0);
            for y in y0.max(0)..(y0 + rh).min(h) {
                for x in x0.max(0)..(x0 + rw).min(w) {
                    let t = (x - x0) as f32 / rw as f32;
                    let i = (y * w + x) as usize;
                    cv.rgb[i] = [0, 1, 2].map(|k| c[k] * (1.0 - t) + c2[k] * t);
                    cv.amp[i] = amp;
                }
            }
        } else {
            cv.rect(x0, y0, x0 + rw, y0 + rh, c, amp);
        }
    }
    for _ in 0..rng.int(10, 30) {
        let a = (rng.range(0.0, w as f32), rng.range(0.0, h as f32));
        let b = (rng.range(0.0, w as f32), rng.range(0.0, h as f32));
        let c = rng.color(20.0, 235.0);
        cv.line(a, b, rng.int(1, 3), c);
    }

    // ---- distractors: posters at the wrong scale, flat on the background
    let mut distractors = Vec::new();
    if rng.chance(cfg.distractor_rate) {
        for _ in 0..rng.int(1, 2) {
            let class = SynthClass::ALL[rng.int(0, 2) as usize];
            let s = if rng.chance(0.5) {
                rng.range(2.0, 3.0)
            } else {
                rng.range(0.35, 0.45)
            };
            let (rh, rw) = class.real_size_m();
            for _attempt in 0..20 {
                let cy = rng.range(0.0, h as f32);
                let z = bg_depth(cy as i32);
                let ph = (fy * rh * s / z).round() as i32;
                let pw = (fx * rw * s / z).round() as i32;
                if ph < 10 || pw < 10 || ph > h - 4 || pw > w - 4 {
                    continue;
                }
                let x0 = rng.int(2, w - pw - 2);
                let y0 = ((cy as i32) - ph / 2).clamp(2, h - ph - 2);
                let bg = cv.mean_luma(x0, y0, x0 + pw, y0 + ph);
                let p = make_patch(&mut rng, class, x0, y0, pw, ph, bg);
                for v in 0..ph {
                    for u in 0..pw {
                        if p.at(u, v) {
                            let i = ((y0 + v) * w + x0 + u) as usize;
                            cv.rgb[i] = p.rgb[(v * pw + u) as usize];
                            cv.amp[i] = p.amp;
                        }
                    }
                }
                distractors.push(Distractor {
                    class,
                    bbox: BBox::new(x0 as f32, y0 as f32, (x0 + pw) as f32, (y0 + ph) as f32),
                    implied_scale: s,
                    depth_m: bg_depth(y0 + ph / 2),
                });
                break;
            }
        }
    }

    // ---- objects, placed one by one; a placement that hides too much of anyone is redrawn
    let mut placed: Vec<Placed> = Vec::new();
    let mut owner = vec![0u8; n];
    let want = rng.int(1, 4);
    for _ in 0..want {
        let class = SynthClass::ALL[rng.int(0, 2) as usize];
        let (rh, rw) = class.real_size_m();
        for _attempt in 0..30 {
            let z = rng.range(0.6, 2.0);
            let real = (rh * rng.range(0.9, 1.1), rw * rng.range(0.9, 1.1));
            let ph = (fy * real.0 / z).round() as i32;
            let pw = (fx * real.1 / z).round() as i32;
            if ph > h - 4 || pw > w - 4 || ph < 8 || pw < 8 {
                continue;
            }
            let x0 = rng.int(2, w - pw - 2);
            let y0 = rng.int(2, h - ph - 2);
            let bg = cv.mean_luma(x0, y0, x0 + pw, y0 + ph);
            let patch = make_patch(&mut rng, class, x0, y0, pw, ph, bg);
            placed.push(Placed { patch, z, real });
            let own = compose(&placed, w, h);
            if placed.iter().enumerate().all(|(k, p)| {
                let (vis, parts) = visible_parts(&own, w, &p.patch, (k + 2) as u8);
                parts == 1 && vis * 2 >= p.patch.area()
            }) {
                owner = own;
                break;
            }
            placed.pop();
        }
    }
    if placed.is_empty() {
        owner = compose(&placed, w, h);
    }

    // ---- composite colour, then noise
    let mut depth = vec![0.0f32; n];
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) as usize;
            depth[i] = bg_depth(y);
            let k = owner[i];
            if k >= 2 {
                let p = &placed[(k - 2) as usize];
                let (u, v) = (x - p.patch.x, y - p.patch.y);
                cv.rgb[i] = p.patch.rgb[(v * p.patch.w + u) as usize];
                cv.amp[i] = p.patch.amp;
                let bend = if p.patch.class == SynthClass::Box {
                    0.0
                } else {
                    let o = p.patch.body_offset(u);
                    let radius = 0.5
                        * p.real.1
                        * if p.patch.class == SynthClass::Mug {
                            MUG_BODY_FRACTION
                        } else {
                            1.0
                        };
                    0.25 * radius * (1.0 - (1.0 - o * o).max(0.0).sqrt())
                };
                depth[i] = p.z + bend;
            }
        }
    }
    let mut rgb = RgbImage::new(cfg.width, cfg.height);
    let mut gray = vec![0.0f32; n];
    for (i, px) in rgb.pixels_mut().enumerate() {
        let g = cv.amp[i] * rng.gauss();
        let c = cv.rgb[i].map(|k| (k + g).round().clamp(0.0, 255.0) as u8);
        *px = image::Rgb(c);
        gray[i] = luma(c.map(|k| k as f32));
    }

    // ---- depth: noise, textureless gaps, holes, dropouts
    let var = local_variance(&gray, w as usize, h as usize, 2);
    for i in 0..n {
        let z = depth[i];
        depth[i] = if var[i] < TEXTURELESS_VAR {
            0.0
        } else {
            z + DEPTH_NOISE_K * z * z * rng.gauss()
        };
    }
    for _ in 0..rng.int(2, 6) {
        let (cx, cy) = (rng.range(0.0, w as f32), rng.range(0.0, h as f32));
        let (ax, ay) = (rng.range(4.0, 25.0), rng.range(4.0, 25.0));
        for y in ((cy - ay) as i32).max(0)..((cy + ay) as i32 + 1).min(h) {
            for x in ((cx - ax) as i32).max(0)..((cx + ax) as i32 + 1).min(w) {
                let (dx, dy) = ((x as f32 - cx) / ax, (y as f32 - cy) / ay);
                if dx * dx + dy * dy <= 1.0 {
                    depth[(y * w + x) as usize] = 0.0;
                }
            }
        }
    }
    for z in depth.iter_mut() {
        if rng.chance(0.005) {
            *z = 0.0;
        }
    }

    // ---- annotations from the final mask
    let objects = placed
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let v = (k + 2) as u8;
            let (area, parts) = visible_parts(&owner, w, &p.patch, v);
            let (mut x0, mut y0, mut x1, mut y1) = (i32::MAX, i32::MAX, i32::MIN, i32::MIN);
            for yy in p.patch.y..p.patch.y + p.patch.h {
                for xx in p.patch.x..p.patch.x + p.patch.w {
                    if owner[(yy * w + xx) as usize] == v {
                        x0 = x0.min(xx);
                        y0 = y0.min(yy);
                        x1 = x1.max(xx + 1);
                        y1 = y1.max(yy + 1);
                    }
                }
            }
            SynthObject {
                class: p.patch.class,
                bbox: BBox::new(x0 as f32, y0 as f32, x1 as f32, y1 as f32),
                depth_m: p.z,
                real_size_m: p.real,
                mask_value: v,
                n_parts: parts,
                area: area as u32,
                handle_left: p.patch.handle_left,
            }
        })
        .collect();

    SynthFrame {
        index,
        name: format!("synth{index:05}"),
        rgb,
        depth: Depth::from_metres(w as usize, h as usize, depth),
        mask: GrayImage::from_raw(cfg.width, cfg.height, owner).expect("mask size"),
        objects,
        distractors,
    }
}

/// Generate frames `0..frames`.
pub fn generate(cfg: &SynthConfig, frames: usize) -> Vec<SynthFrame> {
    (0..frames).map(|i| generate_frame(cfg, i)).collect()
}

/// An object patch with its depth and real size.
struct Placed {
    patch: Patch,
    z: f32,
    real: (f32, f32),
}

/// The owner map (0 = background, k + 2 = object k), nearer objects winning.
fn compose(placed: &[Placed], w: i32, h: i32) -> Vec<u8> {
    let mut own = vec![0u8; (w * h) as usize];
    let mut zbuf = vec![f32::INFINITY; (w * h) as usize];
    for (k, p) in placed.iter().enumerate() {
        let q = &p.patch;
        for v in 0..q.h {
            for u in 0..q.w {
                if q.at(u, v) {
                    let i = ((q.y + v) * w + q.x + u) as usize;
                    if p.z < zbuf[i] {
                        zbuf[i] = p.z;
                        own[i] = (k + 2) as u8;
                    }
                }
            }
        }
    }
    own
}

/// Visible pixel count and 4-connected piece count of mask value `val` inside the patch box.
fn visible_parts(own: &[u8], w: i32, p: &Patch, val: u8) -> (usize, u32) {
    let (pw, ph) = (p.w, p.h);
    let mut seen = vec![false; (pw * ph) as usize];
    let is = |u: i32, v: i32| own[((p.y + v) * w + p.x + u) as usize] == val;
    let (mut count, mut parts) = (0usize, 0u32);
    let mut stack = Vec::new();
    for v0 in 0..ph {
        for u0 in 0..pw {
            if seen[(v0 * pw + u0) as usize] || !is(u0, v0) {
                continue;
            }
            parts += 1;
            seen[(v0 * pw + u0) as usize] = true;
            stack.push((u0, v0));
            while let Some((u, v)) = stack.pop() {
                count += 1;
                for (du, dv) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
                    let (nu, nv) = (u + du, v + dv);
                    if nu >= 0 && nv >= 0 && nu < pw && nv < ph {
                        let j = (nv * pw + nu) as usize;
                        if !seen[j] && is(nu, nv) {
                            seen[j] = true;
                            stack.push((nu, nv));
                        }
                    }
                }
            }
        }
    }
    (count, parts)
}

/// Variance of `g` over the `(2r + 1)²` window around each pixel (clipped at the borders),
/// by summed-area tables in f64.
fn local_variance(g: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let mut s1 = vec![0.0f64; (w + 1) * (h + 1)];
    let mut s2 = vec![0.0f64; (w + 1) * (h + 1)];
    for y in 0..h {
        let (mut a, mut b) = (0.0f64, 0.0f64);
        for x in 0..w {
            let v = g[y * w + x] as f64;
            a += v;
            b += v * v;
            s1[(y + 1) * (w + 1) + x + 1] = s1[y * (w + 1) + x + 1] + a;
            s2[(y + 1) * (w + 1) + x + 1] = s2[y * (w + 1) + x + 1] + b;
        }
    }
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
        for x in 0..w {
            let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
            let sum = |s: &[f64]| {
                s[y1 * (w + 1) + x1] - s[y0 * (w + 1) + x1] - s[y1 * (w + 1) + x0]
                    + s[y0 * (w + 1) + x0]
            };
            let n = ((x1 - x0) * (y1 - y0)) as f64;
            let m = sum(&s1) / n;
            out[y * w + x] = (sum(&s2) / n - m * m).max(0.0) as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn cfg(seed: u64) -> SynthConfig {
        SynthConfig {
            seed,
            ..Default::default()
        }
    }

    #[test]
    fn same_seed_same_frame_distinct_seeds_differ() {
        let a = generate_frame(&cfg(7), 3);
        let b = generate_frame(&cfg(7), 3);
        assert_eq!(a, b);
        let c = generate_frame(&cfg(8), 3);
        assert_ne!(a.rgb, c.rgb);
        let d = generate_frame(&cfg(7), 4);
        assert_ne!(a.rgb, d.rgb);
    }

    #[test]
    fn boxes_match_masks_and_sizes_match_depth() {
        let c = cfg(1);
        let mut n_obj = 0;
        let mut n_dist = 0;
        for f in generate(&c, 12) {
            assert!(!f.objects.is_empty() && f.objects.len() <= 4);
            let (w, h) = f.rgb.dimensions();
            for o in &f.objects {
                n_obj += 1;
                let b = o.bbox;
                assert!(b.x0 >= 0.0 && b.y0 >= 0.0 && b.x1 <= w as f32 && b.y1 <= h as f32);
                assert!(b.width() > 0.0 && b.height() > 0.0);
                // Tight box of the mask value, computed independently.
                let px: Vec<(u32, u32)> = f
                    .mask
                    .enumerate_pixels()
                    .filter(|p| p.2[0] == o.mask_value)
                    .map(|p| (p.0, p.1))
                    .collect();
                assert_eq!(px.len() as u32, o.area);
                let x0 = px.iter().map(|p| p.0).min().unwrap() as f32;
                let x1 = px.iter().map(|p| p.0).max().unwrap() as f32 + 1.0;
                let y0 = px.iter().map(|p| p.1).min().unwrap() as f32;
                let y1 = px.iter().map(|p| p.1).max().unwrap() as f32 + 1.0;
                assert_eq!(b, BBox::new(x0, y0, x1, y1));
                assert_eq!(o.n_parts, 1);
                assert!((0.6..=2.0).contains(&o.depth_m));
                let (rh, rw) = o.class.real_size_m();
                assert!((o.real_size_m.0 / rh - 1.0).abs() <= 0.1001);
                assert!((o.real_size_m.1 / rw - 1.0).abs() <= 0.1001);
                // The drawn height is f · real / z (within rounding) unless occluded.
                let ph = c.camera.fy * o.real_size_m.0 / o.depth_m;
                assert!(b.height() <= ph + 1.0, "{} > {ph}", b.height());
                let pw = c.camera.fx * o.real_size_m.1 / o.depth_m;
                assert!(b.width() <= pw + 1.0);
            }
            for d in &f.distractors {
                n_dist += 1;
                let s = d.implied_scale;
                assert!((2.0..=3.0).contains(&s) || (0.35..=0.45).contains(&s));
                let (rh, _) = d.class.real_size_m();
                let implied = d.bbox.height() * d.depth_m / c.camera.fy / rh;
                assert!((implied / s - 1.0).abs() < 0.15, "{implied} vs {s}");
            }
            // Object pixels differ from the background in mask: values are 0 or >= 2.
            assert!(f.mask.pixels().all(|p| p[0] == 0 || p[0] >= 2));
        }
        assert!(n_obj >= 12);
        assert!(n_dist >= 1, "no distractor in 12 frames");
    }

    #[test]
    fn depth_at_object_centres_is_the_declared_depth() {
        let mut checked = 0;
        let mut total = 0;
        for f in generate(&cfg(2), 10) {
            let d = &f.depth;
            for o in &f.objects {
                total += 1;
                let (cx, cy) = o.bbox.center();
                let (cx, cy) = (cx as i64, cy as i64);
                let mut zs: Vec<f32> = Vec::new();
                for y in cy - 4..=cy + 4 {
                    for x in cx - 4..=cx + 4 {
                        if x < 0 || y < 0 || x >= d.width as i64 || y >= d.height as i64 {
                            continue;
                        }
                        let (x, y) = (x as u32, y as u32);
                        let z = d.at(x as usize, y as usize);
                        if f.mask.get_pixel(x, y)[0] == o.mask_value && z > 0.0 {
                            zs.push(z);
                        }
                    }
                }
                if zs.len() < 5 {
                    continue; // a hole or an occluder at the centre
                }
                zs.sort_by(f32::total_cmp);
                let med = zs[zs.len() / 2];
                let sigma = DEPTH_NOISE_K * o.depth_m * o.depth_m;
                // Curvature within the central window is below 2 mm.
                assert!(
                    (med - o.depth_m).abs() < 3.0 * sigma + 0.002,
                    "median {med} vs declared {} (σ {sigma})",
                    o.depth_m
                );
                checked += 1;
            }
        }
        assert!(
            checked * 10 >= total * 7,
            "only {checked}/{total} centres had depth"
        );
    }

    #[test]
    fn depth_is_missing_exactly_where_expected_sometimes() {
        let f = generate_frame(&cfg(3), 0);
        let v = f.depth.valid_fraction();
        assert!(v > 0.2 && v < 0.995, "valid fraction {v}");
        let gray: Vec<f32> = crate::raster::Gray::from_rgb(&f.rgb).data;
        let var = local_variance(&gray, 640, 480, 2);
        // Textureless pixels never carry depth.
        for (i, z) in f.depth.data.iter().enumerate() {
            if var[i] < TEXTURELESS_VAR - 0.5 {
                assert_eq!(*z, 0.0, "pixel {i} var {}", var[i]);
            }
        }
    }

    fn brute_variance(g: &[f32], w: usize, h: usize, r: usize, x: usize, y: usize) -> f32 {
        let mut v = Vec::new();
        for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
            for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
                v.push(g[yy * w + xx] as f64);
            }
        }
        let m = v.iter().sum::<f64>() / v.len() as f64;
        (v.iter().map(|a| (a - m) * (a - m)).sum::<f64>() / v.len() as f64) as f32
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn local_variance_matches_brute_force(w in 1usize..9, h in 1usize..9, r in 0usize..3,
                                              seed in any::<u64>()) {
            let mut rng = super::Rng::new(seed);
            let g: Vec<f32> = (0..w * h).map(|_| rng.range(0.0, 255.0).round()).collect();
            let fast = local_variance(&g, w, h, r);
            for y in 0..h {
                for x in 0..w {
                    let b = brute_variance(&g, w, h, r, x, y);
                    prop_assert!((fast[y * w + x] - b).abs() < 1e-2 * (1.0 + b), "{} {}", fast[y*w+x], b);
                }
            }
        }
    }
}
