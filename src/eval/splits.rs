//! Cross-validation splits: which frames build the models and which frames test them.
//!
//! Pure: no I/O. `eval --folds K` turns the dataset's frame-level fold assignment into one
//! [`Split`] per fold ([`kfold`]); `eval --group-by FIELD` makes one split per value of an
//! image field, each group in turn the test set and all the other groups the training set
//! ([`leave_one_group_out`]). Both feed the same per-split model building in the CLI.

use std::collections::BTreeMap;

/// One cross-validation split: models are built on `train` and measured on `test`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Split {
    /// `fold 1`, … for k-fold; the group's value for leave-one-group-out.
    pub name: String,
    /// Training frame ids, ascending.
    pub train: Vec<u64>,
    /// Test frame ids, ascending.
    pub test: Vec<u64>,
}

/// Why splits could not be made.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum SplitError {
    /// A frame lacks the grouping field (or its value is not a string, number or boolean).
    #[error("frame {frame} has no usable `{field}` field (a string or a number) to group by")]
    MissingField {
        /// The field grouped by.
        field: String,
        /// The frame's id.
        frame: u64,
    },
    /// Fewer than two groups: some split would have no training frame.
    #[error("grouping by `{field}` needs at least two groups (found {groups})")]
    TooFewGroups {
        /// The field grouped by.
        field: String,
        /// The number of distinct values.
        groups: usize,
    },
}

/// One split per fold of a frame-level assignment: fold `i` is the test set of split `i`,
/// every frame of `ids` outside it is its training set. Folds that are empty are dropped.
pub fn kfold(ids: &[u64], folds: &[Vec<u64>]) -> Vec<Split> {
    folds
        .iter()
        .enumerate()
        .filter(|(_, test)| !test.is_empty())
        .map(|(i, test)| held_out(format!("fold {}", i + 1), test, ids.iter().copied()))
        .collect()
}

/// The split that tests `test` and trains on every other frame of `all`.
fn held_out(name: String, test: &[u64], all: impl Iterator<Item = u64>) -> Split {
    let mut test = test.to_vec();
    test.sort_unstable();
    let mut train: Vec<u64> = all.filter(|i| test.binary_search(i).is_err()).collect();
    train.sort_unstable();
    Split { name, train, test }
}

/// Leave-one-group-out splits: `frames` is every frame's id and its value of `field` (`None`
/// when the frame lacks it, an error). One split per distinct value, in ascending order of
/// the value: that group's frames are the test set, every other frame trains.
pub fn leave_one_group_out(
    field: &str,
    frames: &[(u64, Option<String>)],
) -> Result<Vec<Split>, SplitError> {
    let mut groups: BTreeMap<&str, Vec<u64>> = BTreeMap::new();
    for (id, g) in frames {
        let g = g.as_deref().ok_or_else(|| SplitError::MissingField {
            field: field.to_string(),
            frame: *id,
        })?;
        groups.entry(g).or_default().push(*id);
    }
    if groups.len() < 2 {
        return Err(SplitError::TooFewGroups {
            field: field.to_string(),
            groups: groups.len(),
        });
    }
    Ok(groups
        .iter()
        .map(|(name, test)| held_out(name.to_string(), test, frames.iter().map(|(id, _)| *id)))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The properties every set of splits must have: each frame tested exactly once, never
    /// in its own training set, and every other frame trains.
    fn check_partition(ids: &[u64], splits: &[Split]) {
        let mut tested: Vec<u64> = splits.iter().flat_map(|s| s.test.clone()).collect();
        tested.sort_unstable();
        let mut all = ids.to_vec();
        all.sort_unstable();
        assert_eq!(tested, all, "every frame is tested exactly once");
        for s in splits {
            assert!(s.test.iter().all(|t| !s.train.contains(t)), "{}", s.name);
            assert_eq!(s.train.len() + s.test.len(), ids.len(), "{}", s.name);
        }
    }

    fn frames(groups: &[(u64, &str)]) -> Vec<(u64, Option<String>)> {
        groups
            .iter()
            .map(|(i, g)| (*i, Some(g.to_string())))
            .collect()
    }

    #[test]
    fn groups_are_the_test_sets_in_value_order() {
        let f = frames(&[(1, "b"), (2, "a"), (3, "b"), (4, "c"), (5, "a")]);
        let s = leave_one_group_out("subset", &f).unwrap();
        let names: Vec<&str> = s.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["a", "b", "c"]);
        assert_eq!(s[0].test, [2, 5]);
        assert_eq!(s[0].train, [1, 3, 4]);
        assert_eq!(s[1].test, [1, 3]);
        assert_eq!(s[2].test, [4]);
        assert_eq!(s[2].train, [1, 2, 3, 5]);
        check_partition(&[1, 2, 3, 4, 5], &s);
    }

    #[test]
    fn a_frame_without_the_field_is_an_error_naming_it() {
        let mut f = frames(&[(1, "a"), (2, "b")]);
        f.push((7, None));
        let e = leave_one_group_out("subset", &f).unwrap_err();
        assert_eq!(
            e,
            SplitError::MissingField {
                field: "subset".into(),
                frame: 7
            }
        );
        assert!(e.to_string().contains("`subset`"), "{e}");
    }

    #[test]
    fn one_group_is_refused() {
        let e = leave_one_group_out("subset", &frames(&[(1, "a"), (2, "a")])).unwrap_err();
        assert_eq!(
            e,
            SplitError::TooFewGroups {
                field: "subset".into(),
                groups: 1
            }
        );
    }

    #[test]
    fn kfold_tests_each_fold_once() {
        let ids = [3, 1, 4, 5, 9, 2, 6];
        let s = kfold(&ids, &[vec![4, 1], vec![], vec![9, 3, 5], vec![2, 6]]);
        assert_eq!(s.len(), 3);
        assert_eq!(s[0].name, "fold 1");
        assert_eq!(s[0].test, [1, 4]);
        assert_eq!(s[0].train, [2, 3, 5, 6, 9]);
        check_partition(&ids, &s);
    }

    proptest! {
        #[test]
        fn groups_stay_intact(g in proptest::collection::vec(0u8..5, 2..40)) {
            prop_assume!(g.iter().any(|&x| x != g[0]));
            let f: Vec<(u64, Option<String>)> = g
                .iter()
                .enumerate()
                .map(|(i, x)| (i as u64 * 3 + 1, Some(format!("g{x}"))))
                .collect();
            let ids: Vec<u64> = f.iter().map(|(i, _)| *i).collect();
            let s = leave_one_group_out("k", &f).unwrap();
            check_partition(&ids, &s);
            let mut distinct = g.clone();
            distinct.sort_unstable();
            distinct.dedup();
            prop_assert_eq!(s.len(), distinct.len());
            for sp in &s {
                // The test set is exactly the frames of its group: no group is cut.
                let want: Vec<u64> = f
                    .iter()
                    .filter(|(_, v)| v.as_deref() == Some(sp.name.as_str()))
                    .map(|(i, _)| *i)
                    .collect();
                prop_assert_eq!(&sp.test, &want);
            }
        }

        #[test]
        fn kfold_partitions(n in 2usize..40, k in 2usize..8) {
            let ids: Vec<u64> = (0..n as u64).map(|i| i * 7 + 2).collect();
            let mut folds = vec![Vec::new(); k];
            for (i, id) in ids.iter().enumerate() {
                folds[i % k].push(*id);
            }
            let s = kfold(&ids, &folds);
            prop_assert_eq!(s.len(), k.min(n));
            check_partition(&ids, &s);
        }
    }
}
