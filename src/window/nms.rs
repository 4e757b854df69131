//! Greedy non-maximum suppression, per class.

use crate::geometry::BBox;

/// Keep, per class, the highest-scoring boxes, dropping any whose IoU with a kept box of the
/// same class exceeds `iou`. Returns at most `max` items over all classes, score descending
/// (ties broken by input order, so the result is deterministic).
pub fn per_class_nms<T, K, C, B>(
    mut items: Vec<T>,
    class_of: C,
    box_of: B,
    iou: f32,
    max: usize,
) -> Vec<T>
where
    K: PartialEq,
    C: Fn(&T) -> K,
    B: Fn(&T) -> (BBox, f32),
{
    // Stable sort by score descending.
    items.sort_by(|a, b| box_of(b).1.total_cmp(&box_of(a).1));
    let mut kept: Vec<T> = Vec::new();
    for it in items {
        if kept.len() >= max {
            break;
        }
        let (bb, _) = box_of(&it);
        let cls = class_of(&it);
        let suppressed = kept
            .iter()
            .any(|k| class_of(k) == cls && box_of(k).0.iou(&bb) > iou);
        if !suppressed {
            kept.push(it);
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b(x: f32) -> BBox {
        BBox::new(x, 0.0, x + 10.0, 10.0)
    }

    #[test]
    fn suppresses_same_class_overlaps_only() {
        let items = vec![
            ("a", b(0.0), 0.5),
            ("a", b(1.0), 0.9),
            ("b", b(1.0), 0.7),
            ("a", b(50.0), 0.1),
        ];
        let out = per_class_nms(items, |t| t.0, |t| (t.1, t.2), 0.5, 10);
        let scores: Vec<f32> = out.iter().map(|t| t.2).collect();
        assert_eq!(scores, vec![0.9, 0.7, 0.1]);
    }

    #[test]
    fn respects_max() {
        let items: Vec<_> = (0..10)
            .map(|i| ("a", b(i as f32 * 100.0), i as f32))
            .collect();
        let out = per_class_nms(items, |t| t.0, |t| (t.1, t.2), 0.5, 3);
        assert_eq!(
            out.iter().map(|t| t.2).collect::<Vec<_>>(),
            vec![9.0, 8.0, 7.0]
        );
    }

    #[test]
    fn zero_max_gives_nothing() {
        let out = per_class_nms(vec![("a", b(0.0), 1.0)], |t| t.0, |t| (t.1, t.2), 0.5, 0);
        assert!(out.is_empty());
    }
}
