//! The dense clutter layout ([`super::Layout::Dense`]) and the solids it needs beyond the
//! upright cuboids and cylinders: open-top cylinders (mug, pot), open truncated cones (bowl),
//! boxes with rounded vertical edges (a rectangular tin) and tilted or lying solids, each a
//! [`Shape`] posed by a rotation ([`super::Solid::Posed`]).
//!
//! # Ray intersection
//! Every shape is a convex solid `A`, or a convex solid minus a convex cavity `A − B` (`B`
//! open through `A`'s top), or ([`Shape::Assembly`]) the union of such a body with up to four
//! convex parts outside the cavity (a pot's lid on the rim is outside the cavity proper; it
//! overlaps only the cavity's continuation above the rim, which opens it through the top, and
//! as the parts join the body after the cavity is taken out, the lid closes the pot), or
//! ([`Shape::RoundedBox`]) the union of two convex boxes with rounded vertical edges (body
//! and lid). The convex pieces are boxes and frusta of the local z axis (a cylinder is a
//! frustum with equal radii); a ray meets each in one interval, found in closed form (slabs;
//! the quadratic of the cone), so the entry into `A − B` is exact: `A`'s entry if it is not
//! inside `B`, else `B`'s exit if that comes before `A`'s exit; the entry into a union is the
//! nearest entry among its members (a rounded box is the union of two crossed boxes and four
//! corner cylinders). The signed distance of a union is the least of its members' (exact
//! outside, a bound inside), that of `A − B` is `max(d_A, −d_B)`, a lower bound on the
//! distance from outside, that of a rounded box exact (the rounded rectangle's, extruded):
//! the placement tests and the tests' sphere tracing rely on it never overstating the
//! distance. An upright rounded box's footprint is its bounding rectangle (conservative at
//! the corners).
//!
//! # Category ranges
//! Sizes in metres. The ranges are our choice, read off the sizes of common products as sold
//! (tableware, food packaging) to span a category, not its mosd-learn instances; none is
//! taken from a cited source. Session 15's (used with every feature off):
//! - mug: 7–10 cm across, 8–12 cm tall, 4 mm wall (issue 27's range; a coffee mug);
//! - bowl: 11–25 cm across, height/diameter 0.3–0.6, bottom 50–70 % of the rim's width,
//!   4 mm wall (issue 27; a cereal bowl to a serving bowl);
//! - can: 5.5–10 cm × 9–17 cm (issue 27; a slim drinks can to a food can);
//! - tin: 8–20 cm across, 3–10 cm tall (wide and low: a tin of sweets or polish);
//! - pot: 14–30 cm across, 10–20 cm tall, 3 mm wall (issue 27; a saucepan to a stock pot);
//! - tube: 2.5–5 cm across, 15–25 cm long (a tube of crisps, a poster tube);
//! - box: three sides in 4–30 cm, standing on its smallest face or lying on its largest.
//!
//! The features of [`Features`], each drawn only when on:
//! - `handles`: a mug's C-shaped handle (two arms and an outer bar, 7–12 mm thick, 8–16 mm
//!   wide, reaching 2–3.5 cm out from the wall, from 1–2 cm below the rim to 1.5–2.5 cm above
//!   the bottom: a finger loop); a pot's two side lugs (60 %: 2–4 cm out, 4–8 cm wide) or one
//!   long handle (12–20 cm out, 2–3 cm wide: a saucepan's), 8–15 mm thick, 1–3 cm below the
//!   rim;
//! - `feet`: a bowl's foot ring, 5–12 mm tall, 70–95 % of the bottom's radius (the footring
//!   of ceramic bowls);
//! - `lids`: a tin's lid 1–3 mm wider than the tin and 6–15 mm tall (at most a third of the
//!   tin: a push-on lid). Since session 21 also 35 % of the tins drawn as a rectangular tin
//!   (issue 27: "a wide, low, lidded cylinder or rounded box"): a box with rounded vertical
//!   edges 9–22 cm long, 55–90 % as wide, 2.5–9 cm tall (at most 80 % of its width), the edges
//!   rounded to 10–30 % of its width (at least 5 mm), a lid 0.5–2 mm wider on every side and
//!   5–15 mm tall (at most a third of the tin), standing on its base (a mint tin of about
//!   9.5 × 6 × 2 cm, a sardine tin, a biscuit or tea tin up to about 22 × 15 × 9 cm); and 40 %
//!   of the pots with their lid on (a pot stored or on the hob with its lid, a lidded storage
//!   pot with a flange): a disc reaching 2–8 mm beyond the rim (a lid's steel band, a
//!   container's flange), flat (45 %, 8–20 mm tall: a steel or plastic lid) or a low dome (a
//!   frustum 15–40 mm tall, at most a fifth of the pot's width, its top 50–80 % of its base's
//!   radius: a glass lid's dome), resting on the rim, and on 70 % of the lids a knob 2.5–5 cm
//!   across and 1.5–3 cm tall; the pot keeps its handles. Whether a pot has a lid or a tin is
//!   rectangular, and their sizes, are drawn from a generator seeded by the solid's own drawn
//!   sizes, so the frame's own draws stay those of session 18 until a placement test decides
//!   otherwise for the changed solid (measured: reshuffling the draws alone moved
//!   leave-a-subset-out mAP by 0.03, docs/accuracy.md, session 21);
//! - `upside-down`: 30 % of the bowls and mugs not placed against another object are turned
//!   upside down (as they stand on a drying rack or a shelf);
//! - `products`: boxes in one of four product proportions: a packet (14–28 cm wide, 4–8 cm
//!   deep, 1.1–1.5 times as tall, at most 33 cm: cereal, crackers), a carton (a 6–10 cm base,
//!   1.6–2.6 times as tall: juice, tea), a flat box (15–33 × 10–22 × 4–12 cm: shoes, a board
//!   game) or a small box (6–14 cm, sides within 0.7–1.5 of each other); standing on its base
//!   (50 %), lying on its largest face (35 %) or on its side (15 %);
//! - `lying`: 25 % of the free cans and 20 % of the free mugs that are not upside down lie on
//!   their side (a mug's handle then points sideways, so it rests on its body).
//!
//! # Placement
//! A frame draws 10–25 objects ([`MIN_OBJECTS`], [`MAX_OBJECTS`]) on a round table patch
//! around the point where the optical axis meets the table (radius half the view width there,
//! 0.2–0.6 m). Each object is placed free on the patch, against an object standing on the
//! table (faces, or a round side, in contact), on a box's top face, or leaning on an object
//! standing on the table. A placement is kept only if it stays on the table and the patch, in
//! front of the camera with its centre in the image, and apart from every placed object (the
//! object it leans on excepted, which its construction keeps it apart from: the leaner's near
//! face passes through the supporter's top edge, or its top edge touches the supporter's
//! side); the test is exact for upright pairs (vertical intervals, then circle / rectangle
//! footprints) and conservative with a tilted or lying solid (oriented boxes, separating
//! axes). Objects whose visible area ends below the minimum, and what stands or leans on
//! them, are removed; a frame with fewer than 10 left is redrawn (a bounded number of times,
//! then the fullest is kept).

use super::{dot, instance_value, Entry, Hit, Relation, RelationKind, Scene, Solid, Support};
use crate::geometry::Camera;
use crate::synth::{Rng, SynthClass};

/// The dense layout's default focal length range, pixels at 640 px width.
pub const FX_RANGE: (f32, f32) = (260.0, 1050.0);
/// The dense layout's default camera distance range (optical axis to the table), metres.
pub const DISTANCE_RANGE: (f32, f32) = (0.4, 2.0);
/// The dense layout's default pitch range, degrees below the horizontal.
pub const PITCH_RANGE: (f32, f32) = (20.0, 80.0);
/// Fewest objects of a dense frame (unless every redraw fell short).
pub const MIN_OBJECTS: usize = 10;
/// Most objects of a dense frame.
pub const MAX_OBJECTS: usize = 25;

/// Contact tolerance of the placement tests, metres: solids may touch, not interpenetrate.
const EPS: f32 = 1e-4;

/// A shape in its own frame: centred on the origin, its axis along local z. Sizes in metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// A cuboid: sides along local x, y, z.
    Cuboid {
        /// `[x, y, z]` sides.
        size: [f32; 3],
    },
    /// A closed cylinder.
    Cylinder {
        /// Radius.
        radius: f32,
        /// Length along the axis.
        height: f32,
    },
    /// An open-top cylinder (mug, pot): a side wall and a bottom `wall` thick.
    Cup {
        /// Outer radius.
        radius: f32,
        /// Outer height.
        height: f32,
        /// Wall and bottom thickness.
        wall: f32,
    },
    /// An open-top truncated cone widening upwards (bowl): a side wall `wall` thick
    /// (horizontally) and a bottom `wall` thick.
    Bowl {
        /// Outer radius at the bottom.
        bottom: f32,
        /// Outer radius at the rim.
        top: f32,
        /// Outer height.
        height: f32,
        /// Wall and bottom thickness.
        wall: f32,
    },
    /// A round body with convex parts attached (a mug's handle, a bowl's foot, a tin's lid,
    /// a pot's handles and lid): the union of the body, `outer` minus `cavity` (open through
    /// the top), and every part. Built by [`Shape::assembly`], which centres it along local z.
    Assembly {
        /// The body's convex outside.
        outer: Disc,
        /// The convex cavity taken out of the body (a cup's, a bowl's), if open.
        cavity: Option<Disc>,
        /// The parts, each a convex piece outside the cavity below the rim (a lid on the rim
        /// covers the cavity's opening).
        parts: [Option<Part>; 4],
    },
    /// A low box with rounded vertical edges and a lid on top (a rectangular tin): the union
    /// of the body and the lid, each a convex rounded box.
    RoundedBox {
        /// `[x, y, z]` sides of the whole (the lid's, which reaches `lip` beyond the body).
        size: [f32; 3],
        /// Radius of the body's rounded vertical edges (the lid's is `corner + lip`).
        corner: f32,
        /// The lid's height (0: no lid).
        lid: f32,
        /// How far the lid reaches beyond the body on every side.
        lip: f32,
    },
}

/// A convex box with rounded vertical edges, centred on `(0, 0, cz)` of its shape's frame.
#[derive(Clone, Copy, Debug)]
struct RoundPrism {
    cz: f32,
    /// Half sides along local x, y, z.
    half: [f32; 3],
    /// Radius of the vertical edges (below both horizontal half sides).
    corner: f32,
}

impl RoundPrism {
    /// Exact signed distance: the rounded rectangle's in the horizontal, extruded along z.
    fn signed_distance(&self, p: [f32; 3]) -> f32 {
        let [hx, hy, hz] = self.half;
        let c = self.corner;
        let q = [p[0].abs() - (hx - c), p[1].abs() - (hy - c)];
        let flat = q[0].max(0.0).hypot(q[1].max(0.0)) + q[0].max(q[1]).min(0.0) - c;
        let w = [flat, (p[2] - self.cz).abs() - hz];
        w[0].max(0.0).hypot(w[1].max(0.0)) + w[0].max(w[1]).min(0.0)
    }

    /// Entry of the ray `o + t·d` (`t > 0`): it is the union of two crossed boxes and the
    /// four corner cylinders, so its entry is the nearest of theirs.
    fn entry(&self, o: [f32; 3], d: [f32; 3]) -> Option<(f32, [f32; 3], [f32; 2])> {
        let [hx, hy, hz] = self.half;
        let c = self.corner;
        let lo = [o[0], o[1], o[2] - self.cz];
        let boxes = [[hx, hy - c, hz], [hx - c, hy, hz]]
            .map(|h| super::box_entry(lo, d, h.map(|v| 2.0 * v)));
        let post = Frustum {
            z0: -hz as f64,
            z1: hz as f64,
            r0: c as f64,
            r1: c as f64,
        };
        let d64 = d.map(|v| v as f64);
        let posts = [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)].map(|(sx, sy)| {
            let oc = [lo[0] - sx * (hx - c), lo[1] - sy * (hy - c), lo[2]].map(|v| v as f64);
            let s = post.span(oc, d64)?;
            (s.t0 > 1e-6).then(|| round_hit(oc, d64, s.t0, s.n0, post.z0))
        });
        boxes
            .into_iter()
            .chain(posts)
            .flatten()
            .min_by(|x, y| x.0.total_cmp(&y.0))
    }
}

/// A solid frustum of the local z axis, in metres: radius `r0` at `z0`, `r1` at `z1`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Disc {
    /// Bottom height.
    pub z0: f32,
    /// Top height (above `z0`).
    pub z1: f32,
    /// Radius at `z0`.
    pub r0: f32,
    /// Radius at `z1`.
    pub r1: f32,
}

/// A convex part of a [`Shape::Assembly`], in the shape's frame, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Part {
    /// A box along the local axes.
    Block {
        /// Its centre.
        center: [f32; 3],
        /// Half sides along local x, y, z.
        half: [f32; 3],
    },
    /// A frustum of the local z axis (a foot, a lid).
    Disc(Disc),
}

impl Disc {
    fn frustum(&self) -> Frustum {
        Frustum {
            z0: self.z0 as f64,
            z1: self.z1 as f64,
            r0: self.r0 as f64,
            r1: self.r1 as f64,
        }
    }

    fn shifted(self, dz: f32) -> Disc {
        Disc {
            z0: self.z0 + dz,
            z1: self.z1 + dz,
            ..self
        }
    }

    /// Half sides of its bounding box about the local origin.
    fn half(&self) -> [f32; 3] {
        let r = self.r0.max(self.r1);
        [r, r, self.z0.abs().max(self.z1.abs())]
    }
}

impl Part {
    fn shifted(self, dz: f32) -> Part {
        match self {
            Part::Block { center, half } => Part::Block {
                center: [center[0], center[1], center[2] + dz],
                half,
            },
            Part::Disc(d) => Part::Disc(d.shifted(dz)),
        }
    }

    /// Lowest and highest local z.
    fn z_range(&self) -> (f32, f32) {
        match *self {
            Part::Block { center, half } => (center[2] - half[2], center[2] + half[2]),
            Part::Disc(d) => (d.z0, d.z1),
        }
    }

    /// Half sides of its bounding box about the local origin.
    fn half(&self) -> [f32; 3] {
        match *self {
            Part::Block { center, half } => [0, 1, 2].map(|k| center[k].abs() + half[k]),
            Part::Disc(d) => d.half(),
        }
    }

    fn signed_distance(&self, p: [f64; 3]) -> f64 {
        match *self {
            Part::Block { center, half } => {
                let l = [0, 1, 2].map(|k| (p[k] - center[k] as f64) as f32);
                super::box_sdf(l, half) as f64
            }
            Part::Disc(d) => d.frustum().signed_distance(p),
        }
    }

    /// Entry of the local ray `o + t·d` into the part (`t > 0`).
    fn entry(&self, o: [f32; 3], d: [f32; 3]) -> Option<(f32, [f32; 3], [f32; 2])> {
        match *self {
            Part::Block { center, half } => {
                let lo = [0, 1, 2].map(|k| o[k] - center[k]);
                super::box_entry(lo, d, half.map(|h| 2.0 * h))
            }
            Part::Disc(disc) => {
                let f = disc.frustum();
                let (o64, d64) = (o.map(|v| v as f64), d.map(|v| v as f64));
                let s = f.span(o64, d64)?;
                (s.t0 > 1e-6).then(|| round_hit(o64, d64, s.t0, s.n0, f.z0))
            }
        }
    }
}

/// The hit at `t` of a round piece whose bottom is at `z0`: parameter, normal, surface
/// coordinates (the cap's `(x, y)`, else arc length and height).
fn round_hit(o: [f64; 3], d: [f64; 3], t: f64, n: [f64; 3], z0: f64) -> (f32, [f32; 3], [f32; 2]) {
    let p = [0, 1, 2].map(|j| o[j] + t * d[j]);
    let uv = if n[2].abs() > 0.99 {
        [p[0], p[1]]
    } else {
        let rho = (p[0] * p[0] + p[1] * p[1]).sqrt();
        [rho * p[1].atan2(p[0]), p[2] - z0]
    };
    (t as f32, n.map(|c| c as f32), uv.map(|c| c as f32))
}

/// A solid frustum of the local z axis: radius `r0` at `z0`, `r1` at `z1`, linear between.
#[derive(Clone, Copy, Debug)]
struct Frustum {
    z0: f64,
    z1: f64,
    r0: f64,
    r1: f64,
}

/// Where a ray is inside a convex piece: entry and exit parameters with outward normals.
#[derive(Clone, Copy, Debug)]
struct Span {
    t0: f64,
    n0: [f64; 3],
    t1: f64,
    n1: [f64; 3],
}

impl Frustum {
    fn slope(&self) -> f64 {
        (self.r1 - self.r0) / (self.z1 - self.z0)
    }

    fn radius_at(&self, z: f64) -> f64 {
        self.r0 + self.slope() * (z - self.z0)
    }

    /// Outward normal of the lateral surface at `p`.
    fn side_normal(&self, p: [f64; 3]) -> [f64; 3] {
        let rho = (p[0] * p[0] + p[1] * p[1]).sqrt().max(1e-12);
        let n = [p[0] / rho, p[1] / rho, -self.slope()];
        let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        n.map(|c| c / l)
    }

    /// The ray `o + t·d` inside the frustum, if it meets it.
    fn span(&self, o: [f64; 3], d: [f64; 3]) -> Option<Span> {
        let inf = f64::INFINITY;
        let (s0, n0, s1, n1) = if d[2].abs() < 1e-15 {
            if o[2] < self.z0 || o[2] > self.z1 {
                return None;
            }
            (-inf, [0.0; 3], inf, [0.0; 3])
        } else {
            let (ta, tb) = ((self.z0 - o[2]) / d[2], (self.z1 - o[2]) / d[2]);
            if ta < tb {
                (ta, [0.0, 0.0, -1.0], tb, [0.0, 0.0, 1.0])
            } else {
                (tb, [0.0, 0.0, 1.0], ta, [0.0, 0.0, -1.0])
            }
        };
        // x² + y² ≤ (c0 + c1·t)² along the ray: a t² + 2 b t + c ≤ 0.
        let k = self.slope();
        let (c0, c1) = (self.r0 + k * (o[2] - self.z0), k * d[2]);
        let a = d[0] * d[0] + d[1] * d[1] - c1 * c1;
        let b = o[0] * d[0] + o[1] * d[1] - c0 * c1;
        let c = o[0] * o[0] + o[1] * o[1] - c0 * c0;
        let mut pieces = [(inf, -inf); 2];
        if a.abs() < 1e-15 {
            if b.abs() < 1e-15 {
                if c <= 0.0 {
                    pieces[0] = (-inf, inf);
                }
            } else {
                let t = -c / (2.0 * b);
                pieces[0] = if b > 0.0 { (-inf, t) } else { (t, inf) };
            }
        } else {
            let disc = b * b - a * c;
            if a > 0.0 {
                if disc >= 0.0 {
                    let q = disc.sqrt();
                    pieces[0] = ((-b - q) / a, (-b + q) / a);
                }
            } else if disc < 0.0 {
                pieces[0] = (-inf, inf);
            } else {
                let q = disc.sqrt();
                pieces = [(-inf, (-b + q) / a), ((-b - q) / a, inf)];
            }
        }
        // Within the slab the radius is positive: the piece on the frustum's nappe.
        pieces.iter().find_map(|&(l0, l1)| {
            let (t0, t1) = (l0.max(s0), l1.min(s1));
            if t0 >= t1 || c0 + c1 * 0.5 * (t0 + t1) < 0.0 {
                return None;
            }
            let at = |t: f64| [0, 1, 2].map(|j| o[j] + t * d[j]);
            Some(Span {
                t0,
                n0: if l0 > s0 {
                    self.side_normal(at(t0))
                } else {
                    n0
                },
                t1,
                n1: if l1 < s1 {
                    self.side_normal(at(t1))
                } else {
                    n1
                },
            })
        })
    }

    /// Signed distance of local point `p` from the frustum's surface (exact: the distance to
    /// the nearest of its bottom, side and top edges in the `(ρ, z)` half-plane).
    fn signed_distance(&self, p: [f64; 3]) -> f64 {
        let rho = (p[0] * p[0] + p[1] * p[1]).sqrt();
        let z = p[2];
        let seg = |a: [f64; 2], b: [f64; 2]| {
            let (dx, dz) = (b[0] - a[0], b[1] - a[1]);
            let t = (((rho - a[0]) * dx + (z - a[1]) * dz) / (dx * dx + dz * dz)).clamp(0.0, 1.0);
            ((rho - a[0] - t * dx).powi(2) + (z - a[1] - t * dz).powi(2)).sqrt()
        };
        let (p0, p1) = ([self.r0, self.z0], [self.r1, self.z1]);
        let dist = seg([0.0, self.z0], p0)
            .min(seg(p0, p1))
            .min(seg(p1, [0.0, self.z1]));
        let inside = z >= self.z0 && z <= self.z1 && rho <= self.radius_at(z);
        if inside {
            -dist
        } else {
            dist
        }
    }
}

impl Shape {
    /// Half sizes of its bounding box along local x, y, z.
    pub fn half(&self) -> [f32; 3] {
        match *self {
            Shape::Cuboid { size } | Shape::RoundedBox { size, .. } => size.map(|s| 0.5 * s),
            Shape::Cylinder { radius, height } | Shape::Cup { radius, height, .. } => {
                [radius, radius, 0.5 * height]
            }
            Shape::Bowl {
                bottom,
                top,
                height,
                ..
            } => {
                let r = bottom.max(top);
                [r, r, 0.5 * height]
            }
            Shape::Assembly { outer, parts, .. } => {
                parts.iter().flatten().fold(outer.half(), |h, p| {
                    let q = p.half();
                    [0, 1, 2].map(|k| h[k].max(q[k]))
                })
            }
        }
    }

    /// A round body (`Cylinder`, `Cup` or `Bowl`, standing on `z = 0` and `parts` placed
    /// in that frame) with its parts, centred along local z so that its bounding box is
    /// symmetric there; `None` for a cuboid.
    pub fn assembly(body: Shape, base_parts: &[Part]) -> Option<Shape> {
        let (a, b) = body.pieces()?;
        let h = body.half()[2];
        let disc = |f: Frustum| Disc {
            z0: f.z0 as f32 + h,
            z1: f.z1 as f32 + h,
            r0: f.r0 as f32,
            r1: f.r1 as f32,
        };
        let (outer, cavity) = (disc(a), b.map(disc));
        let (lo, hi) = base_parts
            .iter()
            .map(Part::z_range)
            .fold((outer.z0, outer.z1), |(l, u), (a, b)| (l.min(a), u.max(b)));
        let dz = -0.5 * (lo + hi);
        assert!(base_parts.len() <= 4, "an assembly has at most four parts");
        let mut parts = [None; 4];
        for (slot, p) in parts.iter_mut().zip(base_parts) {
            *slot = Some(p.shifted(dz));
        }
        Some(Shape::Assembly {
            outer: outer.shifted(dz),
            cavity: cavity.map(|c| c.shifted(dz)),
            parts,
        })
    }

    /// Its parts (an assembly's).
    fn parts(&self) -> &[Option<Part>] {
        match self {
            Shape::Assembly { parts, .. } => parts,
            _ => &[],
        }
    }

    /// Whether an object may lean on it standing upright: its side is straight up to its
    /// top edge, the widest part (a cylinder, a cup, a lidded tin; not a bowl or a handle).
    fn leanable(&self) -> bool {
        match self {
            Shape::Cylinder { .. } | Shape::Cup { .. } => true,
            Shape::Assembly { outer, parts, .. } => {
                outer.r0 == outer.r1
                    && parts
                        .iter()
                        .flatten()
                        .all(|p| matches!(p, Part::Disc(d) if d.z0 > 0.0 && d.r0 >= outer.r0))
            }
            _ => false,
        }
    }

    /// Whether its footprint, standing upright, is a disc.
    fn round(&self) -> bool {
        !matches!(self, Shape::Cuboid { .. } | Shape::RoundedBox { .. })
    }

    /// A rounded box's body and lid (if any).
    fn prisms(&self) -> Option<[Option<RoundPrism>; 2]> {
        let Shape::RoundedBox {
            size,
            corner,
            lid,
            lip,
        } = *self
        else {
            return None;
        };
        let [hx, hy, hz] = size.map(|s| 0.5 * s);
        // The body overlaps the lid by 1 mm (as a lidded round tin's does), so no gap shows.
        let top = if lid > 0.0 { hz - lid + 0.001 } else { hz };
        let body = RoundPrism {
            cz: 0.5 * (top - hz),
            half: [hx - lip, hy - lip, 0.5 * (top + hz)],
            corner,
        };
        let lid = (lid > 0.0).then_some(RoundPrism {
            cz: hz - 0.5 * lid,
            half: [hx, hy, 0.5 * lid],
            corner: corner + lip,
        });
        Some([Some(body), lid])
    }

    /// The convex solid and the convex cavity taken out of it (round shapes only).
    fn pieces(&self) -> Option<(Frustum, Option<Frustum>)> {
        let frustum = |z0: f32, z1: f32, r0: f32, r1: f32| Frustum {
            z0: z0 as f64,
            z1: z1 as f64,
            r0: r0 as f64,
            r1: r1 as f64,
        };
        match *self {
            Shape::Cuboid { .. } | Shape::RoundedBox { .. } => None,
            Shape::Cylinder { radius, height } => {
                let h = 0.5 * height;
                Some((frustum(-h, h, radius, radius), None))
            }
            Shape::Cup {
                radius,
                height,
                wall,
            } => {
                let h = 0.5 * height;
                let inner = radius - wall;
                Some((
                    frustum(-h, h, radius, radius),
                    Some(frustum(-h + wall, h + height, inner, inner)),
                ))
            }
            Shape::Bowl {
                bottom,
                top,
                height,
                wall,
            } => {
                let h = 0.5 * height;
                let k = (top - bottom) / height;
                Some((
                    frustum(-h, h, bottom, top),
                    // The inner cone, `wall` in from the outer one, carried on above the rim.
                    Some(frustum(
                        -h + wall,
                        h + height,
                        bottom - wall + k * wall,
                        top - wall + k * height,
                    )),
                ))
            }
            Shape::Assembly { outer, cavity, .. } => {
                Some((outer.frustum(), cavity.map(|c| c.frustum())))
            }
        }
    }

    /// Signed distance of local point `l` from the surface (negative inside the material).
    pub fn signed_distance(&self, l: [f32; 3]) -> f32 {
        if let Some(prisms) = self.prisms() {
            // A union: the nearer of body and lid.
            return prisms
                .iter()
                .flatten()
                .fold(f32::INFINITY, |s, p| s.min(p.signed_distance(l)));
        }
        let Some((a, b)) = self.pieces() else {
            return super::box_sdf(l, self.half());
        };
        let p = l.map(|v| v as f64);
        let sa = a.signed_distance(p);
        let s = match b {
            Some(b) => sa.max(-b.signed_distance(p)),
            None => sa,
        };
        // A union: the nearest of the pieces (exact outside, a bound inside).
        let s = self
            .parts()
            .iter()
            .flatten()
            .fold(s, |s, part| s.min(part.signed_distance(p)));
        s as f32
    }

    /// Nearest entry of the local ray `o + t·d` into the material: parameter, outward local
    /// normal and surface coordinates for texturing.
    pub(super) fn intersect(&self, o: [f32; 3], d: [f32; 3]) -> Option<(f32, [f32; 3], [f32; 2])> {
        if let Some(prisms) = self.prisms() {
            return prisms
                .iter()
                .flatten()
                .filter_map(|p| p.entry(o, d))
                .min_by(|x, y| x.0.total_cmp(&y.0));
        }
        let Some((a, b)) = self.pieces() else {
            let Shape::Cuboid { size } = *self else {
                unreachable!("only a cuboid has no frustum")
            };
            return super::box_entry(o, d, size);
        };
        let (o64, d64) = (o.map(|v| v as f64), d.map(|v| v as f64));
        let body = a.span(o64, d64).and_then(|sa| {
            let (t, n) = match b.and_then(|b| b.span(o64, d64)) {
                Some(sb) if sa.t0 >= sb.t0 && sa.t0 < sb.t1 => {
                    if sb.t1 >= sa.t1 {
                        return None;
                    }
                    (sb.t1, sb.n1.map(|c| -c))
                }
                _ => (sa.t0, sa.n0),
            };
            (t > 1e-6).then(|| round_hit(o64, d64, t, n, a.z0))
        });
        // A union of the body and the parts: the nearest entry among them (each part is
        // outside the cavity).
        self.parts()
            .iter()
            .flatten()
            .filter_map(|part| part.entry(o, d))
            .chain(body)
            .min_by(|x, y| x.0.total_cmp(&y.0))
    }
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalised(v: [f32; 3]) -> [f32; 3] {
    let l = dot(v, v).sqrt();
    v.map(|c| c / l)
}

/// The horizontal unit direction a posed solid faces: its axis's, or local x's when the axis
/// is vertical.
fn heading(axes: &[[f32; 3]; 3]) -> [f32; 2] {
    let [x, _, z] = axes;
    let h = if z[0].hypot(z[1]) > 1e-3 { z } else { x };
    let l = h[0].hypot(h[1]);
    [h[0] / l, h[1] / l]
}

/// Bounding box of a posed shape along its heading, across it and vertically (see
/// [`Solid::extent`]).
pub(super) fn posed_extent(shape: &Shape, axes: &[[f32; 3]; 3]) -> [f32; 3] {
    let half = shape.half();
    let [hx, hy] = heading(axes);
    let frame = [[hx, hy, 0.0], [-hy, hx, 0.0], [0.0, 0.0, 1.0]];
    frame.map(|f| 2.0 * (0..3).map(|j| dot(axes[j], f).abs() * half[j]).sum::<f32>())
}

/// Local axes of a shape upright and turned by `yaw` about the vertical.
fn upright_axes(yaw: f32) -> [[f32; 3]; 3] {
    let (s, c) = yaw.sin_cos();
    [[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]
}

/// A footprint on the table plane.
#[derive(Clone, Copy, Debug)]
enum Foot {
    Circle {
        c: [f32; 2],
        r: f32,
    },
    /// A rectangle: centre, unit local x, half sides along local x and y.
    Rect {
        c: [f32; 2],
        ex: [f32; 2],
        half: [f32; 2],
    },
}

/// The footprint of an upright solid (`None`: tilted or lying).
fn foot(s: &Solid) -> Option<Foot> {
    match *s {
        Solid::Cuboid {
            center, yaw, size, ..
        } => Some(Foot::Rect {
            c: center,
            ex: [yaw.cos(), yaw.sin()],
            half: [0.5 * size[0], 0.5 * size[1]],
        }),
        Solid::Cylinder { center, radius, .. } => Some(Foot::Circle {
            c: center,
            r: radius,
        }),
        Solid::Posed {
            shape,
            center,
            axes,
        } => {
            if axes[2][2] <= 1.0 - 1e-6 {
                return None;
            }
            let (c, half) = ([center[0], center[1]], shape.half());
            Some(match shape {
                Shape::RoundedBox { .. } => Foot::Rect {
                    c,
                    ex: heading(&axes),
                    half: [half[0], half[1]],
                },
                _ if shape.round() => Foot::Circle { c, r: half[0] },
                _ => return None,
            })
        }
    }
}

/// An oriented box: centre, unit axes, half sides.
#[derive(Clone, Copy, Debug)]
struct Obb {
    c: [f32; 3],
    axes: [[f32; 3]; 3],
    half: [f32; 3],
}

/// The oriented box around a solid; a round footprint's square is turned to `toward`.
fn obb(s: &Solid, toward: [f32; 2]) -> Obb {
    if let Solid::Posed {
        shape,
        center,
        axes,
    } = *s
    {
        if foot(s).is_none() {
            return Obb {
                c: center,
                axes,
                half: shape.half(),
            };
        }
    }
    let (ex, half) = match foot(s).expect("an upright solid") {
        Foot::Rect { ex, half, .. } => (ex, half),
        Foot::Circle { r, .. } => (toward, [r, r]),
    };
    let c = s.centroid();
    Obb {
        c,
        axes: upright_axes(ex[1].atan2(ex[0])),
        half: [half[0], half[1], c[2] - s.base()],
    }
}

/// Whether two oriented boxes are apart (at most `EPS` into each other), by separating axes.
fn obbs_apart(a: &Obb, b: &Obb) -> bool {
    let t = [0, 1, 2].map(|k| b.c[k] - a.c[k]);
    let mut axes: Vec<[f32; 3]> = a.axes.iter().chain(&b.axes).copied().collect();
    for u in &a.axes {
        for v in &b.axes {
            axes.push(cross(*u, *v));
        }
    }
    axes.iter().any(|l| {
        let n = dot(*l, *l);
        if n < 1e-8 {
            return false;
        }
        let l = l.map(|c| c / n.sqrt());
        let r = |o: &Obb| {
            (0..3)
                .map(|j| o.half[j] * dot(o.axes[j], l).abs())
                .sum::<f32>()
        };
        dot(t, l).abs() - r(a) - r(b) >= -EPS
    })
}

fn rect_frame(ex: [f32; 2]) -> [[f32; 2]; 2] {
    [ex, [-ex[1], ex[0]]]
}

/// A side of a rectangle footprint of unit local x `ex`, drawn: the local axis it faces along
/// (0: x, 1: y), its outward unit normal and the unit direction along it.
fn draw_side(rng: &mut Rng, ex: [f32; 2]) -> (usize, [f32; 2], [f32; 2]) {
    let side = rng.int(0, 3) as usize;
    let f = rect_frame(ex);
    let sign = if side.is_multiple_of(2) { 1.0 } else { -1.0 };
    (side / 2, f[side / 2].map(|v| sign * v), f[1 - side / 2])
}

/// Whether two footprints are apart (at most `EPS` into each other).
fn feet_apart(a: &Foot, b: &Foot) -> bool {
    let d2 = |p: [f32; 2], q: [f32; 2]| [p[0] - q[0], p[1] - q[1]];
    let dot2 = |p: [f32; 2], q: [f32; 2]| p[0] * q[0] + p[1] * q[1];
    match (*a, *b) {
        (Foot::Circle { c: ca, r: ra }, Foot::Circle { c: cb, r: rb }) => {
            dot2(d2(ca, cb), d2(ca, cb)).sqrt() >= ra + rb - EPS
        }
        (Foot::Circle { c, r }, Foot::Rect { c: rc, ex, half })
        | (Foot::Rect { c: rc, ex, half }, Foot::Circle { c, r }) => {
            let q = d2(c, rc);
            let f = rect_frame(ex);
            let out = [0, 1].map(|k| (dot2(q, f[k]).abs() - half[k]).max(0.0));
            out[0].hypot(out[1]) >= r - EPS
        }
        (
            Foot::Rect {
                c: ca,
                ex: ea,
                half: ha,
            },
            Foot::Rect {
                c: cb,
                ex: eb,
                half: hb,
            },
        ) => {
            let (fa, fb) = (rect_frame(ea), rect_frame(eb));
            let t = d2(cb, ca);
            fa.iter().chain(&fb).any(|l| {
                let r = |f: &[[f32; 2]; 2], h: [f32; 2]| {
                    h[0] * dot2(f[0], *l).abs() + h[1] * dot2(f[1], *l).abs()
                };
                dot2(t, *l).abs() - r(&fa, ha) - r(&fb, hb) >= -EPS
            })
        }
    }
}

/// Whether solids `a` and `b` are apart: exact for upright pairs, conservative otherwise.
pub(super) fn apart(a: &Solid, b: &Solid) -> bool {
    if a.top().min(b.top()) - a.base().max(b.base()) <= EPS {
        return true;
    }
    match (foot(a), foot(b)) {
        (Some(fa), Some(fb)) => feet_apart(&fa, &fb),
        _ => {
            let toward = |s: &Solid| match *s {
                Solid::Posed { axes, .. } => {
                    let [x, y] = heading(&axes);
                    [-y, x]
                }
                _ => [1.0, 0.0],
            };
            obbs_apart(&obb(a, toward(b)), &obb(b, toward(a)))
        }
    }
}

/// The corners of a solid's footprint rectangle (a round footprint's bounding square).
fn foot_corners(s: &Solid) -> [[f32; 2]; 4] {
    let (c, ex, half) = match foot(s) {
        Some(Foot::Rect { c, ex, half }) => (c, ex, half),
        Some(Foot::Circle { c, r }) => (c, [1.0, 0.0], [r, r]),
        None => {
            let Solid::Posed { axes, .. } = *s else {
                unreachable!("cuboids and cylinders have a footprint")
            };
            let e = s.extent();
            (s.center(), heading(&axes), [0.5 * e[0], 0.5 * e[1]])
        }
    };
    let f = rect_frame(ex);
    [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)].map(|(u, v): (f32, f32)| {
        [0, 1].map(|k| c[k] + u * half[0] * f[0][k] + v * half[1] * f[1][k])
    })
}

/// The table patch a dense frame's objects stand on.
#[derive(Clone, Copy, Debug)]
pub(super) struct Patch {
    /// Centre `[a, b]`: where the optical axis meets the table.
    pub center: [f32; 2],
    /// Radius, metres.
    pub radius: f32,
}

impl Patch {
    /// The patch of a camera `cam_h` above the table, pitched by `pitch_deg`, `width` pixels wide.
    pub fn new(cam: &Camera, width: u32, cam_h: f32, pitch_deg: f32) -> Patch {
        let p = pitch_deg.to_radians();
        let distance = cam_h / p.sin();
        Patch {
            center: [0.0, cam_h / p.tan()],
            radius: (0.5 * distance * width as f32 / cam.fx).clamp(0.2, 0.6),
        }
    }
}

/// The category solids and poses a dense frame may draw beyond session 15's (see the module
/// docs for their ranges). All off: the frames session 15 drew, draw for draw.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub struct Features {
    /// A mug's C-shaped handle; a pot's two side handles or one long handle.
    pub handles: bool,
    /// A bowl's foot ring.
    pub feet: bool,
    /// A tin's lid, a little wider than the tin; rectangular tins (rounded boxes, lidded);
    /// pots with their lid on.
    pub lids: bool,
    /// Bowls and mugs turned upside down.
    pub upside_down: bool,
    /// Boxes in product proportions (packet, carton, flat box, small box), standing or lying.
    pub products: bool,
    /// Cans and mugs lying on their side.
    pub lying: bool,
}

impl Features {
    /// Every feature.
    pub const ALL: Features = Features {
        handles: true,
        feet: true,
        lids: true,
        upside_down: true,
        products: true,
        lying: true,
    };

    /// The names on the command line, in order.
    pub const NAMES: [&'static str; 6] = [
        "handles",
        "feet",
        "lids",
        "upside-down",
        "products",
        "lying",
    ];

    /// The feature of that name, as a mutable flag.
    pub fn flag(&mut self, name: &str) -> Option<&mut bool> {
        Some(match name {
            "handles" => &mut self.handles,
            "feet" => &mut self.feet,
            "lids" => &mut self.lids,
            "upside-down" => &mut self.upside_down,
            "products" => &mut self.products,
            "lying" => &mut self.lying,
            _ => return None,
        })
    }

    /// The names of the features on, comma-separated (`none` if none).
    pub fn names(&self) -> String {
        let mut f = *self;
        let on: Vec<&str> = Features::NAMES
            .into_iter()
            .filter(|n| *f.flag(n).expect("a feature name"))
            .collect();
        if on.is_empty() {
            "none".into()
        } else {
            on.join(",")
        }
    }
}

/// Local axes of a solid lying on its side: the axis horizontal along `yaw`, local x
/// horizontal, local y up.
fn lying_axes(yaw: f32) -> [[f32; 3]; 3] {
    let (s, c) = yaw.sin_cos();
    [[-s, c, 0.0], [0.0, 0.0, 1.0], [c, s, 0.0]]
}

/// Local axes of a solid turned upside down and by `yaw` about the vertical.
fn upside_down_axes(yaw: f32) -> [[f32; 3]; 3] {
    let (s, c) = yaw.sin_cos();
    [[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]]
}

/// A mug's C-shaped handle on local +x of a body of outer radius `r`, `wall` thick and
/// `h` tall standing on `z = 0`: two arms from inside the wall (outside the cavity) and an
/// outer bar, each a box.
fn mug_handle(rng: &mut Rng, r: f32, wall: f32, h: f32) -> [Part; 3] {
    let reach = rng.range(0.02, 0.035);
    let thick = rng.range(0.007, 0.012);
    let width = 0.5 * rng.range(0.008, 0.016);
    let (z_top, z_bot) = (h - rng.range(0.01, 0.02), rng.range(0.015, 0.025));
    let x0 = r - 0.5 * wall;
    let arm = |z: f32| Part::Block {
        center: [0.5 * (x0 + r + reach), 0.0, z],
        half: [0.5 * (r + reach - x0), width, 0.5 * thick],
    };
    let bar = Part::Block {
        center: [r + reach - 0.5 * thick, 0.0, 0.5 * (z_top + z_bot)],
        half: [0.5 * thick, width, 0.5 * (z_top - z_bot + thick)],
    };
    [arm(z_top - 0.5 * thick), arm(z_bot + 0.5 * thick), bar]
}

/// A pot's handles on a body of outer radius `r`, `h` tall: two side lugs, or one long
/// handle along local +x, each a box at the rim from just inside the wall.
fn pot_handles(rng: &mut Rng, r: f32, wall: f32, h: f32) -> Vec<Part> {
    let thick = rng.range(0.008, 0.015);
    let z = h - rng.range(0.01, 0.03);
    let x0 = r - 0.5 * wall;
    let block = |sign: f32, reach: f32, width: f32| Part::Block {
        center: [sign * 0.5 * (x0 + r + reach), 0.0, z],
        half: [0.5 * (r + reach - x0), 0.5 * width, 0.5 * thick],
    };
    if rng.chance(0.6) {
        let (reach, width) = (rng.range(0.02, 0.04), rng.range(0.04, 0.08));
        vec![block(1.0, reach, width), block(-1.0, reach, width)]
    } else {
        vec![block(1.0, rng.range(0.12, 0.20), rng.range(0.02, 0.03))]
    }
}

/// Fraction of the pots drawn with a lid on (with `lids`).
const LIDDED_POTS: f32 = 0.4;
/// Fraction of the tins drawn as a rounded box (with `lids`).
const ROUNDED_TINS: f32 = 0.35;

/// The generator of a solid's optional form (a pot's lid, a rectangular tin), seeded by its
/// two drawn sizes `a`, `b` and `salt`: deterministic by the frame's seed, and the frame's own
/// draws stay those without the form, so that turning it on changes the frames no more than
/// the solids themselves do.
fn own_rng(salt: u64, a: f32, b: f32) -> Rng {
    Rng::new(salt ^ (u64::from(a.to_bits()) << 32 | u64::from(b.to_bits())))
}

/// A pot's lid on the rim of a body of outer radius `r` whose rim is at `h` (standing on
/// `z = 0`): a disc reaching 2–8 mm beyond the rim, flat (45 %, 8–20 mm tall) or a low dome
/// (a frustum 15–40 mm tall, at most a fifth of the pot's width, its top 50–80 % of its
/// base's radius), from 1 mm below the rim so it covers the cavity; on 70 % a knob 2.5–5 cm
/// across and 1.5–3 cm tall on top.
fn pot_lid(rng: &mut Rng, r: f32, h: f32) -> Vec<Part> {
    let r0 = r + rng.range(0.002, 0.008);
    let (tall, r1) = if rng.chance(0.45) {
        (rng.range(0.008, 0.020), r0)
    } else {
        (
            rng.range(0.015, 0.040).min(0.4 * r),
            r0 * rng.range(0.5, 0.8),
        )
    };
    let top = h + tall;
    let mut parts = vec![Part::Disc(Disc {
        z0: h - 0.001,
        z1: top,
        r0,
        r1,
    })];
    if rng.chance(0.7) {
        let (rk, hk) = (0.5 * rng.range(0.025, 0.05), rng.range(0.015, 0.03));
        parts.push(Part::Disc(Disc {
            z0: top - 0.001,
            z1: top + hk,
            r0: rk,
            r1: rk,
        }));
    }
    parts
}

/// A rectangular tin: a low box with rounded vertical edges, 9–22 cm long, 55–90 % as wide,
/// 2.5–9 cm tall (at most 80 % of its width), edges rounded to 10–30 % of its width (at
/// least 5 mm), with a lid 0.5–2 mm wider on every side and 5–15 mm tall (at most a third of
/// the tin).
fn rounded_tin(rng: &mut Rng) -> Shape {
    let x = rng.range(0.09, 0.22);
    let y = x * rng.range(0.55, 0.9);
    let z = rng.range(0.025, 0.09).min(0.8 * y);
    let corner = (y * rng.range(0.1, 0.3)).max(0.005);
    let lip = rng.range(0.0005, 0.002);
    let lid = rng.range(0.005, 0.015).min(z / 3.0);
    Shape::RoundedBox {
        size: [x + 2.0 * lip, y + 2.0 * lip, z],
        corner,
        lid,
        lip,
    }
}

/// A box in product proportions, `[x, y, z]` sides standing on its base: a packet (cereal,
/// crackers), a carton (juice, tea), a flat box (shoes, a board game) or a small box.
fn product_box(rng: &mut Rng) -> [f32; 3] {
    match rng.int(0, 3) {
        0 => {
            let w = rng.range(0.14, 0.28);
            [
                w,
                rng.range(0.04, 0.08),
                (w * rng.range(1.1, 1.5)).min(0.33),
            ]
        }
        1 => {
            let b = rng.range(0.06, 0.10);
            [b, b * rng.range(1.0, 1.3), b * rng.range(1.6, 2.6)]
        }
        2 => [
            rng.range(0.15, 0.33),
            rng.range(0.10, 0.22),
            rng.range(0.04, 0.12),
        ],
        _ => {
            let a = rng.range(0.06, 0.14);
            [a, a * rng.range(0.7, 1.0), a * rng.range(0.7, 1.5)]
        }
    }
}

/// A shipped class's solid, drawn from the class's real size ranges, standing at the table
/// origin (`upright`: standing the right way up on its base, as a solid others stand
/// against must; a tube stands rather than lies). `f`: the features beyond session 15's,
/// each drawing only when on.
fn draw_solid(rng: &mut Rng, class: SynthClass, upright: bool, f: &Features) -> Solid {
    let yaw = rng.range(0.0, std::f32::consts::PI);
    let posed = |shape: Shape, axes: [[f32; 3]; 3], h: f32| Solid::Posed {
        shape,
        center: [0.0, 0.0, h],
        axes,
    };
    let cylinder = |r: f32, h: f32| Solid::Cylinder {
        center: [0.0, 0.0],
        radius: r,
        height: h,
        base: 0.0,
    };
    // A posed shape the right way up, upside down or lying on its side.
    let pose = |rng: &mut Rng, shape: Shape, down: bool, lie: bool| {
        let half = shape.half();
        if !upright && down && rng.chance(0.3) {
            posed(shape, upside_down_axes(yaw), half[2])
        } else if !upright && lie && rng.chance(0.2) {
            posed(shape, lying_axes(yaw), half[1])
        } else {
            posed(shape, upright_axes(yaw), half[2])
        }
    };
    match class {
        SynthClass::Box => {
            if f.products {
                let p = product_box(rng);
                let mut s = p;
                s.sort_by(f32::total_cmp);
                // On its base, lying on its largest face, or on its side.
                let u = rng.unit();
                let size = if upright || u < 0.5 {
                    p
                } else if u < 0.85 {
                    [s[2], s[1], s[0]]
                } else {
                    [s[2], s[0], s[1]]
                };
                return Solid::Cuboid {
                    center: [0.0, 0.0],
                    yaw,
                    size,
                    base: 0.0,
                };
            }
            let mut s = [0; 3].map(|_| rng.range(0.04, 0.30));
            s.sort_by(f32::total_cmp);
            // Standing on its smallest face, or lying on its largest.
            let size = if rng.chance(0.5) {
                s
            } else {
                [s[2], s[1], s[0]]
            };
            Solid::Cuboid {
                center: [0.0, 0.0],
                yaw,
                size,
                base: 0.0,
            }
        }
        SynthClass::Can => {
            let (r, h) = (0.5 * rng.range(0.055, 0.10), rng.range(0.09, 0.17));
            if f.lying && !upright && rng.chance(0.25) {
                let shape = Shape::Cylinder {
                    radius: r,
                    height: h,
                };
                return posed(shape, lying_axes(yaw), r);
            }
            cylinder(r, h)
        }
        SynthClass::Tin => {
            let (r, h) = (0.5 * rng.range(0.08, 0.20), rng.range(0.03, 0.10));
            if !f.lids {
                return cylinder(r, h);
            }
            let mut own = own_rng(0x7469_6e73, r, h);
            if own.chance(ROUNDED_TINS) {
                let shape = rounded_tin(&mut own);
                return posed(shape, upright_axes(yaw), shape.half()[2]);
            }
            // The lid: 1–3 mm wider, 6–15 mm tall (at most a third of the tin).
            let lid = rng.range(0.006, 0.015).min(h / 3.0);
            let lip = rng.range(0.001, 0.003);
            let body = Shape::Cylinder {
                radius: r,
                height: h - lid + 0.001,
            };
            let lid = Part::Disc(Disc {
                z0: h - lid,
                z1: h,
                r0: r + lip,
                r1: r + lip,
            });
            let shape = Shape::assembly(body, &[lid]).expect("a round body");
            posed(shape, upright_axes(yaw), shape.half()[2])
        }
        SynthClass::Tube => {
            let (r, l) = (0.5 * rng.range(0.025, 0.05), rng.range(0.15, 0.25));
            if upright || rng.chance(0.4) {
                cylinder(r, l)
            } else {
                // Lying: the axis horizontal along `yaw`.
                let (s, c) = yaw.sin_cos();
                let axes = [[0.0, 0.0, 1.0], [s, -c, 0.0], [c, s, 0.0]];
                posed(
                    Shape::Cylinder {
                        radius: r,
                        height: l,
                    },
                    axes,
                    r,
                )
            }
        }
        SynthClass::Mug | SynthClass::Pot => {
            let mug = class == SynthClass::Mug;
            let (d, h, wall) = if mug {
                (rng.range(0.07, 0.10), rng.range(0.08, 0.12), 0.004)
            } else {
                (rng.range(0.14, 0.30), rng.range(0.10, 0.20), 0.003)
            };
            let shape = Shape::Cup {
                radius: 0.5 * d,
                height: h,
                wall,
            };
            let mut parts = match (f.handles, mug) {
                (false, _) => Vec::new(),
                (true, true) => mug_handle(rng, 0.5 * d, wall, h).to_vec(),
                (true, false) => pot_handles(rng, 0.5 * d, wall, h),
            };
            let mut own = own_rng(0x706f_7473, d, h);
            let lidded = !mug && f.lids && own.chance(LIDDED_POTS);
            if lidded {
                parts.extend(pot_lid(&mut own, 0.5 * d, h));
            }
            let shape = if parts.is_empty() {
                shape
            } else {
                Shape::assembly(shape, &parts).expect("a round body")
            };
            if parts.is_empty() && !(mug && (f.upside_down || f.lying)) {
                return posed(shape, upright_axes(0.0), 0.5 * h);
            }
            if !mug {
                let half = if lidded { shape.half()[2] } else { 0.5 * h };
                return posed(shape, upright_axes(yaw), half);
            }
            pose(rng, shape, f.upside_down, f.lying)
        }
        SynthClass::Bowl => {
            let d = rng.range(0.11, 0.25);
            let h = d * rng.range(0.3, 0.6);
            let bottom = 0.5 * d * rng.range(0.5, 0.7);
            let shape = Shape::Bowl {
                bottom,
                top: 0.5 * d,
                height: h,
                wall: 0.004,
            };
            if !(f.feet || f.upside_down) {
                return posed(shape, upright_axes(0.0), 0.5 * h);
            }
            let shape = if f.feet {
                // The foot ring: 5–12 mm tall, 70–95 % of the bottom's radius, under it.
                let (foot_h, rf) = (rng.range(0.005, 0.012), bottom * rng.range(0.7, 0.95));
                let body = Shape::Bowl {
                    bottom,
                    top: 0.5 * d,
                    height: h - foot_h,
                    wall: 0.004,
                };
                let foot = Part::Disc(Disc {
                    z0: -foot_h,
                    z1: 0.001,
                    r0: rf,
                    r1: rf,
                });
                Shape::assembly(body, &[foot]).expect("a round body")
            } else {
                shape
            };
            pose(rng, shape, f.upside_down, false)
        }
    }
}

/// The same solid turned to `yaw` about its own vertical axis (a cuboid's yaw is set, an
/// upright rounded box's axes).
fn with_yaw(s: Solid, yaw: f32) -> Solid {
    match s {
        Solid::Cuboid {
            center, size, base, ..
        } => Solid::Cuboid {
            center,
            yaw,
            size,
            base,
        },
        Solid::Posed {
            shape: shape @ Shape::RoundedBox { .. },
            center,
            axes,
        } if axes[2][2] > 1.0 - 1e-6 => Solid::Posed {
            shape,
            center,
            axes: upright_axes(yaw),
        },
        other => other,
    }
}

/// A placement: the entry and its relation to a placed object: that object's index, the
/// kind, and whether the new object is the relation's `a`.
type Candidate = (Entry, Option<(usize, RelationKind, bool)>);

/// Where the objects of one frame are placed.
struct Placer<'a> {
    scene: &'a Scene,
    cam: &'a Camera,
    w: f32,
    h: f32,
    patch: Patch,
    features: Features,
    entries: Vec<Entry>,
    relations: Vec<Relation>,
}

impl Placer<'_> {
    /// Whether `s` stays on the table and the patch, in front of the camera with its centre
    /// in the image, below the camera.
    fn in_view(&self, s: &Solid) -> bool {
        let coords = &self.scene.coords;
        let c = s.centroid();
        let e = s.extent();
        let pc = coords.to_camera(c);
        if pc[2] - 0.5 * dot(e, e).sqrt() < 0.1 || s.top() > coords.camera_height - 0.05 {
            return false;
        }
        let u = self.cam.fx * pc[0] / pc[2] + self.cam.cx;
        let v = self.cam.fy * pc[1] / pc[2] + self.cam.cy;
        if !(u >= 0.0 && v >= 0.0 && u < self.w && v < self.h) {
            return false;
        }
        let [a0, a1, _, b1] = self.scene.table;
        let p = self.patch;
        foot_corners(s)
            .iter()
            .all(|q| q[0] > a0 + 0.02 && q[0] < a1 - 0.02 && q[1] < b1 - 0.02)
            && (c[0] - p.center[0]).hypot(c[1] - p.center[1]) <= p.radius
    }

    /// Indices of placed objects standing on the table upright, with `pick` true.
    fn pick(&self, rng: &mut Rng, pick: impl Fn(&Solid) -> bool) -> Option<usize> {
        let ks: Vec<usize> = (0..self.entries.len())
            .filter(|k| {
                let (_, s, sup) = &self.entries[*k];
                *sup == Support::Table && foot(s).is_some() && pick(s)
            })
            .collect();
        (!ks.is_empty()).then(|| ks[rng.int(0, ks.len() as i32 - 1) as usize])
    }

    fn random_class(rng: &mut Rng, of: &[SynthClass]) -> SynthClass {
        of[rng.int(0, of.len() as i32 - 1) as usize]
    }

    /// Anywhere on the patch.
    fn free(&self, rng: &mut Rng) -> Candidate {
        let class = Self::random_class(rng, &SynthClass::SHIPPED);
        let s = draw_solid(rng, class, false, &self.features);
        let r = self.patch.radius * rng.unit().sqrt();
        let (sn, cs) = rng.range(0.0, std::f32::consts::TAU).sin_cos();
        let c = self.patch.center;
        (
            (
                class,
                s.translated(c[0] + r * cs, c[1] + r * sn),
                Support::Table,
            ),
            None,
        )
    }

    /// Standing on the table against the side of an object standing there.
    fn touch(&self, rng: &mut Rng) -> Option<Candidate> {
        let x = self.pick(rng, |_| true)?;
        let (x_class, xs, _) = self.entries[x];
        let class = Self::random_class(rng, &SynthClass::SHIPPED);
        let n = draw_solid(rng, class, true, &self.features);
        let phi = rng.range(0.0, std::f32::consts::TAU);
        let dir = [phi.cos(), phi.sin()];
        let (nf, xf) = (foot(&n)?, foot(&xs)?);
        let box_round = if x_class == SynthClass::Bowl || class == SynthClass::Bowl {
            RelationKind::Touching
        } else {
            RelationKind::CylinderAgainstBox
        };
        let (pos, n, kind) = match (xf, nf) {
            (Foot::Circle { c, r: rx }, Foot::Circle { r, .. }) => (
                [c[0] + (rx + r) * dir[0], c[1] + (rx + r) * dir[1]],
                n,
                RelationKind::Touching,
            ),
            (Foot::Circle { c, r: rx }, Foot::Rect { half, .. }) => (
                [
                    c[0] + (rx + half[0]) * dir[0],
                    c[1] + (rx + half[0]) * dir[1],
                ],
                with_yaw(n, phi),
                box_round,
            ),
            (Foot::Rect { c, ex, half: hx }, nf) => {
                // Against one of its faces: local ±x or ±y.
                let (k, along, across) = draw_side(rng, ex);
                let (h_along, h_across) = (hx[k], hx[1 - k]);
                let (n, n_along, n_across, kind) = match nf {
                    Foot::Circle { r, .. } => (n, r, 0.0, box_round),
                    Foot::Rect { half, .. } => (
                        with_yaw(n, ex[1].atan2(ex[0])),
                        half[k],
                        half[1 - k],
                        RelationKind::SideBySide,
                    ),
                };
                let slide = rng.range(-0.6, 0.6) * (h_across + n_across);
                let off = h_along + n_along;
                (
                    [0, 1].map(|k| c[k] + off * along[k] + slide * across[k]),
                    n,
                    kind,
                )
            }
        };
        let c0 = n.centroid();
        let n = n.translated(pos[0] - c0[0], pos[1] - c0[1]);
        // The relation's `a` is the box of a box-and-round pair.
        let new_is_a =
            kind == RelationKind::CylinderAgainstBox && matches!(foot(&n), Some(Foot::Rect { .. }));
        Some(((class, n, Support::Table), Some((x, kind, new_is_a))))
    }

    /// On the top face of a box.
    fn stack(&self, rng: &mut Rng) -> Option<Candidate> {
        let boxes: Vec<usize> = (0..self.entries.len())
            .filter(|k| matches!(self.entries[*k].1, Solid::Cuboid { .. }))
            .collect();
        if boxes.is_empty() {
            return None;
        }
        let x = boxes[rng.int(0, boxes.len() as i32 - 1) as usize];
        let Solid::Cuboid {
            center, yaw, size, ..
        } = self.entries[x].1
        else {
            unreachable!("picked a cuboid")
        };
        let small = [
            SynthClass::Box,
            SynthClass::Box,
            SynthClass::Mug,
            SynthClass::Can,
            SynthClass::Tin,
            SynthClass::Tube,
        ];
        let class = Self::random_class(rng, &small);
        let n = draw_solid(rng, class, false, &self.features);
        let n = with_yaw(n, yaw + rng.range(-0.4, 0.4));
        let f = rect_frame([yaw.cos(), yaw.sin()]);
        let (u, v) = (
            rng.range(-0.5, 0.5) * size[0],
            rng.range(-0.5, 0.5) * size[1],
        );
        let c0 = n.centroid();
        let n = n
            .translated(
                center[0] + u * f[0][0] + v * f[1][0] - c0[0],
                center[1] + u * f[0][1] + v * f[1][1] - c0[1],
            )
            .lifted(self.entries[x].1.top());
        let inside = foot_corners(&n).iter().all(|q| {
            let d = [q[0] - center[0], q[1] - center[1]];
            (0..2).all(|k| (d[0] * f[k][0] + d[1] * f[k][1]).abs() <= 0.5 * size[k] + EPS)
        });
        inside.then_some((
            (class, n, Support::Object(x)),
            Some((x, RelationKind::Stacked, false)),
        ))
    }

    /// Tilted 10–30° against an object standing on the table (a box, a cylinder or a cup).
    fn lean(&self, rng: &mut Rng) -> Option<Candidate> {
        let s = self.pick(rng, |s| match s {
            Solid::Posed { shape, .. } => shape.leanable(),
            _ => true,
        })?;
        let ss = self.entries[s].1;
        let h_s = ss.top();
        // `e`: outward horizontal normal of the supporter where the leaner rests; `f0`: that
        // point of its side at table height.
        let (e, f0) = match foot(&ss)? {
            Foot::Circle { c, r } => {
                let phi = rng.range(0.0, std::f32::consts::TAU);
                let e = [phi.cos(), phi.sin()];
                (e, [c[0] + r * e[0], c[1] + r * e[1]])
            }
            Foot::Rect { c, ex, half } => {
                let (k, e, across) = draw_side(rng, ex);
                let slide = rng.range(-0.4, 0.4) * half[1 - k];
                let off = half[k];
                (e, [0, 1].map(|k| c[k] + off * e[k] + slide * across[k]))
            }
        };
        let class = if rng.chance(0.5) {
            SynthClass::Box
        } else {
            SynthClass::Tube
        };
        let theta = rng.range(10.0f32, 30.0).to_radians();
        // Thickness (towards the supporter), width and length along the axis.
        let (shape, thick, length) = if class == SynthClass::Box {
            let size = [
                rng.range(0.04, 0.10),
                rng.range(0.04, 0.30),
                rng.range(0.10, 0.30),
            ];
            (Shape::Cuboid { size }, size[0], size[2])
        } else {
            let (r, l) = (0.5 * rng.range(0.025, 0.05), rng.range(0.15, 0.25));
            (
                Shape::Cylinder {
                    radius: r,
                    height: l,
                },
                2.0 * r,
                l,
            )
        };
        let (st, ct) = theta.sin_cos();
        // The near bottom edge (a box's; a tube's lowest rim point) is `back` from the side:
        // the near face then passes through the supporter's top edge, or, for a short
        // leaner, its top edge touches the supporter's side.
        let back = (h_s * st / ct).min(length * st);
        let toward = [-e[0], -e[1], 0.0];
        let x_ax = [ct * toward[0], ct * toward[1], -st];
        let z_ax = [st * toward[0], st * toward[1], ct];
        let y_ax = cross(z_ax, x_ax);
        let corner = [f0[0] + back * e[0], f0[1] + back * e[1], 0.0];
        let center = [0, 1, 2].map(|k| corner[k] - 0.5 * thick * x_ax[k] + 0.5 * length * z_ax[k]);
        let leaner = Solid::Posed {
            shape,
            center,
            axes: [x_ax, y_ax, normalised(z_ax)],
        };
        Some((
            (class, leaner, Support::Table),
            Some((s, RelationKind::Leaning, false)),
        ))
    }

    /// Try to place one more object; whether it was placed.
    fn step(&mut self, rng: &mut Rng) -> bool {
        let action = rng.unit();
        let cand = if action < 0.3 || self.entries.is_empty() {
            Some(self.free(rng))
        } else if action < 0.6 {
            self.touch(rng)
        } else if action < 0.8 {
            self.stack(rng)
        } else {
            self.lean(rng)
        };
        let Some(((class, solid, support), rel)) = cand else {
            return false;
        };
        let new = self.entries.len();
        let rel = rel.map(|(x, kind, new_is_a)| {
            if new_is_a {
                (new, x, kind)
            } else {
                (x, new, kind)
            }
        });
        // A leaner is kept apart from its supporter by construction.
        let exempt = rel.and_then(|(a, _, kind)| (kind == RelationKind::Leaning).then_some(a));
        let ok = self.in_view(&solid)
            && self
                .entries
                .iter()
                .enumerate()
                .all(|(k, e)| Some(k) == exempt || apart(&e.1, &solid));
        if ok {
            self.entries.push((class, solid, support));
            if let Some((a, b, kind)) = rel {
                self.relations.push(Relation { a, b, kind });
            }
        }
        ok
    }
}

/// Placed objects, their contacts and the rendered hits.
type Placed = (Vec<Entry>, Vec<Relation>, Vec<Hit>);

/// Remove the objects whose visible area is below `min_area`, with what stands or leans on
/// them, and re-render if any went. Returns the kept entries, relations and hits.
fn keep_visible(
    scene: &mut Scene,
    cam: &Camera,
    (w, h): (usize, usize),
    placed: Placed,
    min_area: usize,
) -> Placed {
    let (entries, relations, hits) = placed;
    let mut area = vec![0usize; entries.len()];
    for v in hits.iter().map(instance_value) {
        if v >= 2 {
            area[(v - 2) as usize] += 1;
        }
    }
    let mut gone: Vec<bool> = area.iter().map(|a| *a < min_area).collect();
    loop {
        let mut changed = false;
        for (k, e) in entries.iter().enumerate() {
            let on_dropped = matches!(e.2, Support::Object(s) if gone[s]);
            let leans_on_dropped = relations
                .iter()
                .any(|r| r.b == k && r.kind == RelationKind::Leaning && gone[r.a]);
            if !gone[k] && (on_dropped || leans_on_dropped) {
                gone[k] = true;
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    if !gone.iter().any(|d| *d) {
        return (entries, relations, hits);
    }
    let mut new_index = vec![usize::MAX; entries.len()];
    let mut kept = Vec::new();
    for (k, e) in entries.iter().enumerate() {
        if !gone[k] {
            new_index[k] = kept.len();
            let sup = match e.2 {
                Support::Object(s) => Support::Object(new_index[s]),
                Support::Table => Support::Table,
            };
            kept.push((e.0, e.1, sup));
        }
    }
    let relations = relations
        .iter()
        .filter(|r| !gone[r.a] && !gone[r.b])
        .map(|r| Relation {
            a: new_index[r.a],
            b: new_index[r.b],
            kind: r.kind,
        })
        .collect();
    scene.solids = kept.iter().map(|e| e.1).collect();
    let hits = scene.render(cam, w, h);
    (kept, relations, hits)
}

/// Place a dense frame's objects on `patch`, render them, and keep those visible enough.
pub(super) fn populate(
    rng: &mut Rng,
    scene: &mut Scene,
    cam: &Camera,
    (w, h): (usize, usize),
    patch: Patch,
    min_area: usize,
    features: Features,
) -> Placed {
    let mut best: Option<Placed> = None;
    for _attempt in 0..6 {
        let n = rng.int(MIN_OBJECTS as i32, MAX_OBJECTS as i32) as usize;
        let mut p = Placer {
            scene,
            cam,
            w: w as f32,
            h: h as f32,
            patch,
            features,
            entries: Vec::new(),
            relations: Vec::new(),
        };
        let mut tries = 0;
        while p.entries.len() < n && tries < 40 * n {
            p.step(rng);
            tries += 1;
        }
        let (entries, relations) = (p.entries, p.relations);
        scene.solids = entries.iter().map(|e| e.1).collect();
        let hits = scene.render(cam, w, h);
        let kept = keep_visible(scene, cam, (w, h), (entries, relations, hits), min_area);
        if kept.0.len() >= MIN_OBJECTS {
            return kept;
        }
        if best.as_ref().is_none_or(|b| kept.0.len() > b.0.len()) {
            best = Some(kept);
        }
    }
    let best = best.expect("at least one attempt");
    scene.solids = best.0.iter().map(|e| e.1).collect();
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::Rng;
    use proptest::prelude::*;

    /// The local shape of a posed solid drawn with every feature on.
    fn drawn_shape(seed: u64, class: SynthClass) -> Option<Shape> {
        let mut rng = Rng::new(seed);
        match draw_solid(&mut rng, class, false, &Features::ALL) {
            Solid::Posed { shape, .. } => Some(shape),
            _ => None,
        }
    }

    /// The slow oracle: sphere tracing along the ray with the signed distance, a lower bound
    /// on the distance to the material from outside (so it never steps over a surface).
    /// Returns the first `t` where the distance falls below 1e-6 and the least distance
    /// seen on the way.
    fn march(s: &Shape, o: [f32; 3], d: [f32; 3], t_max: f32) -> (Option<f32>, f32) {
        let len = dot(d, d).sqrt();
        let (mut t, mut least) = (0.0f32, f32::INFINITY);
        for _ in 0..200_000 {
            let p = [0, 1, 2].map(|k| o[k] + t * d[k]);
            let sd = s.signed_distance(p);
            least = least.min(sd);
            if sd < 1e-6 {
                return (Some(t), least);
            }
            t += sd.max(2e-6) / len;
            if t > t_max {
                break;
            }
        }
        (None, least)
    }

    const CLASSES: [SynthClass; 4] = [
        SynthClass::Mug,
        SynthClass::Pot,
        SynthClass::Bowl,
        SynthClass::Tin,
    ];

    /// The exact entry of `shape` along the ray from `from` (scaled outside its bounding
    /// sphere) towards the point `to` of its bounding box (scaled to it) is the oracle's
    /// first contact, and both agree on hit or miss unless the ray grazes the surface.
    fn entry_matches_sphere_tracing(
        shape: &Shape,
        from: [f32; 3],
        to: [f32; 3],
    ) -> Result<(), TestCaseError> {
        let half = shape.half();
        let r = dot(half, half).sqrt();
        // From outside the bounding sphere, towards a point of the bounding box.
        let l = dot(from, from).sqrt().max(1e-3);
        let o = from.map(|c| c / l * 3.0 * r);
        let target = [0, 1, 2].map(|k| to[k] * half[k]);
        let d = [0, 1, 2].map(|k| target[k] - o[k]);
        let exact = shape.intersect(o, d).map(|h| h.0);
        let (oracle, _) = march(shape, o, d, 2.0);
        let scale = dot(d, d).sqrt();
        let at = |t: f32| [0, 1, 2].map(|k| o[k] + t * d[k]);
        // Whether the ray goes into the material within 1 mm after `t` (else it grazes).
        let enters = |t: f32| {
            (1..=50).any(|k| shape.signed_distance(at(t + k as f32 * 2e-5 / scale)) < -1e-6)
        };
        // Whether no point of the ray strictly between `a` and `b` lies in the material (a
        // negative signed distance): then an exact entry at `b` is the first, and an oracle
        // stop at `a` came early, where the distance bound of `A − B` or of a union is loose.
        let clear = |a: f32, b: f32| {
            (1..50).all(|k| shape.signed_distance(at(a + (b - a) * k as f32 / 50.0)) >= -1e-6)
        };
        match (exact, oracle) {
            (Some(t), Some(tm)) => {
                let p = at(t);
                prop_assert!(
                    shape.signed_distance(p).abs() < 2e-5,
                    "off the surface {p:?}"
                );
                prop_assert!(
                    ((t - tm) * scale).abs() < 1e-4 || (t > tm && (!enters(tm) || clear(tm, t))),
                    "exact {t} oracle {tm}"
                );
            }
            (None, None) => {}
            // Only a grazing ray may disagree.
            (None, Some(tm)) => prop_assert!(!enters(tm), "missed an entry at {tm}"),
            (Some(t), None) => prop_assert!(!enters(t), "an entry at {t} the oracle missed"),
        }
        Ok(())
    }

    /// The lid of a lidded pot (the part on the rim covering the cavity), if it has one.
    fn pot_lid_of(shape: &Shape) -> Option<Disc> {
        let Shape::Assembly {
            outer,
            cavity: Some(_),
            parts,
        } = *shape
        else {
            return None;
        };
        parts.iter().flatten().find_map(|p| match *p {
            Part::Disc(d) if d.z0 < outer.z1 && d.z1 > outer.z1 && d.r0 >= outer.r1 => Some(d),
            _ => None,
        })
    }

    /// The first lidded pot drawn from seed `seed` on.
    fn lidded_pot(seed: u64) -> Shape {
        (seed..)
            .filter_map(|s| drawn_shape(s, SynthClass::Pot))
            .find(|s| pot_lid_of(s).is_some())
            .expect("a lidded pot")
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(400))]

        /// The exact entry of an assembly (handle, foot, lid, pot handles and lid) or a
        /// rounded tin agrees with sphere tracing.
        #[test]
        fn assembly_entry_matches_sphere_tracing(
            seed in 0u64..2000,
            class in 0usize..4,
            from in prop::array::uniform3(-1.0f32..1.0),
            to in prop::array::uniform3(-1.0f32..1.0),
        ) {
            let Some(shape) = drawn_shape(seed, CLASSES[class]) else {
                return Ok(());
            };
            entry_matches_sphere_tracing(&shape, from, to)?;
        }

        /// The same for lidded pots and rounded tins only (the lid's dome and knob, the
        /// rounded edges and the lid's lip).
        #[test]
        fn lidded_pot_and_rounded_tin_entries_match_sphere_tracing(
            seed in 0u64..2000,
            from in prop::array::uniform3(-1.0f32..1.0),
            to in prop::array::uniform3(-1.0f32..1.0),
        ) {
            entry_matches_sphere_tracing(&lidded_pot(seed), from, to)?;
            entry_matches_sphere_tracing(&rounded_tin(&mut Rng::new(seed)), from, to)?;
        }
    }

    #[test]
    fn assemblies_are_centred_and_their_parts_stay_out_of_the_cavity() {
        let mut seen = [0usize; 4];
        for seed in 0..300 {
            for (k, class) in CLASSES.into_iter().enumerate() {
                let Some(Shape::Assembly {
                    outer,
                    cavity,
                    parts,
                }) = drawn_shape(seed, class)
                else {
                    continue;
                };
                seen[k] += 1;
                let (lo, hi) = parts
                    .iter()
                    .flatten()
                    .map(Part::z_range)
                    .fold((outer.z0, outer.z1), |(l, u), (a, b)| (l.min(a), u.max(b)));
                assert!((lo + hi).abs() < 1e-6, "{class:?} not centred: {lo} {hi}");
                if let Some(c) = cavity {
                    let cav = c.frustum();
                    for part in parts.iter().flatten() {
                        // No corner of a part's bounding box is inside the cavity.
                        let Part::Block { center, half } = *part else {
                            continue;
                        };
                        for corner in 0..8 {
                            let p = [0, 1, 2].map(|j| {
                                let s = if corner >> j & 1 == 1 { 1.0 } else { -1.0 };
                                (center[j] + s * half[j]) as f64
                            });
                            assert!(cav.signed_distance(p) > 0.0, "{class:?} part in the cavity");
                        }
                    }
                }
            }
        }
        // Mugs and pots get handles, bowls feet and tins lids.
        assert!(seen.iter().all(|n| *n > 50), "{seen:?}");
    }

    #[test]
    fn without_features_solids_are_drawn_as_in_session_15() {
        // The legacy shapes: no assembly, no upside down, no lying can.
        for seed in 0..200 {
            for class in SynthClass::SHIPPED {
                let mut rng = Rng::new(seed);
                let s = draw_solid(&mut rng, class, false, &Features::default());
                if let Solid::Posed { shape, axes, .. } = s {
                    assert!(!matches!(shape, Shape::Assembly { .. }));
                    assert!(axes[2][2] > -0.5, "upside down");
                    if class == SynthClass::Can {
                        panic!("a lying can");
                    }
                }
            }
        }
    }

    #[test]
    fn lidded_pots_are_closed_at_the_top() {
        let (mut pots, mut lidded) = (0, 0);
        for seed in 0..300 {
            let Some(shape) = drawn_shape(seed, SynthClass::Pot) else {
                continue;
            };
            pots += 1;
            let Some(lid) = pot_lid_of(&shape) else {
                continue;
            };
            lidded += 1;
            let Shape::Assembly {
                outer,
                cavity: Some(cav),
                ..
            } = shape
            else {
                unreachable!("a lidded pot is an open body with parts")
            };
            // The lid covers the cavity's opening and its handles are kept.
            assert!(
                lid.r0 >= cav.r1 && lid.z0 <= outer.z1,
                "{seed}: the lid leaves a gap"
            );
            assert!(shape
                .parts()
                .iter()
                .flatten()
                .any(|p| matches!(p, Part::Block { .. })));
            let top = shape.half()[2];
            assert!(top >= lid.z1 - 1e-6);
            // Straight down on the axis: the top (the lid's, or its knob's), not the bottom.
            let (t, n, _) = shape
                .intersect([0.0, 0.0, 1.0], [0.0, 0.0, -1.0])
                .expect("a hit");
            assert!(
                (1.0 - t - top).abs() < 1e-5,
                "{seed}: hit at {} not {top}",
                1.0 - t
            );
            assert!(n[2] > 0.99);
            // Straight down anywhere over the opening (off the knob): the lid, above the rim.
            for rho in [0.3, 0.6, 0.95].map(|k| k * cav.r1) {
                let (t, _, _) = shape
                    .intersect([rho, 0.0, 1.0], [0.0, 0.0, -1.0])
                    .expect("a hit");
                let z = 1.0 - t;
                assert!(z > outer.z1 - 1e-5, "{seed}: into the pot at {rho}: {z}");
                assert!(z <= top + 1e-5);
            }
        }
        // About 40 % of the pots have a lid.
        let share = lidded as f32 / pots as f32;
        assert!((0.3..0.5).contains(&share), "{lidded} of {pots} lidded");
    }

    #[test]
    fn rounded_tins_are_low_rounded_boxes_with_a_lid() {
        let mut rounded = 0;
        for seed in 0..300 {
            let mut rng = Rng::new(seed);
            let solid = draw_solid(&mut rng, SynthClass::Tin, false, &Features::ALL);
            let Solid::Posed {
                shape:
                    shape @ Shape::RoundedBox {
                        size,
                        corner,
                        lid,
                        lip,
                    },
                axes,
                ..
            } = solid
            else {
                continue;
            };
            rounded += 1;
            // Upright, standing on the table, a rectangle footprint of its sides.
            assert!(axes[2][2] > 1.0 - 1e-6 && solid.base().abs() < 1e-6);
            let Some(Foot::Rect { half, .. }) = foot(&solid) else {
                panic!("{seed}: not a rectangle footprint");
            };
            assert_eq!(half, [0.5 * size[0], 0.5 * size[1]]);
            assert!(size[2] < size[1] && size[1] <= size[0]);
            assert!(corner >= 0.005 && corner < 0.5 * size[1] - lip);
            assert!(lid > 0.0 && lid <= size[2] / 3.0 + 1e-6 && lip > 0.0);
            // A corner is rounded: the bounding box's corner is (√2 − 1)·corner out from the
            // body (and more), the middle of the lid's face on the surface.
            let h = shape.half();
            let out = (std::f32::consts::SQRT_2 - 1.0) * corner;
            assert!(shape.signed_distance([h[0], h[1], 0.0]) > out - 1e-6);
            assert!(shape.signed_distance([h[0], 0.0, h[2] - 0.5 * lid]).abs() < 1e-6);
            // The lid reaches beyond the body: straight down just inside the lid's edge hits
            // the lid's top, and a ray along x at the body's height meets the body `lip` in.
            let (t, _, _) = shape
                .intersect([h[0] - 1e-4, 0.0, 1.0], [0.0, 0.0, -1.0])
                .expect("a hit");
            assert!((1.0 - t - h[2]).abs() < 1e-5);
            let (t, n, _) = shape
                .intersect([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0])
                .expect("a hit");
            assert!((1.0 - t - (h[0] - lip)).abs() < 1e-5 && n[0] > 0.99);
        }
        let share = rounded as f32 / 300.0;
        assert!((0.25..0.45).contains(&share), "{rounded} of 300 rounded");
    }

    #[test]
    fn lidded_pots_and_rounded_tins_are_drawn_by_seed() {
        for seed in 0..100 {
            for class in [SynthClass::Pot, SynthClass::Tin] {
                let draw = || draw_solid(&mut Rng::new(seed), class, false, &Features::ALL);
                assert_eq!(draw(), draw());
            }
        }
        // Without `lids`: no pot lid, no rounded tin.
        let no_lids = Features {
            lids: false,
            ..Features::ALL
        };
        for seed in 0..200 {
            for class in [SynthClass::Pot, SynthClass::Tin] {
                let s = draw_solid(&mut Rng::new(seed), class, false, &no_lids);
                if let Solid::Posed { shape, .. } = s {
                    assert!(pot_lid_of(&shape).is_none());
                    assert!(!matches!(shape, Shape::RoundedBox { .. }));
                }
            }
        }
    }
}
