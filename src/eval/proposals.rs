//! Recall of object proposals (the depth-first stage's segments): for each ground-truth box,
//! the best IoU of any proposal box of the frame, whatever its class. Suspect boxes are left
//! out. Pure: the caller runs the segmentation. [`by_clutter`] groups the frames by their
//! number of ground-truth objects.

use std::collections::BTreeMap;

use super::GtBox;
use crate::geometry::BBox;

/// Counts of one class.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ClassRecall {
    /// Ground-truth boxes (not suspect).
    pub boxes: usize,
    /// Boxes whose best proposal has IoU ≥ 0.5.
    pub at_50: usize,
    /// Boxes whose best proposal has IoU ≥ 0.7.
    pub at_70: usize,
    /// Sum of the best IoUs, for the mean.
    pub iou_sum: f64,
}

impl ClassRecall {
    /// Recall at IoU 0.5 (0 without boxes).
    pub fn recall_50(&self) -> f64 {
        self.at_50 as f64 / self.boxes.max(1) as f64
    }
    /// Recall at IoU 0.7 (0 without boxes).
    pub fn recall_70(&self) -> f64 {
        self.at_70 as f64 / self.boxes.max(1) as f64
    }
    fn add(&mut self, best: f32) {
        self.boxes += 1;
        self.at_50 += (best >= 0.5) as usize;
        self.at_70 += (best >= 0.7) as usize;
        self.iou_sum += best as f64;
    }
}

/// Why a box was missed, from the proposals' boxes alone.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum MissKind {
    /// A proposal at least twice its size covers at least 80 % of it: the object was merged
    /// with others (undersegmentation).
    Merged,
    /// Its best proposal lies at least 80 % inside it: only pieces of it were offered
    /// (oversegmentation).
    Pieces,
    /// Neither: no proposal covers it (its depth missing, outside the band or the hull, too
    /// small), or it is both cut and merged.
    Lost,
}

impl MissKind {
    /// Stable name: `merged`, `pieces`, `lost`.
    pub fn name(self) -> &'static str {
        match self {
            MissKind::Merged => "merged",
            MissKind::Pieces => "pieces",
            MissKind::Lost => "lost",
        }
    }

    /// The kind of a missed box `g`, from every proposal of its frame.
    pub fn of(g: &BBox, proposals: &[BBox]) -> MissKind {
        let covers = |p: &BBox| g.intersection(p) / g.area().max(1e-6);
        if proposals
            .iter()
            .any(|p| p.area() >= 2.0 * g.area() && covers(p) >= 0.8)
        {
            return MissKind::Merged;
        }
        let best = proposals
            .iter()
            .max_by(|a, b| a.iou(g).total_cmp(&b.iou(g)));
        match best {
            Some(p) if p.intersection(g) >= 0.8 * p.area() && p.area() > 0.0 => MissKind::Pieces,
            _ => MissKind::Lost,
        }
    }
}

/// A missed box: its frame, class, box and the best IoU any proposal reached.
#[derive(Clone, Debug, PartialEq)]
pub struct Miss {
    /// Frame id (the caller's).
    pub frame: u64,
    /// Class name.
    pub class: String,
    /// The box.
    pub bbox: BBox,
    /// Best IoU of a proposal.
    pub best_iou: f32,
    /// Why.
    pub kind: MissKind,
}

/// Proposal recall over frames.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ProposalReport {
    /// Per class.
    pub classes: BTreeMap<String, ClassRecall>,
    /// Frames added.
    pub frames: usize,
    /// Proposals over all frames.
    pub proposals: usize,
    /// Boxes whose best IoU is below 0.5.
    pub misses: Vec<Miss>,
    /// Each frame's counts, in the order added.
    pub per_frame_counts: Vec<FrameCounts>,
}

/// One frame's proposal counts.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameCounts {
    /// Ground-truth boxes (not suspect).
    pub objects: usize,
    /// Of those, boxes whose best proposal has IoU ≥ 0.5.
    pub at_50: usize,
    /// Of those, boxes whose best proposal has IoU ≥ 0.7.
    pub at_70: usize,
    /// Proposals.
    pub proposals: usize,
    /// Time of the stage that made the proposals, milliseconds.
    pub ms: f64,
}

/// The clutter levels of [`by_clutter`]: inclusive ranges of ground-truth objects per frame.
pub const CLUTTER_LEVELS: [(usize, usize); 5] =
    [(1, 5), (6, 10), (11, 15), (16, 25), (26, usize::MAX)];

/// The frames of one clutter level, pooled.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ClutterGroup {
    /// Fewest ground-truth objects of a frame of the level.
    pub min_objects: usize,
    /// Most (`usize::MAX`: no bound).
    pub max_objects: usize,
    /// The level's frames, their counts summed (`ms` too).
    pub sum: FrameCounts,
    /// Frames.
    pub frames: usize,
}

impl ClutterGroup {
    /// `"1-5"`, `">25"`.
    pub fn label(&self) -> String {
        if self.max_objects == usize::MAX {
            format!(">{}", self.min_objects - 1)
        } else {
            format!("{}-{}", self.min_objects, self.max_objects)
        }
    }
    fn per_frame(&self, v: f64) -> f64 {
        v / self.frames.max(1) as f64
    }
    /// Ground-truth objects per frame.
    pub fn objects_per_frame(&self) -> f64 {
        self.per_frame(self.sum.objects as f64)
    }
    /// Proposals per frame.
    pub fn proposals_per_frame(&self) -> f64 {
        self.per_frame(self.sum.proposals as f64)
    }
    /// Milliseconds of the proposal stage per frame.
    pub fn ms_per_frame(&self) -> f64 {
        self.per_frame(self.sum.ms)
    }
    /// Proposals per ground-truth object.
    pub fn proposals_per_object(&self) -> f64 {
        self.sum.proposals as f64 / self.sum.objects.max(1) as f64
    }
    /// Recall at IoU 0.5.
    pub fn recall_50(&self) -> f64 {
        self.sum.at_50 as f64 / self.sum.objects.max(1) as f64
    }
    /// Recall at IoU 0.7.
    pub fn recall_70(&self) -> f64 {
        self.sum.at_70 as f64 / self.sum.objects.max(1) as f64
    }
}

/// Frames grouped by their number of ground-truth objects ([`CLUTTER_LEVELS`]), the levels
/// with frames only, in level order. Frames without objects belong to no level.
pub fn by_clutter(frames: &[FrameCounts]) -> Vec<ClutterGroup> {
    CLUTTER_LEVELS
        .iter()
        .filter_map(|&(lo, hi)| {
            let mut g = ClutterGroup {
                min_objects: lo,
                max_objects: hi,
                ..Default::default()
            };
            for f in frames.iter().filter(|f| (lo..=hi).contains(&f.objects)) {
                g.frames += 1;
                g.sum.objects += f.objects;
                g.sum.at_50 += f.at_50;
                g.sum.at_70 += f.at_70;
                g.sum.proposals += f.proposals;
                g.sum.ms += f.ms;
            }
            (g.frames > 0).then_some(g)
        })
        .collect()
}

impl ProposalReport {
    /// Add one frame's ground truth and proposal boxes, made in `ms` milliseconds.
    pub fn add_frame(&mut self, frame: u64, gt: &[GtBox], proposals: &[BBox], ms: f64) {
        self.frames += 1;
        self.proposals += proposals.len();
        let mut counts = FrameCounts {
            proposals: proposals.len(),
            ms,
            ..Default::default()
        };
        for g in gt.iter().filter(|g| !g.suspect) {
            let best = proposals
                .iter()
                .map(|p| p.iou(&g.bbox))
                .fold(0.0f32, f32::max);
            self.classes.entry(g.class.clone()).or_default().add(best);
            counts.objects += 1;
            counts.at_50 += (best >= 0.5) as usize;
            counts.at_70 += (best >= 0.7) as usize;
            if best < 0.5 {
                self.misses.push(Miss {
                    frame,
                    class: g.class.clone(),
                    bbox: g.bbox,
                    best_iou: best,
                    kind: MissKind::of(&g.bbox, proposals),
                });
            }
        }
        self.per_frame_counts.push(counts);
    }

    /// All classes pooled.
    pub fn total(&self) -> ClassRecall {
        let mut t = ClassRecall::default();
        for c in self.classes.values() {
            t.boxes += c.boxes;
            t.at_50 += c.at_50;
            t.at_70 += c.at_70;
            t.iou_sum += c.iou_sum;
        }
        t
    }

    /// The misses counted by kind, in [`MissKind`] order.
    pub fn misses_by_kind(&self) -> BTreeMap<MissKind, usize> {
        let mut m = BTreeMap::new();
        for x in &self.misses {
            *m.entry(x.kind).or_insert(0) += 1;
        }
        m
    }

    /// Mean proposals per frame.
    pub fn per_frame(&self) -> f64 {
        self.proposals as f64 / self.frames.max(1) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gt(class: &str, b: BBox, suspect: bool) -> GtBox {
        GtBox {
            class: class.into(),
            bbox: b,
            suspect,
        }
    }

    #[test]
    fn recall_counts_the_best_proposal_per_box_and_skips_suspects() {
        let a = BBox::new(0.0, 0.0, 10.0, 10.0);
        let b = BBox::new(20.0, 0.0, 30.0, 10.0);
        let mut r = ProposalReport::default();
        // `a` matched exactly, `b` at IoU 0.6 (a 10×10 box against one shifted by 2.5 px).
        let p = [a, BBox::new(22.5, 0.0, 32.5, 10.0)];
        r.add_frame(
            1,
            &[gt("mug", a, false), gt("box", b, false), gt("box", a, true)],
            &p,
            2.0,
        );
        assert_eq!(r.frames, 1);
        assert_eq!(r.proposals, 2);
        let mug = r.classes["mug"];
        assert_eq!((mug.boxes, mug.at_50, mug.at_70), (1, 1, 1));
        let bx = r.classes["box"];
        assert_eq!(
            (bx.boxes, bx.at_50, bx.at_70),
            (1, 1, 0),
            "suspect left out"
        );
        assert!((bx.iou_sum - 0.6).abs() < 1e-6);
        r.add_frame(2, &[gt("box", b, false)], &[], 4.0);
        assert_eq!(r.misses.len(), 1);
        assert_eq!(r.total().boxes, 3);
        assert!((r.total().recall_50() - 2.0 / 3.0).abs() < 1e-9);
        assert!((r.per_frame() - 1.0).abs() < 1e-9);
        let counts = &r.per_frame_counts;
        assert_eq!(counts.len(), 2);
        assert_eq!(
            (counts[0].objects, counts[0].at_50, counts[0].at_70),
            (2, 2, 1)
        );
        assert_eq!((counts[1].proposals, counts[1].ms), (0, 4.0));
    }

    #[test]
    fn a_miss_is_merged_cut_into_pieces_or_lost() {
        let g = BBox::new(10.0, 10.0, 20.0, 20.0);
        // A box four times its size around it.
        let big = BBox::new(5.0, 5.0, 25.0, 25.0);
        assert_eq!(MissKind::of(&g, &[big]), MissKind::Merged);
        // Its left third only.
        let piece = BBox::new(10.0, 10.0, 13.0, 20.0);
        assert_eq!(MissKind::of(&g, &[piece]), MissKind::Pieces);
        // The piece and the merge: merged wins (a better grouping would find it).
        assert_eq!(MissKind::of(&g, &[piece, big]), MissKind::Merged);
        // Nothing, or a box elsewhere, or one that covers it half.
        assert_eq!(MissKind::of(&g, &[]), MissKind::Lost);
        assert_eq!(
            MissKind::of(&g, &[BBox::new(40.0, 40.0, 50.0, 50.0)]),
            MissKind::Lost
        );
        assert_eq!(
            MissKind::of(&g, &[BBox::new(15.0, 0.0, 35.0, 40.0)]),
            MissKind::Lost
        );
        let mut r = ProposalReport::default();
        r.add_frame(1, &[gt("mug", g, false)], &[big], 1.0);
        r.add_frame(2, &[gt("mug", g, false)], &[piece], 1.0);
        r.add_frame(3, &[gt("mug", g, false)], &[big], 1.0);
        let k = r.misses_by_kind();
        assert_eq!((k[&MissKind::Merged], k[&MissKind::Pieces]), (2, 1));
        assert!(!k.contains_key(&MissKind::Lost));
    }

    #[test]
    fn frames_group_by_their_number_of_objects() {
        let f = |objects, at_50, at_70, proposals, ms| FrameCounts {
            objects,
            at_50,
            at_70,
            proposals,
            ms,
        };
        let frames = [
            f(3, 3, 2, 6, 10.0),
            f(0, 0, 0, 2, 1.0), // no level
            f(5, 4, 1, 4, 20.0),
            f(12, 6, 3, 30, 40.0),
            f(16, 8, 8, 8, 50.0),
            f(25, 20, 10, 12, 70.0),
            f(40, 10, 0, 10, 90.0),
        ];
        let g = by_clutter(&frames);
        let labels: Vec<String> = g.iter().map(|g| g.label()).collect();
        assert_eq!(
            labels,
            ["1-5", "11-15", "16-25", ">25"],
            "6-10 has no frame"
        );
        assert_eq!(g[0].frames, 2);
        assert!((g[0].objects_per_frame() - 4.0).abs() < 1e-12);
        assert!((g[0].recall_50() - 7.0 / 8.0).abs() < 1e-12);
        assert!((g[0].recall_70() - 3.0 / 8.0).abs() < 1e-12);
        assert!((g[0].proposals_per_frame() - 5.0).abs() < 1e-12);
        assert!((g[0].proposals_per_object() - 10.0 / 8.0).abs() < 1e-12);
        assert!((g[0].ms_per_frame() - 15.0).abs() < 1e-12);
        // 16 and 25 are both in 16-25.
        assert_eq!((g[2].frames, g[2].sum.objects, g[2].sum.at_50), (2, 41, 28));
        assert_eq!((g[3].min_objects, g[3].sum.objects), (26, 40));
        assert!(by_clutter(&[]).is_empty());
    }
}
