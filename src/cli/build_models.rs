//! `depthprior build-models`: rebuild every shipped chamfer model from a dataset,
//! deterministically.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use depthprior::boost::train::{train, NoProgress, TrainParams};
use depthprior::dataset::Dataset;
use depthprior::detect::calibration::ScoreCalibration;
use depthprior::model::boost_file::to_json;
use depthprior::model::chamfer_file::{to_file, validate};
use depthprior::model::score_calibration_json;
use serde_json::json;

use depthprior::chamfer::build::{build_models, BuildOptions};

use super::common::{boost_images, support_planes, training_set};

/// Build a calibrated chamfer model per class from every frame of a dataset.
#[derive(clap::Args, Debug)]
pub struct BuildModelsArgs {
    /// Dataset directory (COCO with depth, with instance masks).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Output directory; writes `<class>.chamfer.json`.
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
    /// Per-model score calibrations to embed, from
    /// `eval --folds K --fit-score-calibration FILE` (models absent from it stay raw).
    #[arg(long)]
    pub score_calibration: Option<PathBuf>,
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
            num("a")
                .zip(num("b"))
                .and_then(|(a, b)| ScoreCalibration::new(a, b))
                .map(|c| (name.clone(), c))
                .ok_or_else(|| format!("{}: {key}.{name} needs finite a and b ≥ 0.05", p.display()))
        })
        .collect()
}

/// Run the subcommand.
pub fn run(a: BuildModelsArgs) -> Result<(), String> {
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
    let built = build_models(&data, &ids, &classes, &opts);
    for n in &built.notes {
        eprintln!("{n}");
    }
    let models = built.models;
    let (cals, cals_nd) = match &a.score_calibration {
        Some(p) => (
            read_calibrations(p, "models")?,
            read_calibrations(p, "models_no_depth")?,
        ),
        None => (BTreeMap::new(), BTreeMap::new()),
    };
    let command = format!(
        "depthprior build-models --dataset {} --out {} --views {} --sigma-floor {} --boost-min-boxes {}{}",
        a.dataset.display(),
        a.out.display(),
        a.views,
        a.sigma_floor,
        a.boost_min_boxes,
        a.score_calibration
            .as_ref()
            .map(|p| format!(" --score-calibration {}", p.display()))
            .unwrap_or_default()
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
    if a.boost_min_boxes > 0 {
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
            let p = TrainParams::default();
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
