//! `depthprior build-models`: rebuild every shipped model from a dataset, deterministically:
//! chamfer models, boosted cascades and shape models.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use depthprior::boost::train::{train, NoProgress, TrainParams};
use depthprior::dataset::Dataset;
use depthprior::detect::calibration::{CalibrationInput, ScoreCalibration};
use depthprior::model::boost_file::to_json;
use depthprior::model::chamfer_file::{to_file, validate};
use depthprior::model::score_calibration_json;
use depthprior::model::shape_file::to_json as shape_to_json;
use depthprior::shape::train::train_shape;
use serde_json::json;

use depthprior::chamfer::build::{build_models, BuildOptions};

use super::common::{boost_images, support_planes, training_set};

/// Build calibrated models from every frame of a dataset: a chamfer model per class, a
/// boosted cascade per class with enough boxes, and a shape model per class.
#[derive(clap::Args, Debug)]
pub struct BuildModelsArgs {
    /// Dataset directory (COCO with depth, with instance masks).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Output directory; writes `<class>.chamfer.json`, `<class>.boost.json` and
    /// `<class>.shape.json`.
    #[arg(long, default_value = "models")]
    pub out: PathBuf,
    /// Only these classes (default: every class with a box).
    #[arg(long, num_args = 1..)]
    pub classes: Vec<String>,
    /// Views per class (each also mirrored).
    #[arg(long, default_value_t = 8)]
    pub views: usize,
    /// Floor of σ_s as a fraction of μ_s.
    #[arg(long, default_value_t = 0.25)]
    pub sigma_floor: f32,
    /// Also train a boosted cascade (`<class>-boost`, default training settings) for every
    /// class with at least this many boxes; 0 = none.
    #[arg(long, default_value_t = 40)]
    pub boost_min_boxes: usize,
    /// Feature pool of the boosted cascades: `pool-v1` (paper 001's) or `pool-v2` (with the
    /// depth-shape features).
    #[arg(long, default_value = "pool-v1")]
    pub boost_layout: depthprior::boost::features::PoolLayout,
    /// The families to build (comma-separated: chamfer, boost, shape); the others' files in
    /// `--out` are left as they are.
    #[arg(long, value_delimiter = ',', default_value = "chamfer,boost,shape")]
    pub families: Vec<String>,
    /// Give the shape classifier the segments' sizes too (see `eval --shape-sized`).
    #[arg(long)]
    pub shape_sized: bool,
    /// Boosting rounds of the shape classifier.
    #[arg(long, default_value_t = depthprior::shape::joint::JointParams::default().rounds)]
    pub shape_rounds: usize,
    /// Bags of the shape classifier (subagging: the mean of K classifiers, each trained on
    /// all samples but a different K-th; 1 = one classifier).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u16).range(1..=32))]
    pub shape_bags: u16,
    /// Also train the shape classifier on every frame of this dataset: the procedural
    /// table tops that `models/rebuild.sh` renders with `synth --tabletop dense`, so that
    /// a class is learned from its category's range of sizes and proportions, not only from
    /// the one or two instances the real frames show (issue 27).
    #[arg(long)]
    pub shape_train_extra: Option<PathBuf>,
    /// With --shape-train-extra: at most this many of its samples, drawn evenly over them.
    #[arg(long, requires = "shape_train_extra")]
    pub shape_train_extra_max: Option<usize>,
    /// With --shape-train-extra: every one of its samples, each weighted N / (their number)
    /// when there are more than N, so that together they count as N real samples.
    #[arg(
        long,
        requires = "shape_train_extra",
        conflicts_with = "shape_train_extra_max"
    )]
    pub shape_train_extra_weigh_as: Option<usize>,
    /// With --shape-train-extra: fit each class's size prior on that dataset's segments
    /// alone (the procedural table tops: the category's range of sizes), not on the real
    /// instances; a class it has no example of keeps the prior of its own examples
    /// (issue 27, item 3).
    #[arg(long, requires = "shape_train_extra")]
    pub shape_priors_from_extra: bool,
    /// The scene stage's learned grouping (a `grouping.json`, from `train-grouping`) that the
    /// shape family's training segments are found with: the one the models will be served
    /// with, so that they learn from the hypotheses serving offers.
    #[arg(long)]
    pub grouping: Option<PathBuf>,
    /// Per-model score calibrations to embed, from
    /// `eval --folds K --fit-score-calibration FILE` (models absent from them stay raw);
    /// several files are merged, a later file's entry replacing an earlier one's.
    #[arg(long, num_args = 1..)]
    pub score_calibration: Vec<PathBuf>,
}

/// The `models` map of a score-calibration file, validated.
/// The calibrations under `key` (`models`: required; `models_no_depth`: optional, empty when
/// absent) of a file written by `eval --fit-score-calibration`.
fn read_calibrations(p: &Path, key: &str) -> Result<BTreeMap<String, ScoreCalibration>, String> {
    let v: serde_json::Value = serde_json::from_slice(&super::common::read(p)?)
        .map_err(|e| format!("{}: {e}", p.display()))?;
    let models = match v.get(key) {
        None if key != "models" => return Ok(BTreeMap::new()),
        m => m
            .and_then(|m| m.as_object())
            .ok_or_else(|| format!("{}: needs an object `{key}`", p.display()))?,
    };
    models
        .iter()
        .map(|(name, c)| {
            let num = |k: &str| c.get(k).and_then(|x| x.as_f64()).map(|x| x as f32);
            let input = match c.get("input").and_then(|x| x.as_str()) {
                None => CalibrationInput::Score,
                Some(i) => CalibrationInput::parse(i).ok_or_else(|| {
                    format!(
                        "{}: {key}.{name}.input must be \"score\" or \"appearance\" (got {i:?})",
                        p.display()
                    )
                })?,
            };
            num("a")
                .zip(num("b"))
                .and_then(|(a, b)| ScoreCalibration::new(a, b))
                .map(|c| (name.clone(), c.with_input(input)))
                .ok_or_else(|| format!("{}: {key}.{name} needs finite a and b ≥ 0.05", p.display()))
        })
        .collect()
}

/// Run the subcommand.
pub fn run(a: BuildModelsArgs) -> Result<(), String> {
    for f in &a.families {
        if !["chamfer", "boost", "shape"].contains(&f.as_str()) {
            return Err(format!(
                "--families: unknown family {f:?} (chamfer, boost, shape)"
            ));
        }
    }
    let family = |f: &str| a.families.iter().any(|x| x == f);
    let ds = Dataset::load(&a.dataset).map_err(|e| e.to_string())?;
    let data = training_set(&ds)?;
    let ids: Vec<u64> = ds.images.iter().map(|r| r.id).collect();
    let classes = if a.classes.is_empty() {
        data.classes_in(&ids)
    } else {
        a.classes.clone()
    };
    let opts = BuildOptions {
        views: a.views,
        sigma_floor_frac: a.sigma_floor,
        ..BuildOptions::default()
    };
    let models = if family("chamfer") {
        let built = build_models(&data, &ids, &classes, &opts);
        for n in &built.notes {
            eprintln!("{n}");
        }
        built.models
    } else {
        Vec::new()
    };
    let (mut cals, mut cals_nd) = (BTreeMap::new(), BTreeMap::new());
    for p in &a.score_calibration {
        cals.extend(read_calibrations(p, "models")?);
        cals_nd.extend(read_calibrations(p, "models_no_depth")?);
    }
    let command = format!(
        "depthprior build-models --dataset {} --out {} --families {} --views {} --sigma-floor {} --boost-min-boxes {}{} --shape-rounds {}{}{}{}{}{}",
        a.dataset.display(),
        a.out.display(),
        a.families.join(","),
        a.views,
        a.sigma_floor,
        a.boost_min_boxes,
        // Named only when not the default, so the other families' files keep their command.
        if a.boost_layout == depthprior::boost::features::PoolLayout::default() {
            String::new()
        } else {
            format!(" --boost-layout {}", a.boost_layout.name())
        },
        a.shape_rounds,
        if a.shape_bags > 1 {
            format!(" --shape-bags {}", a.shape_bags)
        } else {
            String::new()
        },
        if a.shape_sized { " --shape-sized" } else { "" },
        match (
            &a.shape_train_extra,
            a.shape_train_extra_max,
            a.shape_train_extra_weigh_as
        ) {
            (None, _, _) => String::new(),
            (Some(d), None, None) => format!(" --shape-train-extra {}", d.display()),
            (Some(d), Some(m), _) => format!(
                " --shape-train-extra {} --shape-train-extra-max {m}",
                d.display()
            ),
            (Some(d), None, Some(n)) => format!(
                " --shape-train-extra {} --shape-train-extra-weigh-as {n}",
                d.display()
            ),
        },
        if a.shape_priors_from_extra {
            " --shape-priors-from-extra"
        } else {
            ""
        },
        if a.score_calibration.is_empty() {
            String::new()
        } else {
            format!(
                " --score-calibration {}",
                a.score_calibration
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(" ")
            )
        }
    );
    std::fs::create_dir_all(&a.out).map_err(|e| format!("{}: {e}", a.out.display()))?;
    for m in &models {
        let prov = json!({
            "source": a.dataset.display().to_string(),
            "frames": ids.len(),
            "command": command,
        });
        let mut f = to_file(&m.class, "1", m, prov);
        f.score_calibration = cals.get(&m.class).map(score_calibration_json);
        f.score_calibration_no_depth = cals_nd.get(&m.class).map(score_calibration_json);
        let path = a.out.join(format!("{}.chamfer.json", m.class));
        validate(&path.display().to_string(), &f).map_err(|e| e.to_string())?;
        std::fs::write(&path, serde_json::to_string(&f).expect("json"))
            .map_err(|e| format!("{}: {e}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    if family("shape") {
        write_shapes(&a, &data, &ids, &classes, &command, &cals)?;
    }
    if family("boost") && a.boost_min_boxes > 0 {
        let planes = support_planes(&ds, &data, 1)?;
        for class in &classes {
            let images = boost_images(&data, &planes, class, &ids);
            let n: usize = images.iter().map(|i| i.boxes.len()).sum();
            if n < a.boost_min_boxes {
                eprintln!(
                    "{class}: {n} boxes < --boost-min-boxes {}: no boosted cascade",
                    a.boost_min_boxes
                );
                continue;
            }
            let p = TrainParams {
                layout: a.boost_layout,
                ..TrainParams::default()
            };
            let (model, rep) =
                train(&images, class, &p, &NoProgress).map_err(|e| format!("{class}: {e}"))?;
            let name = format!("{class}-boost");
            let training = json!({
                "source": a.dataset.display().to_string(),
                "frames": images.len(),
                "boxes": n,
                "command": command,
                "positives": rep.positives,
                "mined": rep.mined,
                "stumps": rep.stumps,
                "distinct_features": rep.distinct_features,
                "final_train_tpr": rep.final_tpr,
                "params": "depthprior train defaults (TrainParams::default), seed 1",
                "feature_layout": a.boost_layout.name(),
            });
            let mut doc = to_json(&model, &name, "1", training);
            if let Some(c) = cals.get(&name) {
                doc["score_calibration"] = score_calibration_json(c);
            }
            if let Some(c) = cals_nd.get(&name) {
                doc["score_calibration_no_depth"] = score_calibration_json(c);
            }
            let path = a.out.join(format!("{class}.boost.json"));
            let text = serde_json::to_string(&doc).expect("json");
            // Round trip through the loader: what is written must load.
            depthprior::model::parse_model(&path.display().to_string(), text.as_bytes())
                .map_err(|e| e.to_string())?;
            std::fs::write(&path, text).map_err(|e| format!("{}: {e}", path.display()))?;
            eprintln!(
                "wrote {} ({n} boxes, {} stumps, {} features)",
                path.display(),
                rep.stumps,
                rep.distinct_features
            );
        }
    }
    Ok(())
}

/// Train the shape family on every frame (support planes by RANSAC, as a request without a
/// plane gets them) and write `<class>.shape.json` for each of `classes` it has examples of.
fn write_shapes(
    a: &BuildModelsArgs,
    data: &depthprior::chamfer::build::TrainingSet,
    ids: &[u64],
    classes: &[String],
    command: &str,
    cals: &BTreeMap<String, ScoreCalibration>,
) -> Result<(), String> {
    let mut p = super::eval::shape_params(
        a.shape_sized,
        a.shape_rounds,
        depthprior::shape::train::ShapeTrainParams::default().depth_noise_copies,
    );
    p.bags = a.shape_bags as usize;
    if let Some(g) = &a.grouping {
        p.scene.segments.grouping =
            Some(depthprior::model::load_grouping(g).map_err(|e| format!("--grouping: {e}"))?);
    }
    let mut samples = super::eval::shape_samples(data, &std::collections::HashMap::new(), ids, &p);
    let real = samples.len();
    if let Some(dir) = &a.shape_train_extra {
        let extra = super::eval::extra_shape_samples(
            dir,
            a.shape_train_extra_max,
            a.shape_train_extra_weigh_as,
            &p,
        )?;
        if a.shape_priors_from_extra {
            p.given_size_priors = depthprior::shape::train::category_size_priors(&extra);
            for c in classes
                .iter()
                .filter(|c| !p.given_size_priors.contains_key(*c))
            {
                eprintln!(
                    "  shape: {c} has no procedural example: its size prior is its instances'"
                );
            }
        }
        samples.extend(extra);
    }
    let procedural = samples.len() - real;
    let (models, rep) = train_shape(&samples, &p).map_err(|e| format!("shape: {e}"))?;
    for m in models.iter().filter(|m| classes.contains(&m.class)) {
        let name = format!("{}-shape", m.class);
        let training = json!({
            "source": a.dataset.display().to_string(),
            "frames": ids.len(),
            "command": command,
            "segments": rep.samples,
            "real_segments": real,
            "procedural": a.shape_train_extra.as_ref().map(|d| json!({
                "source": d.display().to_string(),
                "segments": procedural,
                "max": a.shape_train_extra_max,
                "weigh_as": a.shape_train_extra_weigh_as,
                "rendered_by": procedural_provenance(d),
            })),
            "examples": rep.examples,
            "shared_stumps": rep.stumps,
            "distinct_features": rep.features,
            "support_planes": "RANSAC (SceneGeometry::analyse without a given plane)",
            "grouping": a.grouping.as_ref().map(|g| g.display().to_string()),
            "category_spread": p.category_spread,
            "size_priors_from": if p.given_size_priors.contains_key(&m.class) { "procedural segments" } else { "training segments" },
            "prior_floor": p.prior_floor,
            "reads_grey_texture": p.texture,
            "reads_valid_fraction": p.valid_fraction,
            "reads_box_aspect": p.box_aspect,
            "depth_gaps": {
                "max_px": p.scene.gaps.max_px,
                "max_step": p.scene.gaps.max_step,
                "slope_test_beyond": p.scene.gaps.within(p.scene.segments.depth_jump).jump,
                "at": "the scene stage's analysis resolution (scene::gaps; the descriptor's grid is the same)",
            },
            "analysis_step": "round(f / 262.5) from the focal length (scene::grid_step), for the scene stage and the descriptor",
            "max_segments": p.scene.segments.max_segments,
            "suspect_boxes": "segments on them are no sample",
            "depth_noise": {
                "copies": p.depth_noise_copies,
                "sigma": format!("copy i of {}: {} · i · z² m", p.depth_noise_copies, p.depth_noise_k),
                "hole_fraction": p.hole_fraction,
            },
            "params": format!("{:?}", p.joint),
        });
        let mut doc = shape_to_json(m, &name, "1", training);
        if let Some(c) = cals.get(&name) {
            doc["score_calibration"] = score_calibration_json(c);
        }
        let path = a.out.join(format!("{}.shape.json", m.class));
        let text = serde_json::to_string(&doc).expect("json");
        depthprior::model::parse_model(&path.display().to_string(), text.as_bytes())
            .map_err(|e| e.to_string())?;
        std::fs::write(&path, text).map_err(|e| format!("{}: {e}", path.display()))?;
        eprintln!(
            "wrote {} ({} examples of {} segments, {} of {} shared stumps)",
            path.display(),
            rep.examples.get(&m.class).copied().unwrap_or(0),
            rep.samples,
            m.stumps.stumps.len(),
            rep.stumps
        );
    }
    for c in classes {
        if !models.iter().any(|m| &m.class == c) {
            eprintln!("{c}: no segment matches a box of it: no shape model");
        }
    }
    Ok(())
}

/// How a procedural training folder was rendered, from its `annotations.json`'s `info`
/// (what `synth` writes: generator, layout, seed, frames, solids, sensor and the camera
/// ranges), so that a model file says which category solids and sensor models it learnt
/// from; `null` when the folder has no such record (a dataset not written by `synth`).
fn procedural_provenance(dir: &std::path::Path) -> serde_json::Value {
    const KEYS: [&str; 10] = [
        "generator",
        "generator_version",
        "layout",
        "seed",
        "frames",
        "solids",
        "sensor",
        "fx_range",
        "distance_range",
        "pitch_range",
    ];
    let Ok(text) = std::fs::read_to_string(dir.join("annotations.json")) else {
        return serde_json::Value::Null;
    };
    let Ok(doc) = serde_json::from_str::<serde_json::Value>(&text) else {
        return serde_json::Value::Null;
    };
    let Some(info) = doc.get("info").and_then(|i| i.as_object()) else {
        return serde_json::Value::Null;
    };
    let mut picked: serde_json::Map<String, serde_json::Value> = KEYS
        .iter()
        .filter_map(|&k| info.get(k).map(|v| (k.to_string(), v.clone())))
        .collect();
    // `synth` names the solids and the sensor only when they are not the defaults (so that
    // a default dataset stays byte-identical to the ones written before they existed).
    if info.get("generator").and_then(|g| g.as_str()) == Some("depthprior synth --tabletop") {
        for (k, default) in [("solids", "none"), ("sensor", "basic")] {
            picked
                .entry(k)
                .or_insert_with(|| serde_json::json!(default));
        }
    }
    serde_json::Value::Object(picked)
}
