//! Pieces of a better detection's object.
//!
//! The scene stage offers an object's segment beside its parts (a box's face, a mug's side
//! without its handle, a crease's halves), and each is scored on its own. NMS compares
//! boxes, and a part overlaps its whole by less than its IoU, so both are answered: a
//! carton's top face as a fourth box, a box's side as a `tube`. A segment and a larger one
//! that holds most of its pixels exclude each other as objects: if the whole is one, the
//! piece is none. This stage reads the masks, not the boxes: a mug in front of a box lies
//! inside the box's rectangle, but not in its segment.
//!
//! Pure computation: no I/O. Used by the facade (`detect`) after fusion and by `eval`
//! after its cross-fitted calibration, so both rank the same way.

use crate::scene::Segment;

/// When a detection is a piece of a better one ([`super::DetectParams::pieces`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PieceRule {
    /// The share of the piece's pixels that must lie in the whole's segment, in `(0, 1]`.
    pub share: f32,
    /// Whether the whole may be of another class (a box's face scored as `tube` inside the
    /// box), or must be of the piece's class.
    pub across_classes: bool,
    /// Lower a piece's score (times `1 − s` for each better whole, `s` the whole's best
    /// score) rather than drop it: a merge of two objects that outscores one of them then
    /// lowers it without removing it.
    pub soft: bool,
}

impl Default for PieceRule {
    fn default() -> Self {
        PieceRule {
            share: 0.9,
            across_classes: true,
            soft: true,
        }
    }
}

/// Which segments of a frame are pieces of which: segment `p` is a piece of `w` when `w`
/// has more pixels and holds at least the share of `p`'s pixels.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Nesting {
    /// For each segment (by index in the frame's list), the segments it is a piece of.
    wholes: Vec<Vec<usize>>,
}

impl Nesting {
    /// The nesting of `segments` (indexed by their position) at `share`.
    pub fn new(segments: &[Segment], share: f32) -> Nesting {
        let wholes = segments
            .iter()
            .map(|p| {
                let need = share * p.pixels as f32;
                segments
                    .iter()
                    .enumerate()
                    .filter(|(_, w)| {
                        w.pixels > p.pixels
                            // The shared pixels lie in the boxes' intersection: a cheap bound.
                            && p.bbox.intersection(&w.bbox) >= need
                            && p.shared_pixels(w) as f32 >= need
                    })
                    .map(|(k, _)| k)
                    .collect()
            })
            .collect();
        Nesting { wholes }
    }

    /// Whether segment `piece` is a piece of segment `whole` (indices; false out of range).
    pub fn is_piece(&self, piece: usize, whole: usize) -> bool {
        self.wholes.get(piece).is_some_and(|w| w.contains(&whole))
    }
}

/// What the stage reads of an item: its class, its segment's index (if it has one), its
/// score.
pub type Key = (String, Option<usize>, f32);

/// `items` (score descending) less their pieces, score descending. Each item in turn is
/// checked against the segments of the items kept before it (of its class unless
/// `rule.across_classes`): if its segment is a piece of one of them it is dropped, or with
/// `rule.soft` its score is multiplied by `1 − s` for each such whole (`s` the best score
/// kept on it). Items without a segment are kept as they are. `set_score` writes a lowered
/// score.
pub fn apply<T>(
    items: Vec<T>,
    nesting: &Nesting,
    rule: PieceRule,
    key: impl Fn(&T) -> Key,
    mut set_score: impl FnMut(&mut T, f32),
) -> Vec<T> {
    // The kept items' segments, classes and scores, best score first.
    let mut kept: Vec<(usize, String, f32)> = Vec::new();
    let mut out: Vec<(f32, T)> = Vec::with_capacity(items.len());
    let mut lowered = false;
    for mut item in items {
        let (class, seg, score) = key(&item);
        let Some(seg) = seg else {
            out.push((score, item));
            continue;
        };
        let mut wholes: Vec<(usize, f32)> = Vec::new();
        for (w, wc, ws) in &kept {
            let eligible = rule.across_classes || *wc == class;
            if eligible && nesting.is_piece(seg, *w) && !wholes.iter().any(|(k, _)| k == w) {
                wholes.push((*w, *ws));
            }
        }
        let score = if wholes.is_empty() {
            score
        } else if rule.soft {
            let s = wholes
                .iter()
                .fold(score, |s, (_, ws)| s * (1.0 - ws.clamp(0.0, 1.0)));
            set_score(&mut item, s);
            lowered = true;
            s
        } else {
            continue;
        };
        let at = kept.partition_point(|(_, _, s)| *s >= score);
        kept.insert(at, (seg, class, score));
        out.push((score, item));
    }
    if lowered {
        out.sort_by(|a, b| b.0.total_cmp(&a.0));
    }
    out.into_iter().map(|(_, t)| t).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::BBox;

    /// A segment `id` over box `b`, with the pixels of `holes` out of its mask.
    fn holed(id: usize, b: BBox, holes: &[BBox]) -> Segment {
        let mut s = crate::detect::tests::segment(id, b);
        let (ox, oy) = s.mask_origin;
        for (k, m) in s.mask.iter_mut().enumerate() {
            let (x, y) = (
                (ox + k % s.mask_width) as f32,
                (oy + k / s.mask_width) as f32,
            );
            if holes
                .iter()
                .any(|h| x >= h.x0 && x < h.x1 && y >= h.y0 && y < h.y1)
            {
                *m = false;
            }
        }
        s.pixels = s.mask.iter().filter(|&&m| m).count();
        s
    }

    /// An item: class, segment, score.
    type Item = (String, Option<usize>, f32);

    fn run(items: &[Item], segments: &[Segment], rule: PieceRule) -> Vec<Item> {
        let nesting = Nesting::new(segments, rule.share);
        apply(
            items.to_vec(),
            &nesting,
            rule,
            |t| t.clone(),
            |t, s| t.2 = s,
        )
    }

    /// The stage by its definition, pixel by pixel over the whole image: each item, in
    /// order, against every kept item before it whose (other, larger) segment holds at least
    /// the share of its segment's pixels; dropped, or its score times `1 − s` for each such
    /// segment's first (best) kept score `s`; then sorted by score, stably.
    fn reference(items: &[Item], segments: &[Segment], rule: PieceRule) -> Vec<Item> {
        let shared = |a: &Segment, b: &Segment| {
            (0..200)
                .flat_map(|y| (0..200).map(move |x| (x, y)))
                .filter(|&(x, y)| a.contains_pixel(x, y) && b.contains_pixel(x, y))
                .count()
        };
        let mut kept: Vec<Item> = Vec::new();
        let mut out: Vec<Item> = Vec::new();
        for it in items {
            let Some(p) = it.1 else {
                out.push(it.clone());
                continue;
            };
            let mut by_score = kept.clone();
            by_score.sort_by(|a, b| b.2.total_cmp(&a.2));
            let mut wholes: Vec<(usize, f32)> = Vec::new();
            for k in &by_score {
                let w = k.1.unwrap();
                let (ps, ws) = (&segments[p], &segments[w]);
                let nested =
                    ws.pixels > ps.pixels && shared(ps, ws) as f32 >= rule.share * ps.pixels as f32;
                if (rule.across_classes || k.0 == it.0)
                    && nested
                    && !wholes.iter().any(|(q, _)| *q == w)
                {
                    wholes.push((w, k.2));
                }
            }
            let mut it = it.clone();
            if !wholes.is_empty() {
                if !rule.soft {
                    continue;
                }
                for (_, s) in &wholes {
                    it.2 *= 1.0 - s.clamp(0.0, 1.0);
                }
            }
            kept.push(it.clone());
            out.push(it);
        }
        out.sort_by(|a, b| b.2.total_cmp(&a.2));
        out
    }

    fn item(class: &str, seg: usize, score: f32) -> Item {
        (class.to_string(), Some(seg), score)
    }

    #[test]
    fn a_piece_of_a_better_detection_goes_and_a_mug_in_front_of_a_box_stays() {
        // A box 40 × 20 px whose mask leaves out the mug standing in front of it.
        let mug = BBox::new(20.0, 8.0, 30.0, 20.0);
        let segments = vec![
            holed(0, BBox::new(0.0, 0.0, 40.0, 20.0), &[mug]),
            holed(1, BBox::new(0.0, 0.0, 18.0, 6.0), &[]), // the box's top face
            holed(2, mug, &[]),                            // the mug
            holed(3, BBox::new(34.0, 0.0, 40.0, 20.0), &[]), // the box's side face
        ];
        let items = vec![
            item("box", 0, 0.9),
            item("box", 1, 0.6),               // a piece of the box
            item("mug", 2, 0.5),               // in the box's rectangle, not in its mask
            item("tube", 3, 0.4),              // a piece of another class
            item("mug", 0, 0.1),               // the box's own segment: no piece of itself
            (String::from("cup"), None, 0.05), // no segment: kept
        ];
        let hard = PieceRule {
            soft: false,
            ..PieceRule::default()
        };
        let classes = |v: Vec<Item>| v.into_iter().map(|t| (t.0, t.1)).collect::<Vec<_>>();
        let names = |ks: &[usize]| {
            ks.iter()
                .map(|&k| (items[k].0.clone(), items[k].1))
                .collect::<Vec<_>>()
        };
        assert_eq!(classes(run(&items, &segments, hard)), names(&[0, 2, 4, 5]));
        let same = PieceRule {
            across_classes: false,
            ..hard
        };
        assert_eq!(
            classes(run(&items, &segments, same)),
            names(&[0, 2, 3, 4, 5])
        );
        // Soft: the pieces stay, their scores times 1 − 0.9, and fall below the others.
        let soft = run(&items, &segments, PieceRule::default());
        let score = |v: &[Item], k: usize| {
            v.iter()
                .find(|t| t.0 == items[k].0 && t.1 == items[k].1)
                .unwrap()
                .2
        };
        assert!((score(&soft, 1) - 0.06).abs() < 1e-6, "{soft:?}");
        assert!((score(&soft, 3) - 0.04).abs() < 1e-6, "{soft:?}");
        assert_eq!(score(&soft, 2), 0.5);
        assert!(soft.windows(2).all(|w| w[0].2 >= w[1].2), "{soft:?}");
        // The piece scored above the whole: both stay (the whole is no piece of a smaller one).
        let first = vec![item("box", 1, 0.95), item("box", 0, 0.9)];
        assert_eq!(run(&first, &segments, hard), first);
        // A share over what the face shares with the whole keeps it.
        let mostly = vec![
            holed(
                0,
                BBox::new(0.0, 0.0, 40.0, 20.0),
                &[BBox::new(0.0, 0.0, 1.0, 6.0)],
            ),
            segments[1].clone(),
        ];
        let pair = vec![item("box", 0, 0.9), item("box", 1, 0.6)];
        let strict = PieceRule { share: 1.0, ..hard };
        assert_eq!(run(&pair, &mostly, strict), pair);
        assert_eq!(run(&pair, &mostly, hard), pair[..1]);
    }

    proptest::proptest! {
        /// The stage against its pixel-by-pixel definition, on random boxes and holes.
        #[test]
        fn apply_agrees_with_its_definition(
            boxes in proptest::collection::vec((0u8..150, 0u8..150, 2u8..50, 2u8..50, 0u8..3), 1..7),
            dets in proptest::collection::vec((0usize..8, 0usize..3, 0u32..1000), 0..12),
            share in 0.3f32..1.0,
            across_classes: bool,
            soft: bool,
        ) {
            let segments: Vec<Segment> = boxes
                .iter()
                .enumerate()
                .map(|(id, &(x, y, w, h, hole))| {
                    let (x, y, w, h) = (x as f32, y as f32, w as f32, h as f32);
                    let holes = [BBox::new(x, y, x + w * hole as f32 / 4.0, y + h / 2.0)];
                    holed(id, BBox::new(x, y, x + w, y + h), &holes)
                })
                .collect();
            let mut items: Vec<Item> = dets
                .iter()
                .map(|&(s, c, score)| {
                    // Index 7: no segment.
                    let seg = (s < 7).then(|| s % segments.len());
                    (["box", "mug", "tube"][c].to_string(), seg, score as f32 / 1000.0)
                })
                .collect();
            items.sort_by(|a, b| b.2.total_cmp(&a.2));
            let rule = PieceRule { share, across_classes, soft };
            proptest::prop_assert_eq!(run(&items, &segments, rule), reference(&items, &segments, rule));
        }
    }
}
