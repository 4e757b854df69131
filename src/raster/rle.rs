//! COCO run-length encoding (RLE) of binary masks, bit-compatible with pycocotools.
//!
//! A mask of `height × width` pixels is read in column-major (Fortran) order — down the first
//! column, then down the second, … — and stored as the lengths of its alternating runs, the
//! first run counting zeros (so it is `0` when the first pixel is set). This is the
//! uncompressed form, [`Rle::counts`].
//!
//! The compressed form ([`Rle::to_coco_string`], [`Rle::from_coco_string`]) is the `counts`
//! string of a COCO annotation, as written by `rleToString` in cocoapi's `maskApi.c`: every
//! count from the fourth on is replaced by its difference to the count two places before it
//! (a run of zeros against the previous run of zeros, ones against ones), and each resulting
//! signed number is written least-significant first in 5-bit groups, one character per group:
//! the character is `48 + group`, plus `0x20` when another group follows. The last group's bit
//! `0x10` is the sign. So every character lies in `'0'..='o'`.
//!
//! Nothing here does I/O, and nothing depends on serde: the caller wraps
//! `{"size": [height, width], "counts": rle.to_coco_string()}` as it likes.

/// A binary mask as COCO run lengths.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Rle {
    /// Rows of the mask.
    pub height: usize,
    /// Columns of the mask.
    pub width: usize,
    /// Run lengths in column-major order, alternating zeros and ones, zeros first.
    ///
    /// A run may be `0` (the first one, when the first pixel is set; or as a filler that lets
    /// a run longer than `u32::MAX` be split). The counts of a well-formed RLE add up to
    /// `height * width`.
    pub counts: Vec<u32>,
}

/// Why a compressed COCO counts string could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RleError {
    /// A character outside `'0'..='o'`.
    #[error("invalid character {ch:?} at byte {pos} of the RLE counts string: COCO RLE uses only the characters '0' to 'o'")]
    InvalidChar {
        /// Byte offset in the string.
        pos: usize,
        /// The offending character.
        ch: char,
    },
    /// The string ends in the middle of a number (its last character has the continuation bit).
    #[error("the RLE counts string ends inside the number that starts at byte {pos}: its last character has the continuation bit 0x20 set")]
    Truncated {
        /// Byte offset where the unfinished number starts.
        pos: usize,
    },
    /// A number spans more characters than any 32-bit count can need.
    #[error("the number at byte {pos} of the RLE counts string is longer than {MAX_CHUNKS} characters, too long for a 32-bit run length")]
    NumberTooLong {
        /// Byte offset where the number starts.
        pos: usize,
    },
    /// A decoded run length is negative or does not fit in 32 bits.
    #[error(
        "run {index} of the RLE decodes to {value}, outside the run-length range 0..=4294967295"
    )]
    CountOutOfRange {
        /// Index of the run.
        index: usize,
        /// The value it decodes to.
        value: i64,
    },
    /// The runs do not cover exactly `height × width` pixels.
    #[error("the RLE runs cover {covered} pixels but a {height}x{width} (height x width) mask has {expected}")]
    SizeMismatch {
        /// Sum of the decoded run lengths.
        covered: u128,
        /// Requested rows.
        height: usize,
        /// Requested columns.
        width: usize,
        /// `height * width`.
        expected: u128,
    },
}

/// Characters per number at most: 7 × 5 = 35 signed bits hold any difference of two `u32`s.
const MAX_CHUNKS: usize = 7;
/// The character value of group `0`.
const CHAR_OFFSET: u8 = 48;
/// Continuation bit of a character group.
const MORE: u8 = 0x20;
/// Sign bit of the last group.
const SIGN: u8 = 0x10;
/// Payload bits of a group.
const GROUP: u8 = 0x1f;

/// Accumulates alternating runs, zeros first, splitting any run longer than `u32::MAX`.
#[derive(Default)]
struct Runs {
    counts: Vec<u32>,
    /// The value of the run being accumulated.
    value: bool,
    /// Its length so far.
    len: u32,
}

impl Runs {
    /// Appends `n` pixels of `value`.
    fn push(&mut self, value: bool, mut n: usize) {
        if n == 0 {
            return;
        }
        if value != self.value {
            self.counts.push(self.len);
            self.value = value;
            self.len = 0;
        }
        loop {
            let room = (u32::MAX - self.len) as usize;
            if n <= room {
                self.len += n as u32;
                return;
            }
            // A full run, an empty run of the other value, and carry on with this value.
            self.counts.push(u32::MAX);
            self.counts.push(0);
            n -= room;
            self.len = 0;
        }
    }

    /// The counts, the last run included (a lone `0` for an empty mask, as pycocotools does).
    fn finish(mut self) -> Vec<u32> {
        self.counts.push(self.len);
        self.counts
    }
}

/// The RLE of a row-major mask (`mask[y * width + x]`), as pycocotools' `mask.encode` gives it.
///
/// # Panics
/// If `mask.len() != width * height`.
pub fn encode(mask: &[bool], width: usize, height: usize) -> Rle {
    encode_crop(mask, 0, 0, width, height, width, height)
}

/// The RLE of a `width × height` mask that is empty except inside a box: `crop` is the box's
/// mask, row-major (`crop[(y - y0) * crop_w + (x - x0)]`), with its top-left corner at column
/// `x0`, row `y0` of the full image.
///
/// The full image is never allocated. Any part of the box outside the image is dropped.
///
/// # Panics
/// If `crop.len() != crop_w * crop_h`.
pub fn encode_crop(
    crop: &[bool],
    x0: usize,
    y0: usize,
    crop_w: usize,
    crop_h: usize,
    width: usize,
    height: usize,
) -> Rle {
    assert_eq!(
        Some(crop.len()),
        crop_w.checked_mul(crop_h),
        "mask length must equal its width times its height ({crop_w} x {crop_h})"
    );
    let xs = x0.min(width);
    let xe = x0.saturating_add(crop_w).min(width);
    let ys = y0.min(height);
    let ye = y0.saturating_add(crop_h).min(height);
    let mut runs = Runs::default();
    // Columns left of the box, then each column through the box, then the columns right of it.
    runs.push(false, xs * height);
    for x in xs..xe {
        runs.push(false, ys);
        for y in ys..ye {
            runs.push(crop[(y - y0) * crop_w + (x - x0)], 1);
        }
        runs.push(false, height - ye);
    }
    runs.push(false, (width - xe) * height);
    Rle {
        height,
        width,
        counts: runs.finish(),
    }
}

impl Rle {
    /// The compressed COCO `counts` string, exactly as pycocotools writes it.
    pub fn to_coco_string(&self) -> String {
        let mut s = String::with_capacity(self.counts.len() * 2);
        for (i, &count) in self.counts.iter().enumerate() {
            let mut x = i64::from(count);
            if i > 2 {
                x -= i64::from(self.counts[i - 2]);
            }
            loop {
                let mut c = (x & i64::from(GROUP)) as u8;
                x >>= 5;
                let more = if c & SIGN != 0 { x != -1 } else { x != 0 };
                if more {
                    c |= MORE;
                }
                s.push(char::from(c + CHAR_OFFSET));
                if !more {
                    break;
                }
            }
        }
        s
    }

    /// Reads a compressed COCO `counts` string for a `height × width` mask.
    ///
    /// Stricter than pycocotools, which reads anything: every character must be in
    /// `'0'..='o'`, the last number must be complete, each run must fit in a `u32`, and the
    /// runs must cover exactly `height * width` pixels.
    pub fn from_coco_string(s: &str, height: usize, width: usize) -> Result<Rle, RleError> {
        let bytes = s.as_bytes();
        let mut counts: Vec<u32> = Vec::new();
        let mut covered: u128 = 0;
        let mut p = 0;
        while p < bytes.len() {
            let start = p;
            let mut x: i64 = 0;
            let mut k = 0;
            loop {
                let Some(&b) = bytes.get(p) else {
                    return Err(RleError::Truncated { pos: start });
                };
                if !(CHAR_OFFSET..CHAR_OFFSET + 64).contains(&b) {
                    // Report the whole (possibly multi-byte) character.
                    let ch = s[p..].chars().next().unwrap_or(char::REPLACEMENT_CHARACTER);
                    return Err(RleError::InvalidChar { pos: p, ch });
                }
                if k == MAX_CHUNKS {
                    return Err(RleError::NumberTooLong { pos: start });
                }
                let c = b - CHAR_OFFSET;
                x |= i64::from(c & GROUP) << (5 * k);
                p += 1;
                k += 1;
                if c & MORE == 0 {
                    if c & SIGN != 0 {
                        x |= -1i64 << (5 * k);
                    }
                    break;
                }
            }
            let index = counts.len();
            if index > 2 {
                x += i64::from(counts[index - 2]);
            }
            let count =
                u32::try_from(x).map_err(|_| RleError::CountOutOfRange { index, value: x })?;
            covered += u128::from(count);
            counts.push(count);
        }
        let expected = height as u128 * width as u128;
        if covered != expected {
            return Err(RleError::SizeMismatch {
                covered,
                height,
                width,
                expected,
            });
        }
        Ok(Rle {
            height,
            width,
            counts,
        })
    }

    /// The mask, row-major (`[y * width + x]`), `width * height` long.
    ///
    /// Never panics: if the counts (public, so possibly hand-made) cover fewer pixels than the
    /// image, the rest stays unset; runs past the end of the image are ignored.
    pub fn decode(&self) -> Vec<bool> {
        let (w, h) = (self.width, self.height);
        let total = w * h;
        let mut mask = vec![false; total];
        let mut p = 0usize; // column-major position
        for (i, &count) in self.counts.iter().enumerate() {
            let end = p.saturating_add(count as usize).min(total);
            if i % 2 == 1 {
                for q in p..end {
                    mask[(q % h) * w + q / h] = true;
                }
            }
            p = end;
            if p == total {
                break;
            }
        }
        mask
    }

    /// Number of set pixels: the sum of the runs of ones.
    pub fn area(&self) -> u64 {
        self.counts
            .iter()
            .skip(1)
            .step_by(2)
            .map(|&c| u64::from(c))
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    // Expected strings and counts were produced once with pycocotools 2.0 (numpy 2.x) in a
    // throwaway venv (`python3 -m venv /tmp/rlevenv && /tmp/rlevenv/bin/pip install pycocotools
    // numpy`), by this snippet; the tests do not need Python.
    //
    //     import numpy as np
    //     from pycocotools import mask as mu
    //     def enc(m):
    //         r = mu.encode(np.asfortranarray(m.astype(np.uint8)))
    //         return r["size"], r["counts"].decode(), int(mu.area(r))
    //     zeros = np.zeros((3, 4))          # height 3, width 4
    //     ones = np.ones((3, 4))
    //     blobs = np.array([[c == "#" for c in row] for row in BLOBS])  # height 5, width 7
    //     big = np.zeros((20, 30))          # height 20, width 30
    //     big[2:18, 3:12] = 1
    //     big[:, 15:25] = 1
    //     big[5, 27] = 1
    //     big[19, 29] = 1
    //     for name, m in [("zeros", zeros), ("ones", ones), ("blobs", blobs), ("big", big)]:
    //         print(name, *enc(m))
    //
    // which printed
    //
    //     zeros [3, 4] < 0
    //     ones [3, 4] 0< 12
    //     blobs [5, 7] 02303O10L2NN30 11
    //     big [20, 30] n1`04000000000000000j1h5_OiI80 346
    //
    // The uncompressed counts below are the column-major runs of the same masks.

    /// The 5×7 blob mask, one string a row.
    const BLOBS: [&str; 5] = ["##...#.", "##..##.", ".....#.", "..#....", ".....##"];

    fn from_rows(rows: &[&str]) -> (Vec<bool>, usize, usize) {
        let width = rows[0].len();
        let mask = rows
            .iter()
            .flat_map(|r| r.chars().map(|c| c == '#'))
            .collect();
        (mask, width, rows.len())
    }

    fn big() -> Vec<bool> {
        let (w, h) = (30, 20);
        let mut m = vec![false; w * h];
        for y in 0..h {
            for x in 0..w {
                m[y * w + x] = ((2..18).contains(&y) && (3..12).contains(&x))
                    || (15..25).contains(&x)
                    || (y, x) == (5, 27)
                    || (y, x) == (19, 29);
            }
        }
        m
    }

    /// Encodes, checks counts, string, area, and that both ways back give the mask.
    fn check_vector(mask: &[bool], w: usize, h: usize, counts: &[u32], coco: &str, area: u64) {
        let rle = encode(mask, w, h);
        assert_eq!((rle.height, rle.width), (h, w));
        assert_eq!(rle.counts, counts);
        assert_eq!(rle.to_coco_string(), coco);
        assert_eq!(rle.area(), area);
        assert_eq!(rle.decode(), mask);
        assert_eq!(Rle::from_coco_string(coco, h, w), Ok(rle));
    }

    #[test]
    fn pycocotools_all_zeros_3x4() {
        check_vector(&[false; 12], 4, 3, &[12], "<", 0);
    }

    #[test]
    fn pycocotools_all_ones_3x4() {
        check_vector(&[true; 12], 4, 3, &[0, 12], "0<", 12);
    }

    #[test]
    fn pycocotools_blobs_5x7() {
        let (mask, w, h) = from_rows(&BLOBS);
        let counts = [0, 2, 3, 2, 6, 1, 7, 1, 3, 3, 1, 1, 4, 1];
        check_vector(&mask, w, h, &counts, "02303O10L2NN30", 11);
    }

    #[test]
    fn pycocotools_big_runs_20x30() {
        let mut counts = vec![62];
        for _ in 0..8 {
            counts.extend([16, 4]);
        }
        counts.extend([16, 62, 200, 45, 1, 53, 1]);
        let coco = "n1`04000000000000000j1h5_OiI80";
        check_vector(&big(), 30, 20, &counts, coco, 346);
    }

    #[test]
    fn empty_image() {
        let rle = encode(&[], 0, 0);
        assert_eq!(rle.counts, [0]);
        assert_eq!(rle.to_coco_string(), "0");
        assert!(rle.decode().is_empty());
        assert_eq!(
            Rle::from_coco_string("0", 0, 5),
            Ok(Rle { width: 5, ..rle })
        );
        assert!(Rle::from_coco_string("", 3, 0).unwrap().counts.is_empty());
    }

    #[test]
    #[should_panic(expected = "mask length")]
    fn encode_panics_on_wrong_length() {
        encode(&[false; 11], 4, 3);
    }

    #[test]
    fn crop_matches_full_image() {
        let (crop, cw, ch) = from_rows(&BLOBS);
        let (w, h) = (12, 9);
        for (x0, y0) in [(0, 0), (3, 2), (5, 4), (8, 6), (12, 9), (40, 1)] {
            let mut full = vec![false; w * h];
            for y in y0..(y0 + ch).min(h) {
                for x in x0..(x0 + cw).min(w) {
                    full[y * w + x] = crop[(y - y0) * cw + (x - x0)];
                }
            }
            let rle = encode_crop(&crop, x0, y0, cw, ch, w, h);
            assert_eq!(rle, encode(&full, w, h), "box at ({x0}, {y0})");
            assert_eq!(rle.counts.iter().map(|&c| c as usize).sum::<usize>(), w * h);
        }
    }

    #[test]
    fn long_runs_are_split() {
        let mut runs = Runs::default();
        runs.push(false, u32::MAX as usize + 5);
        runs.push(true, 2);
        assert_eq!(runs.finish(), [u32::MAX, 0, 5, 2]);
        let rle = Rle {
            height: 1,
            width: u32::MAX as usize + 7,
            counts: vec![u32::MAX, 0, 5, 2],
        };
        let s = rle.to_coco_string();
        assert_eq!(Rle::from_coco_string(&s, rle.height, rle.width), Ok(rle));
    }

    #[test]
    fn decode_tolerates_inconsistent_counts() {
        let short = Rle {
            height: 2,
            width: 2,
            counts: vec![1, 1],
        };
        assert_eq!(short.decode(), [false, false, true, false]);
        let long = Rle {
            counts: vec![3, 9, 9],
            ..short
        };
        assert_eq!(long.decode(), [false, false, false, true]);
    }

    #[test]
    fn string_errors_name_the_problem() {
        let err = Rle::from_coco_string("02 3", 5, 7).unwrap_err();
        assert_eq!(err, RleError::InvalidChar { pos: 2, ch: ' ' });
        assert!(err.to_string().contains("invalid character ' ' at byte 2"));

        let err = Rle::from_coco_string("0é", 5, 7).unwrap_err();
        assert_eq!(err, RleError::InvalidChar { pos: 1, ch: 'é' });

        // 'n' = 48 + 0x3e has the continuation bit.
        let err = Rle::from_coco_string("0<n", 3, 4).unwrap_err();
        assert_eq!(err, RleError::Truncated { pos: 2 });
        assert!(err.to_string().contains("continuation bit"));

        let err = Rle::from_coco_string("PPPPPPP0", 3, 4).unwrap_err();
        assert_eq!(err, RleError::NumberTooLong { pos: 0 });

        // 'O' = 48 + 0x1f: the single group -1.
        let err = Rle::from_coco_string("0O", 3, 4).unwrap_err();
        assert_eq!(
            err,
            RleError::CountOutOfRange {
                index: 1,
                value: -1
            }
        );
        assert!(err.to_string().contains("run 1"));

        let err = Rle::from_coco_string("0<", 3, 5).unwrap_err();
        assert_eq!(
            err,
            RleError::SizeMismatch {
                covered: 12,
                height: 3,
                width: 5,
                expected: 15
            }
        );
        assert!(err.to_string().contains("cover 12 pixels but a 3x5"));
    }

    /// A random mask of up to 40×40 pixels, as `(mask, width, height)`.
    fn any_mask() -> impl Strategy<Value = (Vec<bool>, usize, usize)> {
        (0usize..=40, 0usize..=40).prop_flat_map(|(w, h)| {
            // Mix sparse, dense and balanced masks so that runs of all lengths appear.
            (0u32..=100)
                .prop_flat_map(move |pct| {
                    proptest::collection::vec((0u32..100).prop_map(move |r| r < pct), w * h)
                })
                .prop_map(move |m| (m, w, h))
        })
    }

    proptest! {
        #[test]
        fn decode_inverts_encode((mask, w, h) in any_mask()) {
            let rle = encode(&mask, w, h);
            prop_assert_eq!(rle.counts.iter().map(|&c| c as usize).sum::<usize>(), w * h);
            prop_assert_eq!(rle.area(), mask.iter().filter(|&&b| b).count() as u64);
            prop_assert_eq!(rle.decode(), mask);
        }

        #[test]
        fn string_round_trip((mask, w, h) in any_mask()) {
            let rle = encode(&mask, w, h);
            let s = rle.to_coco_string();
            prop_assert!(s.bytes().all(|b| (b'0'..=b'o').contains(&b)));
            prop_assert_eq!(Rle::from_coco_string(&s, h, w), Ok(rle));
        }

        #[test]
        fn string_round_trip_any_counts(counts in proptest::collection::vec(any::<u32>(), 0..12)) {
            let total: u64 = counts.iter().map(|&c| u64::from(c)).sum();
            let rle = Rle { height: 1, width: total as usize, counts };
            let s = rle.to_coco_string();
            prop_assert_eq!(Rle::from_coco_string(&s, 1, rle.width), Ok(rle));
        }
    }
}
