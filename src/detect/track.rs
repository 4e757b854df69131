//! Ids that stay with an object across the frames of one stream (issue 28): the ROS node
//! gives them in `Detection2D.id` / `Detection3D.id`.
//!
//! A [`Tracker`] holds the objects of the last few frames. Each new frame's detections are
//! matched to them greedily, nearest first: a detection and a track match when they have the
//! same class and their 3D centres (the `box3d` centre, else `position_m`) lie within the
//! gate; when either has no 3D centre, when their boxes overlap by at least
//! [`TrackParams::gate_iou`]. A matched detection takes the track's id, an unmatched one
//! starts a new track, and a track unmatched for more than [`TrackParams::max_missed`]
//! frames is forgotten.
//!
//! The gate follows the object's size and the frames it was not seen in ([`TrackParams::gate`]):
//! per frame it is the larger of [`TrackParams::gate_m`] and
//! [`TrackParams::gate_size_fraction`] of the object's largest dimension (its `box3d`'s
//! largest side, else its `extent_m`'s, else its implied size `size_m`; the larger of the
//! track's and the detection's), since a large object moves its centre further for the same
//! look; and a track unseen for `k` frames allows `k + 1` times that (the object kept moving
//! while it was hidden). That is all the motion model there is: a robot's table-top objects
//! stand still or move a little between frames, and nearest-centre association with a class
//! gate is what keeps their ids, at no measurable cost (a few dozen detections per frame).
//!
//! Pure and deterministic: the same detections in the same order give the same ids.

use super::Detection;
use crate::geometry::BBox;

/// When a detection continues a track.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackParams {
    /// Least per-frame gate, metres: the largest distance between a detection's 3D centre
    /// and its track's last one, for an object of unknown or small size.
    pub gate_m: f32,
    /// The per-frame gate is at least this fraction of the object's largest dimension
    /// (unitless; 0 leaves the gate at `gate_m`).
    pub gate_size_fraction: f32,
    /// Least box IoU for a detection or track without a 3D centre.
    pub gate_iou: f32,
    /// A track not seen for more than this many frames is forgotten (its id is never reused).
    pub max_missed: u32,
}

impl Default for TrackParams {
    /// 10 cm (objects on a table move less than that between frames at 5 Hz or more, and two
    /// objects of one class stand at least that far apart centre to centre unless they
    /// touch), half the object's size (two objects of one size stand at least a size apart
    /// centre to centre, so half of it still tells them apart), IoU 0.3, and 5 missed frames
    /// (a hand passing in front of an object).
    fn default() -> Self {
        TrackParams {
            gate_m: 0.10,
            gate_size_fraction: 0.5,
            gate_iou: 0.3,
            max_missed: 5,
        }
    }
}

impl TrackParams {
    /// The gate, metres, of a track unseen for `missed` frames, for an object whose largest
    /// dimension is `size_m` (`None`: unknown): `(missed + 1) · max(gate_m,
    /// gate_size_fraction · size_m)`.
    pub fn gate(&self, size_m: Option<f32>, missed: u32) -> f32 {
        let per_frame = self
            .gate_m
            .max(self.gate_size_fraction * size_m.unwrap_or(0.0));
        per_frame * (missed as f32 + 1.0)
    }
}

#[derive(Clone, Debug, PartialEq)]
struct Track {
    id: u64,
    class: String,
    center: Option<[f32; 3]>,
    size: Option<f32>,
    bbox: BBox,
    missed: u32,
}

/// The tracks of one stream of frames.
#[derive(Clone, Debug, PartialEq)]
pub struct Tracker {
    params: TrackParams,
    tracks: Vec<Track>,
    next_id: u64,
}

/// The 3D centre a detection is tracked by: its box's centre, else its position.
fn center(d: &Detection) -> Option<[f32; 3]> {
    d.box3d
        .as_ref()
        .map(|b| b.center_m)
        .or(d.position_m)
        .filter(|c| c.iter().all(|v| v.is_finite()))
}

/// The largest dimension of a detection's object, metres: its `box3d`'s largest side, else
/// its `extent_m`'s, else its implied size `size_m`.
fn size(d: &Detection) -> Option<f32> {
    let largest = |s: [f32; 3]| s.into_iter().fold(f32::NAN, f32::max);
    d.box3d
        .as_ref()
        .map(|b| largest(b.size_m))
        .or(d.extent_m.map(largest))
        .or(d.size_m)
        .filter(|s| s.is_finite() && *s > 0.0)
}

/// The larger of two optional sizes.
fn larger(a: Option<f32>, b: Option<f32>) -> Option<f32> {
    match (a, b) {
        (Some(x), Some(y)) => Some(x.max(y)),
        (x, y) => x.or(y),
    }
}

fn distance(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

impl Tracker {
    /// No tracks yet; ids start at 1.
    pub fn new(params: TrackParams) -> Tracker {
        Tracker {
            params,
            tracks: Vec::new(),
            next_id: 1,
        }
    }

    /// How many objects are remembered (seen within the last `max_missed + 1` frames).
    pub fn len(&self) -> usize {
        self.tracks.len()
    }

    /// Whether nothing is remembered.
    pub fn is_empty(&self) -> bool {
        self.tracks.is_empty()
    }

    /// The cost of continuing track `t` with detection `d` (3D centre `c`, size `s`), or
    /// `None` outside the gates: metres, or (for a pair without 3D centres) `gate_m · (1 −
    /// IoU)`, so that the two kinds compare on one scale.
    fn cost(&self, t: &Track, d: &Detection, c: Option<[f32; 3]>, s: Option<f32>) -> Option<f32> {
        if t.class != d.class {
            return None;
        }
        match (t.center, c) {
            (Some(a), Some(b)) => Some(distance(&a, &b))
                .filter(|&x| x <= self.params.gate(larger(t.size, s), t.missed)),
            _ => {
                let iou = t.bbox.iou(&d.bbox);
                (iou >= self.params.gate_iou).then_some(self.params.gate_m * (1.0 - iou))
            }
        }
    }

    /// The ids of one frame's detections, in their order, and the tracks moved on to this
    /// frame. Ids within a frame are distinct.
    pub fn update(&mut self, detections: &[Detection]) -> Vec<u64> {
        let centers: Vec<Option<[f32; 3]>> = detections.iter().map(center).collect();
        let sizes: Vec<Option<f32>> = detections.iter().map(size).collect();
        let mut pairs: Vec<(f32, usize, usize)> = Vec::new();
        for (ti, t) in self.tracks.iter().enumerate() {
            for (di, d) in detections.iter().enumerate() {
                if let Some(c) = self.cost(t, d, centers[di], sizes[di]) {
                    pairs.push((c, ti, di));
                }
            }
        }
        // Nearest first; ties by track then detection index, so the result is deterministic.
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let mut track_of: Vec<Option<usize>> = vec![None; detections.len()];
        let mut taken = vec![false; self.tracks.len()];
        for (_, ti, di) in pairs {
            if !taken[ti] && track_of[di].is_none() {
                taken[ti] = true;
                track_of[di] = Some(ti);
            }
        }
        let mut ids = Vec::with_capacity(detections.len());
        let mut next: Vec<Track> = Vec::with_capacity(self.tracks.len() + detections.len());
        for (di, d) in detections.iter().enumerate() {
            let id = match track_of[di] {
                Some(ti) => self.tracks[ti].id,
                None => {
                    let id = self.next_id;
                    self.next_id += 1;
                    id
                }
            };
            ids.push(id);
            next.push(Track {
                id,
                class: d.class.clone(),
                center: centers[di],
                size: sizes[di],
                bbox: d.bbox,
                missed: 0,
            });
        }
        for (ti, t) in self.tracks.iter().enumerate() {
            if !taken[ti] && t.missed < self.params.max_missed {
                next.push(Track {
                    missed: t.missed + 1,
                    ..t.clone()
                });
            }
        }
        self.tracks = next;
        ids
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A detection of `class` at `[x, 0, z]` metres, its 40 × 60 px box where a 500 px focal
    /// length puts it; no size.
    pub(crate) fn det(class: &str, x: f32, z: f32) -> Detection {
        let u = 320.0 + 500.0 * x / z;
        Detection {
            class: class.into(),
            model: "m".into(),
            template: "t".into(),
            bbox: BBox::new(u - 20.0, 200.0, u + 20.0, 260.0),
            score: 0.9,
            appearance: 0.9,
            prior: 1.0,
            depth_m: Some(z),
            size_m: None,
            depth_valid_fraction: 1.0,
            segment: None,
            position_m: Some([x, 0.0, z]),
            height_above_support_m: None,
            extent_m: None,
            box3d: None,
            fusion: None,
        }
    }

    #[test]
    fn a_still_scene_keeps_its_ids() {
        let mut t = Tracker::new(TrackParams::default());
        let frame = vec![
            det("mug", -0.2, 1.0),
            det("mug", 0.0, 1.0),
            det("box", 0.2, 1.0),
        ];
        let first = t.update(&frame);
        assert_eq!(first, vec![1, 2, 3]);
        for _ in 0..10 {
            // The detector's order may change from frame to frame; the ids follow the objects.
            let mut f = frame.clone();
            f.reverse();
            assert_eq!(t.update(&f), vec![3, 2, 1]);
        }
        assert_eq!(t.len(), 3);
    }

    #[test]
    fn a_moving_object_keeps_its_id_and_a_jump_does_not() {
        let mut t = Tracker::new(TrackParams::default());
        let id = t.update(&[det("can", 0.0, 1.0)])[0];
        for k in 1..20 {
            // 3 cm per frame.
            assert_eq!(t.update(&[det("can", 0.03 * k as f32, 1.0)]), vec![id]);
        }
        // 30 cm in one frame: another object as far as the tracker can tell.
        assert_ne!(t.update(&[det("can", 0.9, 1.0)]), vec![id]);
    }

    #[test]
    fn the_class_gates_the_match() {
        let mut t = Tracker::new(TrackParams::default());
        let a = t.update(&[det("mug", 0.0, 1.0)])[0];
        let b = t.update(&[det("can", 0.0, 1.0)])[0];
        assert_ne!(a, b);
        // The mug is still remembered (missed one frame) and comes back with its id.
        assert_eq!(t.update(&[det("mug", 0.01, 1.0)]), vec![a]);
    }

    #[test]
    fn an_object_hidden_for_a_while_returns_and_after_too_long_it_is_new() {
        let p = TrackParams::default();
        let mut t = Tracker::new(p);
        let id = t.update(&[det("bowl", 0.0, 1.0)])[0];
        for _ in 0..p.max_missed {
            assert!(t.update(&[]).is_empty());
        }
        assert_eq!(t.update(&[det("bowl", 0.0, 1.0)]), vec![id]);
        for _ in 0..=p.max_missed {
            t.update(&[]);
        }
        assert!(t.is_empty());
        let again = t.update(&[det("bowl", 0.0, 1.0)])[0];
        assert!(again > id, "ids are never reused");
    }

    #[test]
    fn the_nearest_pair_wins() {
        let mut t = Tracker::new(TrackParams::default());
        let ids = t.update(&[det("can", 0.0, 1.0), det("can", 0.08, 1.0)]);
        // Both move 3 cm right: each stays nearest its own track (the left one is 5 cm from
        // the right one's old place, 3 cm from its own).
        let next = t.update(&[det("can", 0.11, 1.0), det("can", 0.03, 1.0)]);
        assert_eq!(next, vec![ids[1], ids[0]]);
    }

    #[test]
    fn without_depth_the_boxes_decide() {
        let mut t = Tracker::new(TrackParams::default());
        let mut a = det("box", 0.0, 1.0);
        a.position_m = None;
        let id = t.update(std::slice::from_ref(&a))[0];
        let mut b = a.clone();
        b.bbox = BBox::new(a.bbox.x0 + 5.0, a.bbox.y0, a.bbox.x1 + 5.0, a.bbox.y1);
        assert_eq!(t.update(&[b]), vec![id]);
        let mut far = a.clone();
        far.bbox = BBox::new(500.0, 10.0, 540.0, 70.0);
        assert_ne!(t.update(&[far]), vec![id]);
    }

    fn sized(class: &str, x: f32, z: f32, size_m: f32) -> Detection {
        Detection {
            size_m: Some(size_m),
            ..det(class, x, z)
        }
    }

    #[test]
    fn the_gate_is_a_fraction_of_the_size_and_grows_with_the_missed_frames() {
        let p = TrackParams::default();
        assert_eq!(p.gate(None, 0), p.gate_m);
        assert_eq!(
            p.gate(Some(0.05), 0),
            p.gate_m,
            "the fixed gate is the floor"
        );
        assert!((p.gate(Some(0.6), 0) - 0.3).abs() < 1e-6);
        assert!((p.gate(Some(0.6), 2) - 0.9).abs() < 1e-6);
        assert!((p.gate(None, 4) - 5.0 * p.gate_m).abs() < 1e-6);
    }

    #[test]
    fn a_large_object_may_move_further_than_a_small_one() {
        // 20 cm in one frame: beyond the 10 cm floor, within half of a 60 cm object.
        let mut t = Tracker::new(TrackParams::default());
        let big = t.update(&[sized("pot", 0.0, 1.5, 0.6)])[0];
        assert_eq!(t.update(&[sized("pot", 0.2, 1.5, 0.6)]), vec![big]);
        let mut t = Tracker::new(TrackParams::default());
        let small = t.update(&[sized("can", 0.0, 1.5, 0.1)])[0];
        assert_ne!(t.update(&[sized("can", 0.2, 1.5, 0.1)]), vec![small]);
        // The size comes from the box3d first: its largest side.
        let mut t = Tracker::new(TrackParams::default());
        let boxed = |x: f32| Detection {
            box3d: Some(crate::scene::box3d::Box3d {
                center_m: [x, 0.0, 1.5],
                size_m: [0.1, 0.5, 0.2],
                orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
                footprint: crate::scene::box3d::Footprint::Rectangle,
                caveat: None,
            }),
            ..sized("box", x, 1.5, 0.05)
        };
        let id = t.update(&[boxed(0.0)])[0];
        assert_eq!(t.update(&[boxed(0.2)]), vec![id]);
        // A fraction of 0 is the fixed gate alone.
        let mut t = Tracker::new(TrackParams {
            gate_size_fraction: 0.0,
            ..TrackParams::default()
        });
        let id = t.update(&[sized("pot", 0.0, 1.5, 0.6)])[0];
        assert_ne!(t.update(&[sized("pot", 0.2, 1.5, 0.6)]), vec![id]);
    }

    #[test]
    fn an_object_moving_while_hidden_keeps_its_id_within_k_plus_one_gates() {
        // 8 cm a frame, hidden for 3 frames: 32 cm on, within 4 × 10 cm.
        let mut t = Tracker::new(TrackParams::default());
        let id = t.update(&[det("mug", 0.0, 1.0)])[0];
        for _ in 0..3 {
            t.update(&[]);
        }
        assert_eq!(t.update(&[det("mug", 0.32, 1.0)]), vec![id]);
        // 45 cm after 3 hidden frames is beyond 4 gates.
        let mut t = Tracker::new(TrackParams::default());
        let id = t.update(&[det("mug", 0.0, 1.0)])[0];
        for _ in 0..3 {
            t.update(&[]);
        }
        assert_ne!(t.update(&[det("mug", 0.45, 1.0)]), vec![id]);
    }

    /// A slow, obvious reference of [`Tracker::update`]: repeatedly take the cheapest pair
    /// left within its gate (ties: track, then detection, index), the gate written out.
    #[derive(Clone, Debug)]
    struct SlowTrack {
        id: u64,
        det: Detection,
        missed: u32,
    }

    fn slow_update(
        p: &TrackParams,
        tracks: &mut Vec<SlowTrack>,
        next_id: &mut u64,
        dets: &[Detection],
    ) -> Vec<u64> {
        let mut used_t = vec![false; tracks.len()];
        let mut of_det: Vec<Option<usize>> = vec![None; dets.len()];
        loop {
            let mut best: Option<(f32, usize, usize)> = None;
            for (ti, t) in tracks.iter().enumerate() {
                for (di, d) in dets.iter().enumerate() {
                    if used_t[ti] || of_det[di].is_some() || t.det.class != d.class {
                        continue;
                    }
                    let c = match (center(&t.det), center(d)) {
                        (Some(a), Some(b)) => {
                            let dist = ((a[0] - b[0]).powi(2)
                                + (a[1] - b[1]).powi(2)
                                + (a[2] - b[2]).powi(2))
                            .sqrt();
                            let s = [size(&t.det), size(d)]
                                .into_iter()
                                .flatten()
                                .fold(0.0f32, f32::max);
                            let gate =
                                (t.missed + 1) as f32 * p.gate_m.max(p.gate_size_fraction * s);
                            (dist <= gate).then_some(dist)
                        }
                        _ => {
                            let iou = t.det.bbox.iou(&d.bbox);
                            (iou >= p.gate_iou).then_some(p.gate_m * (1.0 - iou))
                        }
                    };
                    if let Some(c) = c {
                        if best.is_none_or(|(bc, _, _)| c < bc) {
                            best = Some((c, ti, di));
                        }
                    }
                }
            }
            match best {
                Some((_, ti, di)) => {
                    used_t[ti] = true;
                    of_det[di] = Some(ti);
                }
                None => break,
            }
        }
        let mut next = Vec::new();
        let mut ids = Vec::new();
        for (di, d) in dets.iter().enumerate() {
            let id = match of_det[di] {
                Some(ti) => tracks[ti].id,
                None => {
                    *next_id += 1;
                    *next_id - 1
                }
            };
            ids.push(id);
            next.push(SlowTrack {
                id,
                det: d.clone(),
                missed: 0,
            });
        }
        for (ti, t) in tracks.iter().enumerate() {
            if !used_t[ti] && t.missed < p.max_missed {
                next.push(SlowTrack {
                    missed: t.missed + 1,
                    ..t.clone()
                });
            }
        }
        *tracks = next;
        ids
    }

    proptest! {
        /// The tracker gives the ids of the slow reference, frame after frame, with sizes,
        /// missed frames and detections without depth.
        #[test]
        fn update_matches_the_slow_reference(
            frames in proptest::collection::vec(
                proptest::collection::vec(
                    (0usize..2, -0.5f32..0.5, 0.5f32..2.0, proptest::option::of(0.02f32..0.8), any::<bool>()),
                    0..8,
                ),
                1..16,
            )
        ) {
            let classes = ["mug", "pot"];
            let p = TrackParams::default();
            let mut t = Tracker::new(p);
            let (mut slow, mut next_id) = (Vec::new(), 1u64);
            for f in &frames {
                let dets: Vec<Detection> = f
                    .iter()
                    .map(|&(c, x, z, s, flat)| {
                        let mut d = det(classes[c], x, z);
                        d.size_m = s;
                        if flat {
                            d.position_m = None;
                        }
                        d
                    })
                    .collect();
                prop_assert_eq!(t.update(&dets), slow_update(&p, &mut slow, &mut next_id, &dets));
            }
        }
    }

    proptest! {
        /// Within a frame the ids are distinct, and the memory stays bounded by the
        /// detections of the last `max_missed + 1` frames.
        #[test]
        fn ids_are_distinct_and_memory_bounded(
            frames in proptest::collection::vec(
                proptest::collection::vec((0usize..3, -0.5f32..0.5, 0.5f32..2.0), 0..12),
                1..20,
            )
        ) {
            let classes = ["mug", "can", "box"];
            let p = TrackParams::default();
            let mut t = Tracker::new(p);
            let mut sizes = Vec::new();
            for f in &frames {
                let dets: Vec<Detection> =
                    f.iter().map(|&(c, x, z)| det(classes[c], x, z)).collect();
                let ids = t.update(&dets);
                prop_assert_eq!(ids.len(), dets.len());
                let mut u = ids.clone();
                u.sort_unstable();
                u.dedup();
                prop_assert_eq!(u.len(), ids.len());
                sizes.push(dets.len());
                let window = sizes.iter().rev().take(p.max_missed as usize + 1).sum::<usize>();
                prop_assert!(t.len() <= window);
            }
        }
    }
}
