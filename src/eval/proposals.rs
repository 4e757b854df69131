//! Recall of object proposals (the depth-first stage's segments): for each ground-truth box,
//! the best IoU of any proposal box of the frame, whatever its class. Suspect boxes are left
//! out. Pure: the caller runs the segmentation.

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
}

impl ProposalReport {
    /// Add one frame's ground truth and proposal boxes.
    pub fn add_frame(&mut self, frame: u64, gt: &[GtBox], proposals: &[BBox]) {
        self.frames += 1;
        self.proposals += proposals.len();
        for g in gt.iter().filter(|g| !g.suspect) {
            let best = proposals
                .iter()
                .map(|p| p.iou(&g.bbox))
                .fold(0.0f32, f32::max);
            self.classes.entry(g.class.clone()).or_default().add(best);
            if best < 0.5 {
                self.misses.push(Miss {
                    frame,
                    class: g.class.clone(),
                    bbox: g.bbox,
                    best_iou: best,
                });
            }
        }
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
        r.add_frame(2, &[gt("box", b, false)], &[]);
        assert_eq!(r.misses.len(), 1);
        assert_eq!(r.total().boxes, 3);
        assert!((r.total().recall_50() - 2.0 / 3.0).abs() < 1e-9);
        assert!((r.per_frame() - 1.0).abs() < 1e-9);
    }
}
