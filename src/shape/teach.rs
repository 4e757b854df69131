//! Teaching the shape family a new class from a few views (issue 28, item 3): a classifier of
//! the taught class against everything else, on the shape descriptor.
//!
//! The shipped classes share one JointBoost classifier ([`super::joint`]), trained on
//! mosd-learn and procedural table tops. Adding a class to it means training it again on
//! that data, which a user teaching one object has not got. So a taught class gets its own
//! classifier, one against the rest (GentleBoost, [`super::train::train_shape`] with one
//! class): its examples are the segments of the views that match the object, and "the rest"
//! is everything else, from two sources:
//! - the views' other segments (the table's clutter, the object's own pieces);
//! - the segments of procedural table tops of every shipped class (the caller renders them:
//!   `synth` is not a layer this module may import), each relabelled as background
//!   ([`as_rest`]). Without them the classifier would only learn "an object, not the
//!   table", and would claim every mug and box.
//!
//! Pure: the caller segments the frames ([`super::train::samples_per_frame`]).

use super::joint::JointError;
use super::train::{train_shape, ShapeReport, ShapeSample, ShapeTrainParams};
use super::ShapeModel;

/// Samples of other objects as the rest of a taught class `class`: every label becomes
/// background, except the examples of a class named `class` itself (a user teaching their
/// own "mug"), which are left out: they are neither the taught object nor surely not it.
pub fn as_rest(samples: impl IntoIterator<Item = ShapeSample>, class: &str) -> Vec<ShapeSample> {
    samples
        .into_iter()
        .filter(|s| s.class.as_deref() != Some(class))
        .map(|s| ShapeSample { class: None, ..s })
        .collect()
}

/// Why a shape model could not be taught.
#[derive(Debug, thiserror::Error)]
pub enum TeachShapeError {
    /// No segment of the views matched the object's box.
    #[error("no segment of the views matches the object (IoU ≥ {pos_iou} with its box)")]
    NoExample {
        /// The IoU an example needs.
        pos_iou: f32,
    },
    /// The classifier could not be trained.
    #[error("training the shape classifier: {0}")]
    Train(#[from] JointError),
}

/// The shape model of `class`: its examples among `views` (the views' samples: segments
/// labelled `class`, or background) against the rest of them and `rest` (background
/// only, see [`as_rest`]). Trained by [`train_shape`] with `p`; the size prior is fitted on
/// the examples, widened by `p.category_spread`.
pub fn teach_shape(
    views: &[ShapeSample],
    rest: &[ShapeSample],
    class: &str,
    p: &ShapeTrainParams,
) -> Result<(ShapeModel, ShapeReport), TeachShapeError> {
    if !views.iter().any(|s| s.class.as_deref() == Some(class)) {
        return Err(TeachShapeError::NoExample { pos_iou: p.pos_iou });
    }
    let samples: Vec<ShapeSample> = views
        .iter()
        .map(|s| ShapeSample {
            class: s.class.clone().filter(|c| c == class),
            ..s.clone()
        })
        .chain(rest.iter().map(|s| ShapeSample {
            class: None,
            ..s.clone()
        }))
        .collect();
    let (models, report) = train_shape(&samples, p)?;
    let model = models
        .into_iter()
        .find(|m| m.class == class)
        .expect("train_shape makes a model of every class with an example");
    Ok((model, report))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::shape::{LARGEST, N_SHAPE};

    /// A scale-free descriptor value (a proportion).
    const F: usize = 6;

    /// A sample whose value `F` is `v` (and whose largest dimension is 0.1 m).
    fn sample(v: f32, class: Option<&str>) -> ShapeSample {
        let mut x = [0.0f32; N_SHAPE];
        x[F] = v;
        x[LARGEST] = 0.1;
        ShapeSample {
            x,
            class: class.map(str::to_string),
            weight: 1.0,
        }
    }

    #[test]
    fn the_rest_is_background_and_a_class_of_the_taught_name_is_left_out() {
        let rest = as_rest(
            vec![
                sample(0.1, Some("mug")),
                sample(0.2, Some("box")),
                sample(0.3, None),
            ],
            "mug",
        );
        assert_eq!(rest.len(), 2);
        assert!(rest.iter().all(|s| s.class.is_none()));
        assert_eq!(rest[0].x[F], 0.2);
    }

    #[test]
    fn a_taught_class_is_told_from_the_other_objects_not_only_from_the_table() {
        // The views: the object (value 0.8) and the table's clutter (0.0). The rest: other
        // objects (0.6–0.68), which the views never show.
        let mut views: Vec<ShapeSample> = (0..12)
            .map(|i| sample(0.8 + 0.01 * i as f32, Some("widget")))
            .collect();
        views.extend((0..12).map(|i| sample(0.01 * i as f32, None)));
        let others: Vec<ShapeSample> = (0..40)
            .map(|i| sample(0.6 + 0.002 * i as f32, Some("box")))
            .collect();
        let p = ShapeTrainParams {
            depth_noise_copies: 0,
            ..ShapeTrainParams::default()
        };
        let (m, rep) =
            teach_shape(&views, &as_rest(others.clone(), "widget"), "widget", &p).unwrap();
        assert_eq!(m.class, "widget");
        assert_eq!(rep.examples.get("widget"), Some(&12));
        let prob = |v: f32| m.stumps.probability(&sample(v, None).x);
        assert!(prob(0.85) > 0.8, "the object: {}", prob(0.85));
        assert!(prob(0.65) < 0.2, "another object: {}", prob(0.65));
        assert!(prob(0.05) < 0.2, "the table: {}", prob(0.05));
        // Without the rest, the other objects are not told apart.
        let (alone, _) = teach_shape(&views, &[], "widget", &p).unwrap();
        assert!(alone.stumps.probability(&sample(0.65, None).x) > 0.5);
        // Views without an example of the class fail by name.
        let none: Vec<ShapeSample> = views
            .iter()
            .filter(|s| s.class.is_none())
            .cloned()
            .collect();
        assert!(matches!(
            teach_shape(&none, &[], "widget", &p),
            Err(TeachShapeError::NoExample { .. })
        ));
    }
}
