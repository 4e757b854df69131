//! Ray-cast, 3D-consistent table-top scenes: objects standing on a real support plane,
//! including boxes touching side by side, a box stacked on a box and a cylinder against a box.
//!
//! Pure like the rest of [`crate::synth`]: [`generate_tabletop`] returns images in memory and
//! the same `(config, index)` always gives the same frame.
//!
//! # Scene model
//! - Camera: pinhole, fx = fy = 525, cx = 319.5, cy = 239.5 at 640×480 (scaled with the image
//!   size), 0.4–0.7 m above the table, pitched down by 30–60°, no roll.
//! - Table coordinates `(a, b, h)`, metres: `a` to the right, `b` forward (horizontal), `h` up;
//!   the table top is `h = 0` and the camera centre is at `(0, 0, camera_height)`. See
//!   [`TableCoords`] for the conversion to the camera frame.
//! - Planes: the table top (a rectangle whose far edge is seen at 12–40 % of the image height
//!   and, in some frames, whose left and right edges are in view), a floor 0.6–0.8 m below it
//!   and a wall facing the camera, either just behind the table edge or 1.5–3 m behind it.
//! - Objects stand on the table or on a box: upright cuboids (`box`, random yaw, 0.06–0.25 m
//!   sides) and upright cylinders (`mug`, radius 0.035–0.045 m, height 0.08–0.11 m; `tin`,
//!   radius 0.045–0.06 m, height 0.06–0.15 m). Every pixel's ray is intersected with every
//!   solid and plane; the nearest hit wins, so masks are exact and occlusion is physical.
//! - Depth: the ray's z plus Gaussian noise σ = [`TABLETOP_DEPTH_NOISE_K`] · z² m, a few small
//!   elliptical holes and sparse dropouts (missing = 0), the default [`Sensor::Basic`]; or a
//!   Kinect-, stereo- or time-of-flight-like model ([`TabletopConfig::sensor`], the [`sensor`]
//!   module). Colour: albedo with procedural texture times Lambertian shading, plus a little
//!   pixel noise.

use image::{GrayImage, RgbImage};

pub mod dense;
pub mod sensor;

pub use dense::{Disc, Features, Part, Shape};
pub use sensor::Sensor;

use super::{frame_seed, Rng, SynthClass};
use crate::geometry::{BBox, Camera, Plane};
use crate::raster::{Depth, Frame, Gray};

/// Depth noise of table-top frames: σ = `TABLETOP_DEPTH_NOISE_K` · z², metres.
pub const TABLETOP_DEPTH_NOISE_K: f32 = 0.0015;

/// Salt that separates the table-top frame seeds from [`super::generate_frame`]'s.
const SEED_SALT: u64 = 0x7AB1_E70F_5CE7_E5A1;

/// Which object configurations a frame draws.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Layout {
    /// Frame `i` has group kind `i mod 4` (isolated, touching, stacked, cylinder against a
    /// box), plus isolated objects up to 1–5 in all.
    Mixed,
    /// 1–5 isolated objects.
    Isolated,
    /// Two boxes touching side by side, plus isolated objects.
    Touching,
    /// A box stacked on a box, plus isolated objects.
    Stacked,
    /// A cylinder touching a box, plus isolated objects.
    CylinderAgainstBox,
    /// Clutter: 10–25 objects of every shipped class ([`SynthClass::SHIPPED`]) on a table
    /// patch around the point the camera looks at, touching, stacked (a box or a small object
    /// on a box) and leaning (a box or a tube against another object, 10–30° from the
    /// vertical); camera distance, pitch and focal length drawn per frame (see
    /// [`TabletopConfig::fx_range`]). See the [`dense`] module.
    Dense,
}

impl Layout {
    /// Every layout, in the order of [`Layout::name`]'s list.
    pub const ALL: [Layout; 6] = [
        Layout::Mixed,
        Layout::Isolated,
        Layout::Touching,
        Layout::Stacked,
        Layout::CylinderAgainstBox,
        Layout::Dense,
    ];

    /// Its name on the command line: `mixed`, `isolated`, `touching`, `stacked`,
    /// `cylinder-against-box`, `dense`.
    pub fn name(self) -> &'static str {
        match self {
            Layout::Mixed => "mixed",
            Layout::Isolated => "isolated",
            Layout::Touching => "touching",
            Layout::Stacked => "stacked",
            Layout::CylinderAgainstBox => "cylinder-against-box",
            Layout::Dense => "dense",
        }
    }
}

/// Generator parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct TabletopConfig {
    /// Image columns, pixels (≥ 64).
    pub width: u32,
    /// Image rows, pixels (≥ 64).
    pub height: u32,
    /// Master seed; frame `i` uses a seed derived from `(seed, i)`.
    pub seed: u64,
    /// The object configurations drawn.
    pub layout: Layout,
    /// Add depth noise, holes and intensity noise. The geometry, masks and annotations are the
    /// same either way.
    pub noise: bool,
    /// Probability that the table's left and right edges are in view (floor at the sides).
    pub side_floor_rate: f32,
    /// Focal length range `(min, max)`, pixels at 640 px width (scaled with the image size as
    /// [`TabletopConfig::camera`] is), drawn per frame (fx = fy). `None`: the layout's
    /// default, 525 for the sparse layouts, 260–1050 for [`Layout::Dense`].
    pub fx_range: Option<(f32, f32)>,
    /// Camera distance range along the optical axis to the table, metres. The distance is
    /// drawn within the part of the range where the image is 0.45–3 m wide at that distance
    /// (the whole range if no part is). `None`: the sparse layouts draw the camera height
    /// (0.4–0.7 m) instead; [`Layout::Dense`] draws the distance from 0.4–2 m.
    pub distance_range: Option<(f32, f32)>,
    /// Camera pitch below the horizontal, degrees. `None`: 30–60°, 20–80° for
    /// [`Layout::Dense`].
    pub pitch_range: Option<(f32, f32)>,
    /// The category solids and poses [`Layout::Dense`] draws beyond session 15's (handles,
    /// feet, lids, upside down, product boxes, lying); the other layouts ignore it. Default:
    /// none, the frames of session 15.
    pub features: Features,
    /// The depth sensor model applied when [`TabletopConfig::noise`] is on. Default:
    /// [`Sensor::Basic`], the frames until session 18.
    pub sensor: Sensor,
}

/// A [`TabletopConfig`] that cannot be rendered, naming the field.
#[derive(Clone, Debug, PartialEq)]
pub enum ConfigError {
    /// A range whose minimum is above its maximum.
    Inverted {
        /// The field.
        field: &'static str,
        /// The range given.
        range: (f32, f32),
    },
    /// A range with no value the field allows (not finite, or wholly outside its bounds).
    Empty {
        /// The field.
        field: &'static str,
        /// The range given.
        range: (f32, f32),
        /// The values the field allows, exclusive.
        bounds: (f32, f32),
    },
    /// A range that reaches outside the values the field allows.
    OutOfBounds {
        /// The field.
        field: &'static str,
        /// The range given.
        range: (f32, f32),
        /// The values the field allows, exclusive.
        bounds: (f32, f32),
    },
    /// A value out of its bounds (image size, rate).
    Value {
        /// The field.
        field: &'static str,
        /// What it must be.
        need: &'static str,
    },
}

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ConfigError::Inverted { field, range } => write!(
                f,
                "{field}: inverted range {},{} (the minimum is above the maximum)",
                range.0, range.1
            ),
            ConfigError::Empty {
                field,
                range,
                bounds,
            } => write!(
                f,
                "{field}: empty range {},{} (no value within {}..{})",
                range.0, range.1, bounds.0, bounds.1
            ),
            ConfigError::OutOfBounds {
                field,
                range,
                bounds,
            } => write!(
                f,
                "{field}: range {},{} reaches outside {}..{}",
                range.0, range.1, bounds.0, bounds.1
            ),
            ConfigError::Value { field, need } => write!(f, "{field}: must be {need}"),
        }
    }
}

impl std::error::Error for ConfigError {}

/// Check a range `(min, max)` of `field` against its open bounds.
fn check_range(
    field: &'static str,
    range: Option<(f32, f32)>,
    bounds: (f32, f32),
) -> Result<(), ConfigError> {
    let Some((lo, hi)) = range else {
        return Ok(());
    };
    if !(lo.is_finite() && hi.is_finite()) || hi <= bounds.0 || lo >= bounds.1 {
        return Err(ConfigError::Empty {
            field,
            range: (lo, hi),
            bounds,
        });
    }
    if lo > hi {
        return Err(ConfigError::Inverted {
            field,
            range: (lo, hi),
        });
    }
    if lo <= bounds.0 || hi >= bounds.1 {
        return Err(ConfigError::OutOfBounds {
            field,
            range: (lo, hi),
            bounds,
        });
    }
    Ok(())
}

impl Default for TabletopConfig {
    fn default() -> Self {
        TabletopConfig {
            width: 640,
            height: 480,
            seed: 0,
            layout: Layout::Mixed,
            noise: true,
            side_floor_rate: 0.4,
            fx_range: None,
            distance_range: None,
            pitch_range: None,
            features: Features::default(),
            sensor: Sensor::Basic,
        }
    }
}

impl TabletopConfig {
    /// Check that every field can be rendered: images at least 64 × 64, `side_floor_rate`
    /// in [0, 1], and the camera ranges neither inverted nor empty nor out of bounds (focal
    /// length 1–100000 px, distance 0.05–100 m, pitch 0–90°, exclusive).
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.width < 64 {
            return Err(ConfigError::Value {
                field: "width",
                need: "at least 64 pixels",
            });
        }
        if self.height < 64 {
            return Err(ConfigError::Value {
                field: "height",
                need: "at least 64 pixels",
            });
        }
        if !(0.0..=1.0).contains(&self.side_floor_rate) {
            return Err(ConfigError::Value {
                field: "side_floor_rate",
                need: "in [0, 1]",
            });
        }
        check_range("fx_range", self.fx_range, (1.0, 1e5))?;
        check_range("distance_range", self.distance_range, (0.05, 100.0))?;
        check_range("pitch_range", self.pitch_range, (0.0, 90.0))
    }

    /// The intrinsics: 525 px focal length and centred principal point at 640×480, scaled.
    pub fn camera(&self) -> Camera {
        self.camera_with_focal(525.0)
    }

    /// The intrinsics with focal length `f` at 640×480 (centred principal point), scaled.
    pub fn camera_with_focal(&self, f: f32) -> Camera {
        let (sx, sy) = (self.width as f32 / 640.0, self.height as f32 / 480.0);
        Camera {
            fx: f * sx,
            fy: f * sy,
            cx: 320.0 * sx - 0.5,
            cy: 240.0 * sy - 0.5,
        }
    }

    /// The ranges a frame's camera is drawn from: `(fx, distance, pitch)`, `None` for what
    /// the layout leaves at its fixed default (fx 525; the camera height instead of the
    /// distance).
    #[allow(clippy::type_complexity)]
    fn camera_ranges(&self) -> (Option<(f32, f32)>, Option<(f32, f32)>, (f32, f32)) {
        let dense = self.layout == Layout::Dense;
        let or_dense = |r: Option<(f32, f32)>, d: (f32, f32)| r.or(dense.then_some(d));
        (
            or_dense(self.fx_range, dense::FX_RANGE),
            or_dense(self.distance_range, dense::DISTANCE_RANGE),
            or_dense(self.pitch_range, dense::PITCH_RANGE).unwrap_or((30.0, 60.0)),
        )
    }
}

/// A frame's camera: intrinsics, height above the table and pitch, drawn from `cfg`'s ranges.
/// With the defaults of a sparse layout the draws are those the generator always made.
fn draw_camera(rng: &mut Rng, cfg: &TabletopConfig) -> (Camera, f32, f32) {
    let (fx, distance, pitch) = cfg.camera_ranges();
    let cam = match fx {
        Some((lo, hi)) => cfg.camera_with_focal(rng.range(lo, hi)),
        None => cfg.camera(),
    };
    match distance {
        None => {
            let cam_h = rng.range(0.4, 0.7);
            (cam, cam_h, rng.range(pitch.0, pitch.1))
        }
        Some((lo, hi)) => {
            let p = rng.range(pitch.0, pitch.1);
            // Metres of view width per metre of distance.
            let per_m = cfg.width as f32 / cam.fx;
            let (a, b) = (lo.max(0.45 / per_m), hi.min(3.0 / per_m));
            let (a, b) = if a < b { (a, b) } else { (lo, hi) };
            let d = rng.range(a, b);
            (cam, d * p.to_radians().sin(), p)
        }
    }
}

/// The table coordinate axes expressed in the camera frame (x right, y down, z forward).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TableCoords {
    /// Unit vector of `a` (right along the table).
    pub right: [f32; 3],
    /// Unit vector of `b` (forward, horizontal).
    pub forward: [f32; 3],
    /// Unit vector of `h` (up, the table normal).
    pub up: [f32; 3],
    /// Camera height above the table, metres.
    pub camera_height: f32,
    /// Camera pitch below the horizontal, degrees.
    pub pitch_deg: f32,
}

impl TableCoords {
    fn new(camera_height: f32, pitch_deg: f32) -> TableCoords {
        let p = pitch_deg.to_radians();
        TableCoords {
            right: [1.0, 0.0, 0.0],
            forward: [0.0, -p.sin(), p.cos()],
            up: [0.0, -p.cos(), -p.sin()],
            camera_height,
            pitch_deg,
        }
    }

    /// Camera-frame point of table coordinates `[a, b, h]`.
    pub fn to_camera(&self, p: [f32; 3]) -> [f32; 3] {
        let hh = p[2] - self.camera_height;
        [0, 1, 2].map(|k| p[0] * self.right[k] + p[1] * self.forward[k] + hh * self.up[k])
    }

    /// Table coordinates `[a, b, h]` of a camera-frame point.
    pub fn to_table(&self, p: [f32; 3]) -> [f32; 3] {
        [
            dot(p, self.right),
            dot(p, self.forward),
            dot(p, self.up) + self.camera_height,
        ]
    }

    /// A camera-frame direction in table axes.
    fn dir(&self, d: [f32; 3]) -> [f32; 3] {
        [dot(d, self.right), dot(d, self.forward), dot(d, self.up)]
    }
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// An object's solid in table coordinates (see [`TableCoords`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Solid {
    /// An upright cuboid.
    Cuboid {
        /// Footprint centre `[a, b]`, metres.
        center: [f32; 2],
        /// Rotation about the up axis, radians: local x is `(cos, sin)` in `(a, b)`.
        yaw: f32,
        /// `[width along local x, length along local y, height]`, metres.
        size: [f32; 3],
        /// Height of its bottom face above the table, metres.
        base: f32,
    },
    /// An upright cylinder.
    Cylinder {
        /// Axis position `[a, b]`, metres.
        center: [f32; 2],
        /// Radius, metres.
        radius: f32,
        /// Height, metres.
        height: f32,
        /// Height of its bottom face above the table, metres.
        base: f32,
    },
    /// Any other solid (open-top, tilted or lying): a [`Shape`] in its own frame, placed by
    /// the table-coordinate unit vectors of its local axes and its centre.
    Posed {
        /// The shape, centred on its local origin, its axis along local z.
        shape: Shape,
        /// Centre of the shape's bounding box, table coordinates, metres.
        center: [f32; 3],
        /// Local x, y and z axes in table coordinates (orthonormal, right-handed).
        axes: [[f32; 3]; 3],
    },
}

impl Solid {
    /// `[width, length, height]`, metres (a cylinder's footprint is `2r × 2r`).
    ///
    /// A [`Solid::Posed`] gives its bounding box in the frame of its heading (the horizontal
    /// direction of its axis, or of local x when the axis is vertical): length along the
    /// heading, width across it, height.
    pub fn extent(&self) -> [f32; 3] {
        match *self {
            Solid::Cuboid { size, .. } => size,
            Solid::Cylinder { radius, height, .. } => [2.0 * radius, 2.0 * radius, height],
            Solid::Posed { shape, axes, .. } => dense::posed_extent(&shape, &axes),
        }
    }

    /// Height of the bottom face (the lowest point) above the table, metres.
    pub fn base(&self) -> f32 {
        match *self {
            Solid::Cuboid { base, .. } | Solid::Cylinder { base, .. } => base,
            Solid::Posed { center, .. } => center[2] - 0.5 * self.extent()[2],
        }
    }

    /// Height of the top face above the table, metres.
    pub fn top(&self) -> f32 {
        self.base() + self.extent()[2]
    }

    fn center(&self) -> [f32; 2] {
        match *self {
            Solid::Cuboid { center, .. } | Solid::Cylinder { center, .. } => center,
            Solid::Posed { center, .. } => [center[0], center[1]],
        }
    }

    /// Radius of a vertical cylinder around the axis that holds the footprint.
    fn footprint_radius(&self) -> f32 {
        match *self {
            Solid::Cuboid { size, .. } => 0.5 * (size[0] * size[0] + size[1] * size[1]).sqrt(),
            Solid::Cylinder { radius, .. } => radius,
            Solid::Posed { .. } => {
                let e = self.extent();
                0.5 * (e[0] * e[0] + e[1] * e[1]).sqrt()
            }
        }
    }

    /// The solid's centroid in table coordinates.
    pub fn centroid(&self) -> [f32; 3] {
        let c = self.center();
        [c[0], c[1], 0.5 * (self.base() + self.top())]
    }

    fn translated(mut self, da: f32, db: f32) -> Solid {
        match &mut self {
            Solid::Cuboid { center, .. } | Solid::Cylinder { center, .. } => {
                center[0] += da;
                center[1] += db;
            }
            Solid::Posed { center, .. } => {
                center[0] += da;
                center[1] += db;
            }
        }
        self
    }

    /// Raise by `dh` metres.
    fn lifted(mut self, dh: f32) -> Solid {
        match &mut self {
            Solid::Cuboid { base, .. } | Solid::Cylinder { base, .. } => *base += dh,
            Solid::Posed { center, .. } => center[2] += dh,
        }
        self
    }

    /// Rotate about the table origin's up axis by `yaw`.
    fn rotated(mut self, c: f32, s: f32) -> Solid {
        let rot = |p: [f32; 2]| [c * p[0] - s * p[1], s * p[0] + c * p[1]];
        match &mut self {
            Solid::Cuboid { center, yaw, .. } => {
                *center = rot(*center);
                *yaw += s.atan2(c);
            }
            Solid::Cylinder { center, .. } => *center = rot(*center),
            Solid::Posed { center, axes, .. } => {
                let [a, b] = rot([center[0], center[1]]);
                *center = [a, b, center[2]];
                for ax in axes.iter_mut() {
                    let [x, y] = rot([ax[0], ax[1]]);
                    *ax = [x, y, ax[2]];
                }
            }
        }
        self
    }

    /// Distance of table point `p` from the solid's surface (0 on it), metres.
    pub fn surface_distance(&self, p: [f32; 3]) -> f32 {
        self.signed_distance(p).abs()
    }

    /// Signed distance of table point `p` from the solid's surface (negative inside; exact
    /// on the surface, a lower bound on the distance elsewhere for a [`Solid::Posed`] open
    /// shape), metres.
    pub fn signed_distance(&self, p: [f32; 3]) -> f32 {
        if let Solid::Posed {
            shape,
            center,
            axes,
        } = *self
        {
            let q = [0, 1, 2].map(|k| p[k] - center[k]);
            return shape.signed_distance(axes.map(|a| dot(a, q)));
        }
        let c = self.centroid();
        let q = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
        let hz = 0.5 * self.extent()[2];
        let (d0, d1) = match *self {
            Solid::Cuboid { yaw, size, .. } => {
                let (s, co) = yaw.sin_cos();
                let lx = co * q[0] + s * q[1];
                let ly = -s * q[0] + co * q[1];
                return box_sdf([lx, ly, q[2]], [0.5 * size[0], 0.5 * size[1], hz]);
            }
            Solid::Cylinder { radius, .. } => {
                ((q[0] * q[0] + q[1] * q[1]).sqrt() - radius, q[2].abs() - hz)
            }
            Solid::Posed { .. } => unreachable!("handled above"),
        };
        let out = (d0.max(0.0).powi(2) + d1.max(0.0).powi(2)).sqrt();
        out + d0.max(d1).min(0.0)
    }

    /// Nearest entry of the ray `o + t·d` (table coordinates), with the outward normal and
    /// surface coordinates for texturing.
    fn intersect(&self, o: [f32; 3], d: [f32; 3]) -> Option<(f32, [f32; 3], [f32; 2])> {
        match *self {
            Solid::Cuboid {
                center,
                yaw,
                size,
                base,
            } => {
                let (s, c) = yaw.sin_cos();
                let p = [
                    o[0] - center[0],
                    o[1] - center[1],
                    o[2] - base - 0.5 * size[2],
                ];
                let lo = [c * p[0] + s * p[1], -s * p[0] + c * p[1], p[2]];
                let ld = [c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]];
                let (t0, ln, uv) = box_entry(lo, ld, size)?;
                let n = [c * ln[0] - s * ln[1], s * ln[0] + c * ln[1], ln[2]];
                Some((t0, n, uv))
            }
            Solid::Posed {
                shape,
                center,
                axes,
            } => {
                let q = [0, 1, 2].map(|k| o[k] - center[k]);
                let (t, ln, uv) =
                    shape.intersect(axes.map(|a| dot(a, q)), axes.map(|a| dot(a, d)))?;
                let n = [0, 1, 2].map(|k| (0..3).map(|j| ln[j] * axes[j][k]).sum::<f32>());
                Some((t, n, uv))
            }
            Solid::Cylinder {
                center,
                radius,
                height,
                base,
            } => {
                let (px, py) = (o[0] - center[0], o[1] - center[1]);
                let mut best: Option<(f32, [f32; 3], [f32; 2])> = None;
                let a = d[0] * d[0] + d[1] * d[1];
                if a > 1e-12 {
                    let b = px * d[0] + py * d[1];
                    let cc = px * px + py * py - radius * radius;
                    let disc = b * b - a * cc;
                    if disc >= 0.0 {
                        let t = (-b - disc.sqrt()) / a;
                        let z = o[2] + t * d[2];
                        if t > 1e-6 && z >= base && z <= base + height {
                            let (hx, hy) = (px + t * d[0], py + t * d[1]);
                            let n = [hx / radius, hy / radius, 0.0];
                            best = Some((t, n, [radius * hy.atan2(hx), z - base]));
                        }
                    }
                }
                for (hcap, nz) in [(base + height, 1.0f32), (base, -1.0)] {
                    if d[2].abs() < 1e-12 {
                        continue;
                    }
                    let t = (hcap - o[2]) / d[2];
                    let (hx, hy) = (px + t * d[0], py + t * d[1]);
                    if t > 1e-6
                        && hx * hx + hy * hy <= radius * radius
                        && best.is_none_or(|b| t < b.0)
                    {
                        best = Some((t, [0.0, 0.0, nz], [hx, hy]));
                    }
                }
                best
            }
        }
    }
}

/// Signed distance of local point `l` from the surface of the box `[-half, half]`.
fn box_sdf(l: [f32; 3], half: [f32; 3]) -> f32 {
    let e = [0, 1, 2].map(|k| l[k].abs() - half[k]);
    let out = e.iter().map(|v| v.max(0.0).powi(2)).sum::<f32>().sqrt();
    out + e[0].max(e[1]).max(e[2]).min(0.0)
}

/// Entry of the ray `lo + t·ld` into the box of sides `size` centred on the origin, with
/// the outward normal and the face coordinates for texturing.
fn box_entry(lo: [f32; 3], ld: [f32; 3], size: [f32; 3]) -> Option<(f32, [f32; 3], [f32; 2])> {
    let (mut t0, mut t1, mut axis) = (f32::NEG_INFINITY, f32::INFINITY, 0usize);
    for k in 0..3 {
        let half = 0.5 * size[k];
        if ld[k].abs() < 1e-12 {
            if lo[k].abs() > half {
                return None;
            }
            continue;
        }
        let (ta, tb) = ((-half - lo[k]) / ld[k], (half - lo[k]) / ld[k]);
        let (ta, tb) = (ta.min(tb), ta.max(tb));
        if ta > t0 {
            t0 = ta;
            axis = k;
        }
        t1 = t1.min(tb);
    }
    if t0 > t1 || t0 <= 1e-6 {
        return None;
    }
    let mut ln = [0.0; 3];
    ln[axis] = -ld[axis].signum();
    let hit = [0, 1, 2].map(|k| lo[k] + t0 * ld[k]);
    let uv = match axis {
        0 => [hit[1], hit[2]],
        1 => [hit[0], hit[2]],
        _ => [hit[0], hit[1]],
    };
    Some((t0, ln, uv))
}

/// What an object stands on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Support {
    /// The table plane.
    Table,
    /// The object with this index in [`TabletopFrame::objects`].
    Object(usize),
}

/// How two objects of a frame touch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RelationKind {
    /// Two boxes of the same yaw with side faces in contact.
    SideBySide,
    /// `b` stands on `a`'s top face.
    Stacked,
    /// Cylinder `b` touches a side face of box `a` along a vertical line.
    CylinderAgainstBox,
    /// Other side surfaces in contact: `b` placed against `a` (two round objects, or a box
    /// face against a round object).
    Touching,
    /// `b` (a box or a tube) stands on the table tilted 10–30° and rests against `a`.
    Leaning,
}

/// A contact between objects `a` and `b` (indices in [`TabletopFrame::objects`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Relation {
    /// First object (the box; the lower box when stacked).
    pub a: usize,
    /// Second object.
    pub b: usize,
    /// The kind of contact.
    pub kind: RelationKind,
}

/// One annotated object of a table-top frame.
#[derive(Clone, Debug, PartialEq)]
pub struct TabletopObject {
    /// Its class.
    pub class: SynthClass,
    /// Its pixels' value in [`TabletopFrame::mask`] (index + 2).
    pub mask_value: u8,
    /// Tight box of its visible mask pixels.
    pub bbox: BBox,
    /// Visible pixels.
    pub area: u32,
    /// The solid's centroid in the camera frame, metres.
    pub centroid_m: [f32; 3],
    /// Height of its top face above the table, metres.
    pub top_height_m: f32,
    /// `[width, length, height]` of the solid, metres.
    pub extent_m: [f32; 3],
    /// What it stands on.
    pub support: Support,
    /// Its solid, in table coordinates.
    pub solid: Solid,
}

/// What a pixel's ray hit first.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Surface {
    /// Nothing (cannot happen in the generated scenes, kept for completeness).
    Nothing,
    /// The table top.
    Table,
    /// The floor below the table.
    Floor,
    /// The wall behind the table.
    Wall,
    /// An object (see the mask for which).
    Object,
}

/// One generated table-top frame.
#[derive(Clone, Debug, PartialEq)]
pub struct TabletopFrame {
    /// Frame index.
    pub index: usize,
    /// File stem (`table00042`).
    pub name: String,
    /// Colour image.
    pub rgb: RgbImage,
    /// Luma of `rgb`.
    pub gray: Gray,
    /// Depth in metres, 0 = missing.
    pub depth: Depth,
    /// Instance map: 0 = no object, `k + 2` = object `k`.
    pub mask: GrayImage,
    /// Per pixel (row-major), the surface its ray hit first.
    pub surface: Vec<Surface>,
    /// Intrinsics.
    pub camera: Camera,
    /// The table axes in the camera frame.
    pub coords: TableCoords,
    /// The table plane (normal up, camera at positive height).
    pub table: Plane,
    /// The table top's extent `[a0, a1, b0, b1]` in table coordinates, metres.
    pub table_extent: [f32; 4],
    /// The floor, then the wall (normal towards the camera).
    pub other_planes: Vec<Plane>,
    /// Annotated objects, in mask-value order.
    pub objects: Vec<TabletopObject>,
    /// Contacts between objects.
    pub relations: Vec<Relation>,
}

impl TabletopFrame {
    /// The frame as detector input (grey, depth, intrinsics).
    pub fn to_frame(&self) -> Frame {
        Frame::new(self.gray.clone(), Some(self.depth.clone()), self.camera)
            .expect("generated depth matches the image")
    }
}

/// The static scene: planes and solids.
struct Scene {
    coords: TableCoords,
    /// Table top `[a0, a1, b0, b1]`.
    table: [f32; 4],
    floor_h: f32,
    wall_b: f32,
    solids: Vec<Solid>,
}

#[derive(Clone, Copy)]
struct Hit {
    t: f32,
    surface: Surface,
    /// Object index for [`Surface::Object`].
    obj: usize,
    normal: [f32; 3],
    uv: [f32; 2],
}

impl Scene {
    /// The first surface the ray of camera direction `d_cam` hits. `bounds` are the solids'
    /// bounding spheres (centre, radius): a ray that misses one skips its solid.
    fn cast(&self, d_cam: [f32; 3], bounds: &[([f32; 3], f32)]) -> Hit {
        let o = [0.0, 0.0, self.coords.camera_height];
        let d = self.coords.dir(d_cam);
        let mut best = Hit {
            t: f32::INFINITY,
            surface: Surface::Nothing,
            obj: 0,
            normal: [0.0; 3],
            uv: [0.0; 2],
        };
        let mut offer = |t: f32, surface, obj, normal, uv| {
            if t > 1e-6 && t < best.t {
                best = Hit {
                    t,
                    surface,
                    obj,
                    normal,
                    uv,
                };
            }
        };
        if d[2] < 0.0 {
            let t = -o[2] / d[2];
            let (a, b) = (t * d[0], t * d[1]);
            let [a0, a1, b0, b1] = self.table;
            if a >= a0 && a <= a1 && b >= b0 && b <= b1 {
                offer(t, Surface::Table, 0, [0.0, 0.0, 1.0], [a, b]);
            }
            let t = (self.floor_h - o[2]) / d[2];
            offer(t, Surface::Floor, 0, [0.0, 0.0, 1.0], [t * d[0], t * d[1]]);
        }
        if d[1] > 0.0 {
            let t = self.wall_b / d[1];
            let h = o[2] + t * d[2];
            if h >= self.floor_h {
                offer(t, Surface::Wall, 0, [0.0, -1.0, 0.0], [t * d[0], h]);
            }
        }
        let dd = dot(d, d);
        for (k, (s, (c, r))) in self.solids.iter().zip(bounds).enumerate() {
            let oc = [c[0] - o[0], c[1] - o[1], c[2] - o[2]];
            let along = dot(oc, d);
            if dot(oc, oc) - along * along / dd > r * r {
                continue;
            }
            if let Some((t, n, uv)) = s.intersect(o, d) {
                offer(t, Surface::Object, k, n, uv);
            }
        }
        best
    }

    fn render(&self, cam: &Camera, w: usize, h: usize) -> Vec<Hit> {
        let mut out = Vec::with_capacity(w * h);
        let bounds: Vec<([f32; 3], f32)> = self
            .solids
            .iter()
            .map(|s| {
                let e = s.extent();
                (s.centroid(), 0.5 * dot(e, e).sqrt() * 1.001 + 1e-3)
            })
            .collect();
        for y in 0..h {
            for x in 0..w {
                let d = [
                    (x as f32 - cam.cx) / cam.fx,
                    (y as f32 - cam.cy) / cam.fy,
                    1.0,
                ];
                out.push(self.cast(d, &bounds));
            }
        }
        out
    }
}

/// An object being placed: class, solid, support.
type Entry = (SynthClass, Solid, Support);

/// A group of touching objects in its own frame (footprint around the origin).
struct Group {
    solids: Vec<Entry>,
    relations: Vec<(usize, usize, RelationKind)>,
}

fn random_box(rng: &mut Rng, max_h: f32) -> Solid {
    Solid::Cuboid {
        center: [0.0, 0.0],
        yaw: 0.0,
        size: [
            rng.range(0.06, 0.25),
            rng.range(0.06, 0.25),
            rng.range(0.06, max_h),
        ],
        base: 0.0,
    }
}

fn random_cylinder(rng: &mut Rng) -> (SynthClass, Solid) {
    let (class, radius, height) = if rng.chance(0.5) {
        (
            SynthClass::Mug,
            rng.range(0.035, 0.045),
            rng.range(0.08, 0.11),
        )
    } else {
        (
            SynthClass::Tin,
            rng.range(0.045, 0.06),
            rng.range(0.06, 0.15),
        )
    };
    (
        class,
        Solid::Cylinder {
            center: [0.0, 0.0],
            radius,
            height,
            base: 0.0,
        },
    )
}

#[derive(Clone, Copy, PartialEq)]
enum GroupKind {
    Isolated,
    Touching,
    Stacked,
    CylinderBox,
}

fn make_group(rng: &mut Rng, kind: GroupKind) -> Group {
    let mut g = Group {
        solids: Vec::new(),
        relations: Vec::new(),
    };
    match kind {
        GroupKind::Isolated => {
            if rng.chance(0.5) {
                g.solids
                    .push((SynthClass::Box, random_box(rng, 0.25), Support::Table));
            } else {
                let (c, s) = random_cylinder(rng);
                g.solids.push((c, s, Support::Table));
            }
        }
        GroupKind::Touching => {
            let a = random_box(rng, 0.2);
            let b = random_box(rng, 0.2);
            let (wa, la) = (a.extent()[0], a.extent()[1]);
            let (wb, lb) = (b.extent()[0], b.extent()[1]);
            let slide = rng.range(-0.4, 0.4) * la.min(lb);
            g.solids.push((SynthClass::Box, a, Support::Table));
            g.solids.push((
                SynthClass::Box,
                b.translated(0.5 * (wa + wb), slide),
                Support::Table,
            ));
            g.relations.push((0, 1, RelationKind::SideBySide));
        }
        GroupKind::Stacked => {
            let a = random_box(rng, 0.15);
            let [wa, la, ha] = a.extent();
            let (wb, lb) = (wa * rng.range(0.5, 0.95), la * rng.range(0.5, 0.95));
            let hb = rng.range(0.05, 0.12);
            let b = Solid::Cuboid {
                center: [
                    rng.range(-0.5, 0.5) * (wa - wb),
                    rng.range(-0.5, 0.5) * (la - lb),
                ],
                yaw: 0.0,
                size: [wb, lb, hb],
                base: ha,
            };
            g.solids.push((SynthClass::Box, a, Support::Table));
            g.solids.push((SynthClass::Box, b, Support::Object(0)));
            g.relations.push((0, 1, RelationKind::Stacked));
        }
        GroupKind::CylinderBox => {
            let a = random_box(rng, 0.2);
            let [wa, la, _] = a.extent();
            let (class, c) = random_cylinder(rng);
            let r = c.extent()[0] * 0.5;
            let side = if rng.chance(0.5) { 1.0 } else { -1.0 };
            let c = if rng.chance(0.5) {
                c.translated(side * (0.5 * wa + r), rng.range(-0.4, 0.4) * la)
            } else {
                c.translated(rng.range(-0.4, 0.4) * wa, side * (0.5 * la + r))
            };
            g.solids.push((SynthClass::Box, a, Support::Table));
            g.solids.push((class, c, Support::Table));
            g.relations.push((0, 1, RelationKind::CylinderAgainstBox));
        }
    }
    // Re-centre the footprint on the origin, then give the group a random yaw.
    let n = g.solids.len() as f32;
    let (ma, mb) = g.solids.iter().fold((0.0, 0.0), |(a, b), s| {
        (a + s.1.center()[0] / n, b + s.1.center()[1] / n)
    });
    let (s, c) = rng.range(0.0, std::f32::consts::PI).sin_cos();
    for e in &mut g.solids {
        e.1 = e.1.translated(-ma, -mb).rotated(c, s);
    }
    g
}

fn group_radius(g: &Group) -> f32 {
    g.solids
        .iter()
        .map(|s| {
            let c = s.1.center();
            (c[0] * c[0] + c[1] * c[1]).sqrt() + s.1.footprint_radius()
        })
        .fold(0.0, f32::max)
}

/// Group kinds of a frame: the layout's main group first.
fn group_kinds(rng: &mut Rng, layout: Layout, index: usize) -> Vec<GroupKind> {
    let main = match layout {
        Layout::Mixed => [
            GroupKind::Isolated,
            GroupKind::Touching,
            GroupKind::Stacked,
            GroupKind::CylinderBox,
        ][index % 4],
        Layout::Isolated => GroupKind::Isolated,
        Layout::Touching => GroupKind::Touching,
        Layout::Stacked => GroupKind::Stacked,
        Layout::CylinderAgainstBox => GroupKind::CylinderBox,
        Layout::Dense => unreachable!("the dense layout places no groups"),
    };
    let n_main = if main == GroupKind::Isolated { 1 } else { 2 };
    let extra = rng.int(0, if n_main == 1 { 4 } else { 2 }) as usize;
    let mut kinds = vec![main];
    kinds.extend(std::iter::repeat_n(GroupKind::Isolated, extra));
    kinds
}

/// Whether some pixel of value `va` has a 4-neighbour of value `vb`.
fn four_adjacent(mask: &[u8], w: usize, h: usize, va: u8, vb: u8) -> bool {
    (0..h).any(|y| {
        (0..w).any(|x| {
            mask[y * w + x] == va
                && ((x + 1 < w && mask[y * w + x + 1] == vb)
                    || (x > 0 && mask[y * w + x - 1] == vb)
                    || (y + 1 < h && mask[(y + 1) * w + x] == vb)
                    || (y > 0 && mask[(y - 1) * w + x] == vb))
        })
    })
}

/// A hash of integer cell coordinates to `[0, 1)`, for procedural texture.
fn cell_hash(seed: u64, i: i64, j: i64) -> f32 {
    let mut r = Rng::new(
        seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F),
    );
    r.unit()
}

/// Albedo of a hit, `[0, 255]` per channel.
struct Look {
    table: [f32; 3],
    floor: [[f32; 3]; 2],
    wall: [f32; 3],
    objects: Vec<([f32; 3], [f32; 3], [f32; 2])>,
    seed: u64,
}

impl Look {
    fn albedo(&self, hit: &Hit) -> [f32; 3] {
        let [s, t] = hit.uv;
        let sd = self.seed;
        match hit.surface {
            Surface::Nothing => [0.0; 3],
            Surface::Table => {
                let grain = 1.0 + 0.08 * (s * 55.0 + 3.0 * (t * 6.0).sin()).sin();
                let cell = 0.94
                    + 0.12 * cell_hash(sd, (s / 0.03).floor() as i64, (t / 0.03).floor() as i64);
                self.table.map(|c| c * grain * cell)
            }
            Surface::Floor => {
                let k = ((s / 0.3).floor() as i64 + (t / 0.3).floor() as i64).rem_euclid(2);
                self.floor[k as usize]
            }
            Surface::Wall => {
                let cell = 0.9
                    + 0.2 * cell_hash(sd ^ 1, (s / 0.05).floor() as i64, (t / 0.05).floor() as i64);
                self.wall.map(|c| c * cell)
            }
            Surface::Object => {
                let (base, print, band) = self.objects[hit.obj];
                let obj_seed = sd ^ (hit.obj as u64 + 7).wrapping_mul(0xA24B_AED4_963E_E407);
                let in_band = t >= band[0] && t < band[1] && hit.normal[2].abs() < 0.5;
                let dots = cell_hash(
                    obj_seed,
                    (s / 0.012).floor() as i64,
                    (t / 0.008).floor() as i64,
                ) < 0.25;
                if in_band {
                    print
                } else if dots {
                    base.map(|c| c * 0.6)
                } else {
                    base
                }
            }
        }
    }
}

/// Generate frame `index` of the table-top dataset described by `cfg`.
///
/// # Panics
/// If `cfg.width` or `cfg.height` is below 64 (programmer error: the scenes need room).
pub fn generate_tabletop(cfg: &TabletopConfig, index: usize) -> TabletopFrame {
    assert!(
        cfg.width >= 64 && cfg.height >= 64,
        "tabletop: image too small"
    );
    let seed = frame_seed(cfg.seed ^ SEED_SALT, index);
    let mut rng = Rng::new(seed);
    let (w, h) = (cfg.width as usize, cfg.height as usize);

    // ---- camera and planes
    let (cam, cam_h, pitch) = draw_camera(&mut rng, cfg);
    let coords = TableCoords::new(cam_h, pitch);
    let edge_row = rng.range(0.12, 0.4) * h as f32;
    let below = (pitch.to_radians() + ((edge_row - cam.cy) / cam.fy).atan()).max(4f32.to_radians());
    let mut b_far = (cam_h / below.tan()).min(3.0);
    let (mut a0, mut a1) = if rng.chance(cfg.side_floor_rate) {
        (-rng.range(0.3, 0.55), rng.range(0.3, 0.55))
    } else {
        (-3.0, 3.0)
    };
    // The dense layout's patch, with table around it.
    let patch =
        (cfg.layout == Layout::Dense).then(|| dense::Patch::new(&cam, cfg.width, cam_h, pitch));
    if let Some(p) = patch {
        let margin = p.radius + 0.15;
        b_far = b_far.max(p.center[1] + margin);
        (a0, a1) = (a0.min(-margin), a1.max(margin));
    }
    let floor_h = -rng.range(0.6, 0.8);
    let wall_b = b_far
        + if rng.chance(0.6) {
            rng.range(0.0, 0.25)
        } else {
            rng.range(1.5, 3.0)
        };
    let mut scene = Scene {
        coords,
        table: [a0, a1, -2.0, b_far],
        floor_h,
        wall_b,
        solids: Vec::new(),
    };

    // ---- objects: place groups on the table; redraw until every object shows and every
    // contact shows as touching masks
    let min_area = (80 * w * h / (640 * 480)).max(12);
    let (entries, relations, hits) = if let Some(p) = patch {
        dense::populate(
            &mut rng,
            &mut scene,
            &cam,
            (w, h),
            p,
            min_area,
            cfg.features,
        )
    } else {
        let kinds = group_kinds(&mut rng, cfg.layout, index);
        let mut placed: Option<(Vec<Entry>, Vec<Relation>, Vec<Hit>)> = None;
        for _attempt in 0..40 {
            let mut entries: Vec<Entry> = Vec::new();
            let mut relations = Vec::new();
            let mut circles: Vec<([f32; 2], f32)> = Vec::new();
            for (gi, kind) in kinds.iter().enumerate() {
                let g = make_group(&mut rng, *kind);
                let r = group_radius(&g);
                for _try in 0..30 {
                    let x = rng.range(0.12, 0.88) * w as f32;
                    let y = rng.range(0.35, 0.92) * h as f32;
                    let d = coords.dir([(x - cam.cx) / cam.fx, (y - cam.cy) / cam.fy, 1.0]);
                    if d[2] >= 0.0 {
                        continue;
                    }
                    let t = -cam_h / d[2];
                    let (a, b) = (t * d[0], t * d[1]);
                    let fits = a - r > a0 + 0.02
                        && a + r < a1 - 0.02
                        && b - r > 0.1
                        && b + r < b_far - 0.02
                        && circles.iter().all(|(c, rc)| {
                            ((c[0] - a).powi(2) + (c[1] - b).powi(2)).sqrt() > r + rc + 0.02
                        });
                    if !fits {
                        continue;
                    }
                    circles.push(([a, b], r));
                    let first = entries.len();
                    for (class, s, sup) in &g.solids {
                        let sup = match sup {
                            Support::Object(k) => Support::Object(first + k),
                            Support::Table => Support::Table,
                        };
                        entries.push((*class, s.translated(a, b), sup));
                    }
                    for (ra, rb, kind) in &g.relations {
                        relations.push(Relation {
                            a: first + ra,
                            b: first + rb,
                            kind: *kind,
                        });
                    }
                    break;
                }
                if gi == 0 && entries.is_empty() {
                    break;
                }
            }
            if entries.is_empty() {
                continue;
            }
            scene.solids = entries.iter().map(|e| e.1).collect();
            let hits = scene.render(&cam, w, h);
            let mask: Vec<u8> = hits.iter().map(instance_value).collect();
            let mut area = vec![0usize; entries.len()];
            for v in &mask {
                if *v >= 2 {
                    area[(*v - 2) as usize] += 1;
                }
            }
            let ok = area.iter().all(|a| *a >= min_area)
                && relations
                    .iter()
                    .all(|r| four_adjacent(&mask, w, h, (r.a + 2) as u8, (r.b + 2) as u8));
            if ok {
                placed = Some((entries, relations, hits));
                break;
            }
        }
        placed.unwrap_or_else(|| {
            // Fallback: one small box where the image centre column meets the table low down.
            let d = coords.dir([0.0, (0.8 * h as f32 - cam.cy) / cam.fy, 1.0]);
            let t = -cam_h / d[2];
            let s = Solid::Cuboid {
                center: [t * d[0], t * d[1]],
                yaw: 0.3,
                size: [0.1, 0.1, 0.08],
                base: 0.0,
            };
            scene.solids = vec![s];
            let hits = scene.render(&cam, w, h);
            (vec![(SynthClass::Box, s, Support::Table)], Vec::new(), hits)
        })
    };

    // ---- appearance
    let table_c = rng.color(80.0, 190.0);
    let look = Look {
        table: table_c,
        floor: [rng.color(40.0, 120.0), rng.color(60.0, 150.0)],
        wall: rng.color(120.0, 220.0),
        objects: entries
            .iter()
            .map(|_| {
                let lo = rng.range(0.1, 0.6);
                (
                    rng.color(30.0, 230.0),
                    rng.color(30.0, 230.0),
                    [lo, lo + rng.range(0.01, 0.04)],
                )
            })
            .collect(),
        seed,
    };
    let light = {
        let l = [rng.range(-0.5, 0.5), rng.range(-0.8, -0.2), 1.0];
        let n = dot(l, l).sqrt();
        l.map(|c| c / n)
    };
    let mut noise_rng = Rng::new(seed ^ 0x0123_4567_89AB_CDEF);
    // The sensor model, drawn (for `Mixed`) and applied with its own generator, so that the
    // geometry and the basic model's draws stay as they were.
    let mut sensor_rng = Rng::new(seed ^ 0x5E45_02D1_F7A3_0B19);
    let sensor = cfg.noise.then(|| cfg.sensor.for_frame(&mut sensor_rng));
    let basic = sensor == Some(Sensor::Basic);
    let mut rgb = RgbImage::new(cfg.width, cfg.height);
    let mut depth = vec![0.0f32; w * h];
    // The noise-free grey levels stereo matches on.
    let mut clean_gray = vec![
        0.0f32;
        if sensor == Some(Sensor::Stereo) {
            w * h
        } else {
            0
        }
    ];
    for (i, px) in rgb.pixels_mut().enumerate() {
        let hit = &hits[i];
        let shade = 0.35 + 0.65 * dot(hit.normal, light).max(0.0);
        let g = if cfg.noise {
            3.0 * noise_rng.gauss()
        } else {
            0.0
        };
        let albedo = look.albedo(hit);
        let c = albedo.map(|k| (k * shade + g).round().clamp(0.0, 255.0) as u8);
        *px = image::Rgb(c);
        if let Some(v) = clean_gray.get_mut(i) {
            let c = albedo.map(|k| (k * shade).round().clamp(0.0, 255.0));
            *v = 0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2];
        }
        if hit.surface != Surface::Nothing {
            let z = hit.t;
            depth[i] = if basic {
                z + TABLETOP_DEPTH_NOISE_K * z * z * noise_rng.gauss()
            } else {
                z
            };
        }
    }
    match sensor {
        Some(Sensor::Kinect) => sensor::kinect(&mut depth, &mut sensor_rng),
        Some(Sensor::Stereo) => sensor::stereo(&mut depth, &clean_gray, w, h, &mut sensor_rng),
        Some(Sensor::Tof) => {
            let corner = corner_distance(&scene, &entries, &hits, &cam, w);
            sensor::tof(&mut depth, &corner, &mut sensor_rng);
        }
        _ => {}
    }
    if matches!(sensor, Some(Sensor::Basic | Sensor::Kinect)) {
        for _ in 0..noise_rng.int(2, 5) {
            let (cx, cy) = (
                noise_rng.range(0.0, w as f32),
                noise_rng.range(0.0, h as f32),
            );
            let (ax, ay) = (noise_rng.range(2.0, 8.0), noise_rng.range(2.0, 8.0));
            for y in ((cy - ay) as i64).max(0)..((cy + ay) as i64 + 1).min(h as i64) {
                for x in ((cx - ax) as i64).max(0)..((cx + ax) as i64 + 1).min(w as i64) {
                    let (dx, dy) = ((x as f32 - cx) / ax, (y as f32 - cy) / ay);
                    if dx * dx + dy * dy <= 1.0 {
                        depth[y as usize * w + x as usize] = 0.0;
                    }
                }
            }
        }
        for z in depth.iter_mut() {
            if noise_rng.chance(0.002) {
                *z = 0.0;
            }
        }
    }

    // ---- annotations
    let mask: Vec<u8> = hits.iter().map(instance_value).collect();
    let objects = annotations(&mask, w, &coords, &entries);
    let f = coords.forward;
    let up = coords.up;
    TabletopFrame {
        index,
        name: if patch.is_some() {
            format!("dense{index:05}")
        } else {
            format!("table{index:05}")
        },
        gray: Gray::from_rgb(&rgb),
        rgb,
        depth: Depth::from_metres(w, h, depth),
        mask: GrayImage::from_raw(cfg.width, cfg.height, mask).expect("mask size"),
        surface: hits.iter().map(|h| h.surface).collect(),
        camera: cam,
        coords,
        table: Plane::new([up[0], up[1], up[2], cam_h]).expect("unit normal"),
        table_extent: [a0, a1, -2.0, b_far],
        other_planes: vec![
            Plane::new([up[0], up[1], up[2], cam_h - floor_h]).expect("unit normal"),
            Plane::new([-f[0], -f[1], -f[2], wall_b]).expect("unit normal"),
        ],
        objects,
        relations,
    }
}

/// One noise-free frame of the given solids on a table (extending 3 m to either side and 5 m
/// ahead, no floor or wall in view), seen by `camera` from `camera_height` metres above the
/// table at `pitch_deg` below the horizontal: the same object at any distance and with any
/// lens, for the tests that check what the scene stage measures does not depend on them
/// (issue 26, item 4). Every solid stands on the table; the grey image is Lambertian
/// shading of one albedo (no texture), and the objects come in the order given.
pub fn stage(
    solids: &[(SynthClass, Solid)],
    camera: &Camera,
    width: usize,
    height: usize,
    camera_height: f32,
    pitch_deg: f32,
) -> TabletopFrame {
    let coords = TableCoords::new(camera_height, pitch_deg);
    let scene = Scene {
        coords,
        table: [-3.0, 3.0, -2.0, 5.0],
        floor_h: -100.0,
        wall_b: 1000.0,
        solids: solids.iter().map(|e| e.1).collect(),
    };
    let hits = scene.render(camera, width, height);
    let light = {
        let l = [0.3f32, -0.5, 1.0];
        let n = dot(l, l).sqrt();
        l.map(|c| c / n)
    };
    let mut rgb = RgbImage::new(width as u32, height as u32);
    let mut depth = vec![0.0f32; width * height];
    for (i, px) in rgb.pixels_mut().enumerate() {
        let hit = &hits[i];
        let v = (160.0 * (0.35 + 0.65 * dot(hit.normal, light).max(0.0))).round() as u8;
        *px = image::Rgb([v, v, v]);
        if hit.surface != Surface::Nothing {
            depth[i] = hit.t;
        }
    }
    let mask: Vec<u8> = hits.iter().map(instance_value).collect();
    let entries: Vec<Entry> = solids
        .iter()
        .map(|&(class, solid)| (class, solid, Support::Table))
        .collect();
    let objects = annotations(&mask, width, &coords, &entries);
    let up = coords.up;
    TabletopFrame {
        index: 0,
        name: "stage".into(),
        gray: Gray::from_rgb(&rgb),
        rgb,
        depth: Depth::from_metres(width, height, depth),
        mask: GrayImage::from_raw(width as u32, height as u32, mask).expect("mask size"),
        surface: hits.iter().map(|h| h.surface).collect(),
        camera: *camera,
        coords,
        table: Plane::new([up[0], up[1], up[2], camera_height]).expect("unit normal"),
        table_extent: scene.table,
        other_planes: Vec::new(),
        objects,
        relations: Vec::new(),
    }
}

/// Each entry's annotation: the tight box and area of its pixels in `mask` (value index + 2,
/// `width` columns) and its solid's measures in the camera frame.
fn annotations(
    mask: &[u8],
    width: usize,
    coords: &TableCoords,
    entries: &[Entry],
) -> Vec<TabletopObject> {
    entries
        .iter()
        .enumerate()
        .map(|(k, (class, solid, support))| {
            let v = (k + 2) as u8;
            let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
            let mut area = 0u32;
            for (i, _) in mask.iter().enumerate().filter(|(_, m)| **m == v) {
                let (x, y) = (i % width, i / width);
                (x0, y0) = (x0.min(x), y0.min(y));
                (x1, y1) = (x1.max(x + 1), y1.max(y + 1));
                area += 1;
            }
            TabletopObject {
                class: *class,
                mask_value: v,
                bbox: BBox::new(x0 as f32, y0 as f32, x1 as f32, y1 as f32),
                area,
                centroid_m: coords.to_camera(solid.centroid()),
                top_height_m: solid.top(),
                extent_m: solid.extent(),
                support: *support,
                solid: *solid,
            }
        })
        .collect()
}

/// The table coordinates `[a, b]` where the optical axis of a camera `camera_height` metres
/// above the table, `pitch_deg` below the horizontal, meets it (for [`stage`]).
pub fn optical_axis_on_table(camera_height: f32, pitch_deg: f32) -> [f32; 2] {
    let coords = TableCoords::new(camera_height, pitch_deg);
    let d = coords.dir([0.0, 0.0, 1.0]);
    let t = -camera_height / d[2];
    [t * d[0], t * d[1]]
}

/// Per pixel, the distance of its surface point from the nearest concave corner, metres
/// (infinite where none is near): on the table, the distance to the nearest object standing
/// on it; on an object, the height above what it stands on (its lowest point's level).
fn corner_distance(
    scene: &Scene,
    entries: &[Entry],
    hits: &[Hit],
    cam: &Camera,
    w: usize,
) -> Vec<f32> {
    let coords = &scene.coords;
    let on_table: Vec<&Solid> = entries
        .iter()
        .filter(|e| e.2 == Support::Table)
        .map(|e| &e.1)
        .collect();
    hits.iter()
        .enumerate()
        .map(|(i, hit)| {
            let z = hit.t;
            let (x, y) = ((i % w) as f32, (i / w) as f32);
            let p = coords.to_table([(x - cam.cx) / cam.fx * z, (y - cam.cy) / cam.fy * z, z]);
            match hit.surface {
                Surface::Object => (p[2] - entries[hit.obj].1.base()).max(0.0),
                Surface::Table => on_table
                    .iter()
                    .filter(|s| {
                        let c = s.center();
                        (p[0] - c[0]).hypot(p[1] - c[1]) - s.footprint_radius() < 0.1
                    })
                    .map(|s| s.signed_distance(p).max(0.0))
                    .fold(f32::INFINITY, f32::min),
                _ => f32::INFINITY,
            }
        })
        .collect()
}

fn instance_value(h: &Hit) -> u8 {
    if h.surface == Surface::Object {
        (h.obj + 2) as u8
    } else {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn clean(layout: Layout, seed: u64) -> TabletopConfig {
        TabletopConfig {
            seed,
            layout,
            noise: false,
            ..Default::default()
        }
    }

    fn point(f: &TabletopFrame, i: usize) -> [f32; 3] {
        let w = f.depth.width;
        f.camera
            .backproject((i % w) as f32, (i / w) as f32, f.depth.data[i])
    }

    #[test]
    fn same_index_same_frame_and_noise_keeps_geometry() {
        let cfg = TabletopConfig::default();
        let a = generate_tabletop(&cfg, 5);
        assert_eq!(a, generate_tabletop(&cfg, 5));
        assert_ne!(a.rgb, generate_tabletop(&cfg, 6).rgb);
        let other = TabletopConfig {
            seed: 1,
            ..cfg.clone()
        };
        assert_ne!(a.rgb, generate_tabletop(&other, 5).rgb);
        let c = generate_tabletop(
            &TabletopConfig {
                noise: false,
                ..cfg
            },
            5,
        );
        assert_eq!(a.mask, c.mask);
        assert_eq!(a.objects, c.objects);
        // Noise: σ = 0.0015 z² and a few holes.
        let (mut n, mut missing, mut sq) = (0usize, 0usize, 0.0f64);
        for (za, zc) in a.depth.data.iter().zip(&c.depth.data) {
            if *za == 0.0 {
                missing += 1;
                continue;
            }
            let s = TABLETOP_DEPTH_NOISE_K * zc * zc;
            sq += (((za - zc) / s) as f64).powi(2);
            n += 1;
        }
        let rms = (sq / n as f64).sqrt();
        assert!((rms - 1.0).abs() < 0.05, "normalised noise rms {rms}");
        assert!(missing > 0 && missing * 50 < a.depth.data.len());
    }

    #[test]
    fn pixels_lie_on_their_surfaces() {
        for layout in [
            Layout::Touching,
            Layout::Stacked,
            Layout::CylinderAgainstBox,
            Layout::Isolated,
        ] {
            for index in 0..2 {
                let f = generate_tabletop(&clean(layout, 3), index);
                let floor = f.other_planes[0];
                let wall = f.other_planes[1];
                assert!(f.table.height([0.0; 3]) > 0.3, "camera above the table");
                let (mut n_table, mut n_other) = (0, 0);
                for (i, s) in f.surface.iter().enumerate() {
                    let p = point(&f, i);
                    let z = p[2];
                    let tol = 1e-5 + 2e-5 * z;
                    let m = f.mask.as_raw()[i];
                    match s {
                        Surface::Object => {
                            let o = &f.objects[(m - 2) as usize];
                            let q = f.coords.to_table(p);
                            let d = o.solid.surface_distance(q);
                            assert!(d < tol, "{layout:?} {index} px {i}: {d} off its solid");
                            let ht = f.table.height(p);
                            let bottom = o.top_height_m - o.extent_m[2];
                            assert!(bottom >= 0.0);
                            assert!(
                                ht > bottom - tol && ht < o.top_height_m + tol,
                                "height {ht} outside [{bottom}, {}]",
                                o.top_height_m
                            );
                        }
                        Surface::Table => {
                            assert_eq!(m, 0);
                            assert!(f.table.height(p).abs() < tol);
                            n_table += 1;
                        }
                        Surface::Floor => {
                            assert!(floor.height(p).abs() < tol);
                            assert!(f.table.height(p) < -0.5);
                            n_other += 1;
                        }
                        Surface::Wall => {
                            assert!(wall.height(p).abs() < tol);
                            n_other += 1;
                        }
                        Surface::Nothing => panic!("a ray hit nothing"),
                    }
                }
                // The table covers much of the image, and there are non-support surfaces.
                assert!(n_table * 4 > f.surface.len(), "{layout:?}: table {n_table}");
                assert!(n_other > 0);
            }
        }
    }

    #[test]
    fn masks_are_disjoint_and_boxes_match_them() {
        let cfg = TabletopConfig::default();
        let mut counts = [0usize; 3];
        for index in 0..8 {
            let f = generate_tabletop(&cfg, index);
            assert!((1..=5).contains(&f.objects.len()));
            let w = f.depth.width;
            for (k, o) in f.objects.iter().enumerate() {
                assert_eq!(o.mask_value as usize, k + 2);
                let px: Vec<usize> = (0..f.surface.len())
                    .filter(|i| f.mask.as_raw()[*i] == o.mask_value)
                    .collect();
                assert_eq!(px.len() as u32, o.area);
                assert!(o.area >= 80);
                let x0 = px.iter().map(|i| i % w).min().unwrap() as f32;
                let x1 = px.iter().map(|i| i % w).max().unwrap() as f32 + 1.0;
                let y0 = px.iter().map(|i| i / w).min().unwrap() as f32;
                let y1 = px.iter().map(|i| i / w).max().unwrap() as f32 + 1.0;
                assert_eq!(o.bbox, BBox::new(x0, y0, x1, y1));
                counts[SynthClass::ALL.iter().position(|c| *c == o.class).unwrap()] += 1;
                // The centroid is the solid's, in the camera frame, and in front of it.
                assert!(o.centroid_m[2] > 0.1);
                let hc = f.table.height(o.centroid_m);
                assert!((hc - (o.top_height_m - 0.5 * o.extent_m[2])).abs() < 1e-4);
            }
            // One value per pixel: disjoint by construction; objects sum to the mask.
            let total: u32 = f.objects.iter().map(|o| o.area).sum();
            let n_mask = f.mask.as_raw().iter().filter(|v| **v != 0).count();
            assert_eq!(total as usize, n_mask);
            assert_eq!(
                n_mask,
                f.surface.iter().filter(|s| **s == Surface::Object).count()
            );
        }
        assert!(counts.iter().all(|c| *c > 0), "classes {counts:?}");
    }

    #[test]
    fn stacked_box_sits_on_the_lower_box() {
        for index in 0..4 {
            let f = generate_tabletop(&clean(Layout::Stacked, 9), index);
            let r = f
                .relations
                .iter()
                .find(|r| r.kind == RelationKind::Stacked)
                .expect("a stacked pair");
            let (lo, up) = (&f.objects[r.a], &f.objects[r.b]);
            assert_eq!(up.support, Support::Object(r.a));
            assert_eq!(lo.support, Support::Table);
            let bottom = up.top_height_m - up.extent_m[2];
            assert!((bottom - lo.top_height_m).abs() < 1e-6);
            // The upper footprint is within the lower top face.
            if let (
                Solid::Cuboid {
                    center: cl,
                    yaw,
                    size: sl,
                    ..
                },
                Solid::Cuboid {
                    center: cu,
                    size: su,
                    ..
                },
            ) = (lo.solid, up.solid)
            {
                let (s, c) = yaw.sin_cos();
                let (da, db) = (cu[0] - cl[0], cu[1] - cl[1]);
                let (lx, ly) = (c * da + s * db, -s * da + c * db);
                assert!(lx.abs() + 0.5 * su[0] <= 0.5 * sl[0] + 1e-5);
                assert!(ly.abs() + 0.5 * su[1] <= 0.5 * sl[1] + 1e-5);
            } else {
                panic!("stacked objects are boxes");
            }
            // Points of the upper box are never below the lower box's top.
            let w = f.depth.width;
            for i in 0..f.surface.len() {
                if f.mask.as_raw()[i] == up.mask_value {
                    let p = f
                        .camera
                        .backproject((i % w) as f32, (i / w) as f32, f.depth.data[i]);
                    assert!(f.table.height(p) > lo.top_height_m - 1e-4);
                }
            }
        }
    }

    #[test]
    fn touching_objects_have_adjacent_disjoint_masks() {
        for (layout, kind) in [
            (Layout::Touching, RelationKind::SideBySide),
            (Layout::CylinderAgainstBox, RelationKind::CylinderAgainstBox),
        ] {
            for index in 0..4 {
                let f = generate_tabletop(&clean(layout, 4), index);
                let r = f.relations.iter().find(|r| r.kind == kind).expect("a pair");
                let (a, b) = (&f.objects[r.a], &f.objects[r.b]);
                let (w, h) = (f.depth.width, f.depth.height);
                let m = f.mask.as_raw();
                assert!(four_adjacent(m, w, h, a.mask_value, b.mask_value));
                assert_ne!(a.mask_value, b.mask_value);
                assert!(a.area > 0 && b.area > 0);
                // In 3D the solids touch: the gap between them is zero.
                match (a.solid, b.solid) {
                    (
                        Solid::Cuboid {
                            center: ca,
                            yaw: ya,
                            size: sa,
                            ..
                        },
                        Solid::Cuboid {
                            center: cb,
                            yaw: yb,
                            size: sb,
                            ..
                        },
                    ) => {
                        assert!((ya - yb).abs() < 1e-5, "same yaw");
                        let (s, c) = ya.sin_cos();
                        let (da, db) = (cb[0] - ca[0], cb[1] - ca[1]);
                        let lx = c * da + s * db;
                        assert!((lx.abs() - 0.5 * (sa[0] + sb[0])).abs() < 1e-5);
                    }
                    (
                        Solid::Cuboid { .. },
                        Solid::Cylinder {
                            center,
                            radius,
                            base,
                            ..
                        },
                    ) => {
                        // The cylinder's axis is `radius` from the box surface.
                        let d = a
                            .solid
                            .surface_distance([center[0], center[1], base + 0.03]);
                        assert!((d - radius).abs() < 1e-5, "{d} vs {radius}");
                    }
                    _ => panic!("unexpected pair"),
                }
            }
        }
    }

    fn dense(seed: u64) -> TabletopConfig {
        TabletopConfig {
            width: 320,
            height: 240,
            seed,
            layout: Layout::Dense,
            noise: false,
            ..Default::default()
        }
    }

    /// Dense frames of a few seeds (small images: the ray casting is the test's cost), then
    /// the same seeds with every category feature on.
    fn dense_frames() -> Vec<TabletopFrame> {
        let mut frames: Vec<TabletopFrame> = (0..3)
            .flat_map(|seed| (0..2).map(move |i| generate_tabletop(&dense(seed), i)))
            .collect();
        frames.extend((0..3).flat_map(|seed| {
            let cfg = TabletopConfig {
                features: Features::ALL,
                ..dense(seed)
            };
            (0..2).map(move |i| generate_tabletop(&cfg, i))
        }));
        frames
    }

    #[test]
    fn dense_features_draw_assemblies_upside_down_and_lying_solids() {
        let frames = dense_frames();
        let (old, new) = frames.split_at(6);
        let count = |fs: &[TabletopFrame], pick: &dyn Fn(&Solid) -> bool| {
            fs.iter()
                .flat_map(|f| &f.objects)
                .filter(|o| pick(&o.solid))
                .count()
        };
        let assembly = |s: &Solid| {
            matches!(
                s,
                Solid::Posed {
                    shape: Shape::Assembly { .. },
                    ..
                }
            )
        };
        let down = |s: &Solid| matches!(s, Solid::Posed { axes, .. } if axes[2][2] < -0.99);
        assert_eq!(count(old, &assembly), 0);
        assert_eq!(count(old, &down), 0);
        assert!(count(new, &assembly) > 10, "assemblies");
        assert!(count(new, &down) > 0, "upside down");
        // The features change the frames of the same seed.
        assert_ne!(old[0].mask, new[0].mask);
    }

    /// A dense 320×240 frame with sensor model `sensor`, and the same frame without noise.
    fn sensed(sensor: Sensor, seed: u64, index: usize) -> (TabletopFrame, TabletopFrame) {
        let cfg = TabletopConfig {
            noise: true,
            sensor,
            features: Features::ALL,
            ..dense(seed)
        };
        let clean = TabletopConfig {
            noise: false,
            ..cfg.clone()
        };
        (
            generate_tabletop(&cfg, index),
            generate_tabletop(&clean, index),
        )
    }

    #[test]
    fn sensor_models_are_deterministic_and_keep_the_geometry() {
        for sensor in Sensor::ALL {
            let (a, c) = sensed(sensor, 4, 0);
            let (b, _) = sensed(sensor, 4, 0);
            assert_eq!(a, b, "{sensor:?} not deterministic");
            assert_eq!(a.mask, c.mask);
            assert_eq!(a.objects, c.objects);
            assert_ne!(a.depth.data, c.depth.data, "{sensor:?} adds no noise");
        }
        // Each model changes the depth differently.
        let d: Vec<Vec<f32>> = [Sensor::Basic, Sensor::Kinect, Sensor::Stereo, Sensor::Tof]
            .into_iter()
            .map(|s| sensed(s, 4, 0).0.depth.data)
            .collect();
        for i in 0..4 {
            for j in 0..i {
                assert_ne!(d[i], d[j]);
            }
        }
    }

    #[test]
    fn kinect_depth_lies_on_the_disparity_grid_with_z_squared_noise() {
        let (f, c) = sensed(Sensor::Kinect, 5, 1);
        let (mut n, mut holes, mut sq) = (0usize, 0usize, 0.0f64);
        for (z, zc) in f.depth.data.iter().zip(&c.depth.data) {
            if *z == 0.0 {
                holes += (*zc > 0.0) as usize;
                continue;
            }
            assert!(sensor::on_kinect_grid(*z, 0.01), "{z} off the grid");
            // Within noise and half a disparity step of the exact depth.
            let step = zc * zc / (sensor::KINECT_SUBPIXEL * 580.0 * 0.075);
            let s = TABLETOP_DEPTH_NOISE_K * zc * zc;
            assert!((z - zc).abs() < 6.0 * s + step, "{z} vs {zc}");
            sq += (((z - zc) / zc / zc) as f64).powi(2);
            n += 1;
        }
        assert!(holes > 0 && holes * 50 < n);
        // The grid is not trivially satisfied: exact depths mostly lie off it.
        let off = c
            .depth
            .data
            .iter()
            .filter(|z| **z > 0.0 && !sensor::on_kinect_grid(**z, 0.01));
        assert!(off.count() * 2 > n);
        // Error per z²: the noise's 0.0015 and the quantisation's uniform step / √12.
        let rms = (sq / n as f64).sqrt();
        let expect = (0.0015f64.powi(2) + (1.0 / (8.0 * 43.5f64)).powi(2) / 12.0).sqrt();
        assert!(
            (rms / expect - 1.0).abs() < 0.15,
            "rms {rms} expected {expect}"
        );
    }

    #[test]
    fn stereo_holes_only_on_low_texture_and_flying_pixels_only_at_depth_edges() {
        let (mut holes, mut flying, mut kept) = (0, 0, 0);
        for (seed, index) in [(6, 0), (7, 1)] {
            let (f, c) = sensed(Sensor::Stereo, seed, index);
            let (w, h) = (f.depth.width, f.depth.height);
            let exact = &c.depth.data;
            for (i, z) in f.depth.data.iter().enumerate() {
                let zc = exact[i];
                if zc == 0.0 {
                    continue;
                }
                let tex = sensor::texture(&c.gray.data, w, h, i);
                if *z == 0.0 {
                    assert!(tex < sensor::STEREO_TEXTURE_MIN, "a hole at texture {tex}");
                    holes += 1;
                    continue;
                }
                assert!(tex >= sensor::STEREO_TEXTURE_MIN);
                kept += 1;
                if (z - zc).abs() > 6.0 * sensor::STEREO_NOISE_K * zc * zc + 1e-3 {
                    assert!(
                        sensor::depth_edge(exact, w, h, i).is_some(),
                        "{z} vs {zc} away from an edge"
                    );
                    flying += 1;
                }
            }
        }
        assert!(holes > 100 && kept > holes, "holes {holes}, kept {kept}");
        assert!(flying > 20, "flying {flying}");
    }

    #[test]
    fn tof_reads_long_near_concave_corners_only() {
        let (mut near, mut far) = ((0.0f64, 0usize), (0.0f64, 0usize));
        for (seed, index) in [(8, 0), (9, 1)] {
            let (f, c) = sensed(Sensor::Tof, seed, index);
            let on_table: Vec<&Solid> = f
                .objects
                .iter()
                .filter(|o| o.support == Support::Table)
                .map(|o| &o.solid)
                .collect();
            for (i, s) in c.surface.iter().enumerate() {
                if *s != Surface::Table || f.depth.data[i] == 0.0 {
                    continue;
                }
                let q = f.coords.to_table(point(&c, i));
                let d = on_table
                    .iter()
                    .map(|o| o.signed_distance(q).max(0.0))
                    .fold(f32::INFINITY, f32::min);
                let e = (f.depth.data[i] - c.depth.data[i]) as f64;
                if d < 0.005 {
                    near = (near.0 + e, near.1 + 1);
                } else if d > 0.2 {
                    far = (far.0 + e, far.1 + 1);
                }
            }
        }
        let (near_mean, far_mean) = (near.0 / near.1 as f64, far.0 / far.1 as f64);
        assert!(near.1 > 50 && far.1 > 1000, "{near:?} {far:?}");
        assert!(near_mean > 0.010, "near a corner: {near_mean}");
        assert!(far_mean.abs() < 3e-4, "away from corners: {far_mean}");
    }

    #[test]
    fn validate_names_the_field_of_an_empty_or_inverted_range() {
        let ok = TabletopConfig::default();
        assert_eq!(ok.validate(), Ok(()));
        let inverted = TabletopConfig {
            fx_range: Some((1050.0, 260.0)),
            ..ok.clone()
        };
        let e = inverted.validate().unwrap_err();
        assert!(
            matches!(
                e,
                ConfigError::Inverted {
                    field: "fx_range",
                    ..
                }
            ),
            "{e:?}"
        );
        assert!(e.to_string().starts_with("fx_range: inverted"), "{e}");
        let empty = TabletopConfig {
            pitch_range: Some((95.0, 120.0)),
            ..ok.clone()
        };
        let e = empty.validate().unwrap_err();
        assert!(
            matches!(
                e,
                ConfigError::Empty {
                    field: "pitch_range",
                    ..
                }
            ),
            "{e:?}"
        );
        assert!(e.to_string().contains("pitch_range: empty"), "{e}");
        let nan = TabletopConfig {
            distance_range: Some((f32::NAN, 1.0)),
            ..ok.clone()
        };
        assert!(matches!(
            nan.validate(),
            Err(ConfigError::Empty {
                field: "distance_range",
                ..
            })
        ));
        let reaching = TabletopConfig {
            distance_range: Some((0.0, 1.0)),
            ..ok.clone()
        };
        assert!(matches!(
            reaching.validate(),
            Err(ConfigError::OutOfBounds {
                field: "distance_range",
                ..
            })
        ));
        let small = TabletopConfig { width: 10, ..ok };
        assert!(matches!(
            small.validate(),
            Err(ConfigError::Value { field: "width", .. })
        ));
    }

    #[test]
    fn dense_frames_are_deterministic_with_10_to_25_objects_and_drawn_cameras() {
        let frames = dense_frames();
        assert_eq!(frames[1], generate_tabletop(&dense(0), 1));
        assert_ne!(frames[0].mask, frames[1].mask);
        assert_ne!(frames[0].mask, frames[2].mask, "another seed");
        let mut classes = std::collections::BTreeSet::new();
        let mut kinds = std::collections::BTreeSet::new();
        for f in &frames {
            let n = f.objects.len();
            assert!((10..=25).contains(&n), "{}: {n} objects", f.name);
            // fx = fy drawn in 260–1050 px at 640 px (here scaled by 1/2).
            let fx = 2.0 * f.camera.fx;
            assert!((260.0..=1050.0).contains(&fx), "fx {fx}");
            assert!((f.camera.fx - f.camera.fy).abs() < 1e-4);
            let pitch = f.coords.pitch_deg;
            assert!((20.0..=80.0).contains(&pitch), "pitch {pitch}");
            let distance = f.coords.camera_height / pitch.to_radians().sin();
            assert!((0.4..=2.0).contains(&distance), "distance {distance}");
            classes.extend(f.objects.iter().map(|o| o.class.name()));
            kinds.extend(f.relations.iter().map(|r| format!("{:?}", r.kind)));
            for r in &f.relations {
                assert!(r.a < n && r.b < n && r.a != r.b);
            }
        }
        assert_eq!(classes.len(), 7, "every shipped class: {classes:?}");
        for k in ["Stacked", "Leaning", "CylinderAgainstBox", "Touching"] {
            assert!(kinds.contains(k), "{k} in {kinds:?}");
        }
    }

    #[test]
    fn dense_masks_are_disjoint_match_the_annotations_and_lie_on_their_solids() {
        for f in dense_frames() {
            let w = f.depth.width;
            let min_area = (80 * w * f.depth.height / (640 * 480)).max(12) as u32;
            let m = f.mask.as_raw();
            for (k, o) in f.objects.iter().enumerate() {
                assert_eq!(o.mask_value as usize, k + 2);
                let px: Vec<usize> = (0..m.len()).filter(|i| m[*i] == o.mask_value).collect();
                assert_eq!(px.len() as u32, o.area);
                assert!(o.area >= min_area, "{} object {k}: {}", f.name, o.area);
                let xs = px.iter().map(|i| (i % w) as f32);
                let ys = px.iter().map(|i| (i / w) as f32);
                let bb = BBox::new(
                    xs.clone().fold(f32::MAX, f32::min),
                    ys.clone().fold(f32::MAX, f32::min),
                    xs.fold(0.0, f32::max) + 1.0,
                    ys.fold(0.0, f32::max) + 1.0,
                );
                assert_eq!(o.bbox, bb);
                // The 3D ground truth: centroid in the camera frame, height of the top.
                assert_eq!(o.centroid_m, f.coords.to_camera(o.solid.centroid()));
                assert!((o.top_height_m - o.solid.top()).abs() < 1e-6);
                assert!(o.solid.base() > -1e-5);
                if let Support::Object(s) = o.support {
                    let lower = &f.objects[s];
                    assert!((o.solid.base() - lower.top_height_m).abs() < 1e-5);
                }
                for i in px {
                    let q = f.coords.to_table(point(&f, i));
                    let d = o.solid.surface_distance(q);
                    let z = f.depth.data[i];
                    assert!(d < 1e-5 + 2e-5 * z, "{} px {i}: {d} off its solid", f.name);
                }
            }
            let total: u32 = f.objects.iter().map(|o| o.area).sum();
            assert_eq!(total as usize, m.iter().filter(|v| **v != 0).count());
        }
    }

    #[test]
    fn dense_solids_do_not_interpenetrate_and_leaners_tilt_10_to_30_degrees() {
        let mut rng = Rng::new(7);
        for f in dense_frames() {
            for (k, o) in f.objects.iter().enumerate() {
                // Points inside its material (at least 0.5 mm deep) are outside every other.
                let c = o.solid.centroid();
                let e = o.solid.extent();
                let r = 0.5 * dot(e, e).sqrt();
                let mut inside = 0;
                for _ in 0..4000 {
                    let p = [0, 1, 2].map(|j| c[j] + rng.range(-r, r));
                    if o.solid.signed_distance(p) > -5e-4 {
                        continue;
                    }
                    inside += 1;
                    for (j, other) in f.objects.iter().enumerate() {
                        let d = other.solid.signed_distance(p);
                        assert!(j == k || d > 0.0, "{}: {k} inside {j} ({d})", f.name);
                    }
                    assert!(p[2] > 0.0, "below the table");
                }
                assert!(inside > 0, "{}: no point inside {k}", f.name);
            }
            for rel in f
                .relations
                .iter()
                .filter(|r| r.kind == RelationKind::Leaning)
            {
                let Solid::Posed { axes, .. } = f.objects[rel.b].solid else {
                    panic!("a leaner is posed");
                };
                let tilt = axes[2][2].acos().to_degrees();
                assert!((10.0 - 1e-3..=30.0 + 1e-3).contains(&tilt), "tilt {tilt}");
                assert_eq!(f.objects[rel.b].support, Support::Table);
                assert!(f.objects[rel.b].solid.base().abs() < 1e-5);
            }
        }
    }

    #[test]
    fn open_shapes_are_hollow_and_exact() {
        // A cup seen from straight above: the ray through the opening reaches the inner
        // bottom, one through the rim stops at the rim.
        let cup = Shape::Cup {
            radius: 0.05,
            height: 0.1,
            wall: 0.004,
        };
        let down = [0.0, 0.0, -1.0];
        let (t, n, _) = cup.intersect([0.0, 0.0, 1.0], down).unwrap();
        assert!((t - (1.0 - (-0.05 + 0.004))).abs() < 1e-6 && n[2] > 0.99);
        let (t, _, _) = cup.intersect([0.048, 0.0, 1.0], down).unwrap();
        assert!((t - 0.95).abs() < 1e-6);
        // From the side: the outer wall, then (through the opening at a grazing angle) not
        // the cavity.
        let (t, n, _) = cup.intersect([-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]).unwrap();
        assert!((t - 0.95).abs() < 1e-6 && n[0] < -0.99);
        assert!(cup.intersect([-1.0, 0.0, 0.06], [1.0, 0.0, 0.0]).is_none());
        // A bowl: the hit points lie on its surface, whatever the ray.
        let bowl = Shape::Bowl {
            bottom: 0.04,
            top: 0.09,
            height: 0.07,
            wall: 0.004,
        };
        let mut rng = Rng::new(3);
        let mut hits = 0;
        for _ in 0..2000 {
            let o = [rng.range(-0.5, 0.5), rng.range(-0.5, 0.5), 0.6];
            let tgt = [
                rng.range(-0.1, 0.1),
                rng.range(-0.1, 0.1),
                rng.range(-0.04, 0.04),
            ];
            let d = [0, 1, 2].map(|k| tgt[k] - o[k]);
            if let Some((t, _, _)) = bowl.intersect(o, d) {
                let p = [0, 1, 2].map(|k| o[k] + t * d[k]);
                assert!(bowl.signed_distance(p).abs() < 2e-6, "{p:?}");
                hits += 1;
            }
        }
        assert!(hits > 500);
    }

    #[test]
    fn sparse_layouts_draw_the_camera_as_before_unless_told() {
        let cfg = TabletopConfig::default();
        let f = generate_tabletop(&cfg, 3);
        assert_eq!(f.camera, cfg.camera());
        assert!((0.4..=0.7).contains(&f.coords.camera_height));
        let wide = TabletopConfig {
            width: 160,
            height: 120,
            fx_range: Some((300.0, 310.0)),
            distance_range: Some((1.0, 1.2)),
            pitch_range: Some((40.0, 41.0)),
            ..cfg
        };
        let f = generate_tabletop(&wide, 3);
        assert!((75.0..=77.5).contains(&f.camera.fx), "{}", f.camera.fx);
        let pitch = f.coords.pitch_deg;
        assert!((40.0..=41.0).contains(&pitch));
        let distance = f.coords.camera_height / pitch.to_radians().sin();
        assert!((1.0..=1.2).contains(&distance));
    }

    #[test]
    fn smaller_images_scale_the_camera_and_make_detector_frames() {
        let cfg = TabletopConfig {
            width: 320,
            height: 240,
            ..Default::default()
        };
        assert_eq!(cfg.camera(), Camera::kinect_default(320, 240));
        assert_eq!(
            TabletopConfig::default().camera(),
            Camera::kinect_default(640, 480)
        );
        let f = generate_tabletop(&cfg, 2);
        let fr = f.to_frame();
        assert_eq!((fr.gray.width, fr.gray.height), (320, 240));
        assert_eq!(fr.depth.as_ref().unwrap().width, 320);
        assert!(!f.objects.is_empty());
    }
}
