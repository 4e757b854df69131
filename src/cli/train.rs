//! `depthprior train`: train a boosted cascade with geometric priors for one class of a
//! dataset and write `models/NAME.boost.json`.

use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Instant;

use depthprior::boost::features::PoolLayout;
use depthprior::boost::train::{train, Progress, TrainParams};
use depthprior::dataset::Dataset;
use depthprior::model::boost_file::to_json;
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;

use super::common::{boost_images, support_planes, training_set};

/// Arguments of `train`.
#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// Dataset directory (COCO with depth).
    #[arg(long)]
    dataset: PathBuf,
    /// Class to train.
    #[arg(long)]
    class: String,
    /// Output model file (`models/NAME.boost.json`).
    #[arg(long)]
    out: PathBuf,
    /// Model name (default: `<class>-boost`).
    #[arg(long)]
    name: Option<String>,
    /// Base window WxH in pixels (default: from the class's boxes).
    #[arg(long)]
    window: Option<String>,
    /// Cap on weak classifiers.
    #[arg(long, default_value_t = 100)]
    max_stumps: usize,
    /// Cap on weak classifiers per stage.
    #[arg(long, default_value_t = 20)]
    max_stage_stumps: usize,
    /// Fraction of positives each stage keeps.
    #[arg(long, default_value_t = 0.99)]
    target_tpr: f32,
    /// Fraction of negatives each stage may pass.
    #[arg(long, default_value_t = 0.5)]
    target_fpr: f32,
    /// Random negatives, and the most added per mining round.
    #[arg(long, default_value_t = 2000)]
    negatives: usize,
    /// Hard-negative mining rounds.
    #[arg(long, default_value_t = 3)]
    mining_rounds: usize,
    /// Jittered copies per positive.
    #[arg(long, default_value_t = 2)]
    jitter: usize,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Train only on these image ids (comma-separated; for cross-validation scripts).
    #[arg(long, value_delimiter = ',')]
    image_ids: Option<Vec<u64>>,
    /// Mask value of the support surface in the dataset's masks (mosd-learn: 1 = table);
    /// its pixels give each frame's plane. Frames without a mask use RANSAC.
    #[arg(long, default_value_t = 1)]
    plane_mask_value: u8,
    /// Feature pool: `pool-v1` (paper 001's 4116 image features) or `pool-v2` (those and
    /// 462 depth-shape features: normal orientation, depth HOG, height, relative depth).
    #[arg(long, default_value = "pool-v1")]
    feature_layout: PoolLayout,
}

struct Bars {
    bar: Mutex<Option<ProgressBar>>,
}

impl Progress for Bars {
    fn begin(&self, phase: &str, total: u64) {
        let b = ProgressBar::new(total);
        b.set_style(
            ProgressStyle::with_template("{prefix:>10} [{bar:40}] {pos}/{len} {elapsed_precise}")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        b.set_prefix(phase.to_string());
        *self.bar.lock().unwrap_or_else(|e| e.into_inner()) = Some(b);
    }
    fn inc(&self, n: u64) {
        if let Some(b) = self.bar.lock().unwrap_or_else(|e| e.into_inner()).as_ref() {
            b.inc(n);
        }
    }
    fn end(&self, summary: &str) {
        if let Some(b) = self.bar.lock().unwrap_or_else(|e| e.into_inner()).take() {
            b.finish_and_clear();
        }
        eprintln!("{summary}");
    }
}

fn parse_window(s: &str) -> Result<(usize, usize), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("--window must be WxH (got {s:?})"))?;
    let p = |v: &str| {
        v.trim()
            .parse::<usize>()
            .ok()
            .filter(|x| (8..=4096).contains(x))
            .ok_or_else(|| format!("--window sides must be integers in 8..=4096 (got {s:?})"))
    };
    Ok((p(w)?, p(h)?))
}

/// Run `train`.
pub fn run(a: TrainArgs) -> Result<(), String> {
    let t0 = Instant::now();
    let ds = Dataset::load(&a.dataset).map_err(|e| e.to_string())?;
    if ds.category_id(&a.class).is_none() {
        let names: Vec<&str> = ds.categories.iter().map(|c| c.name.as_str()).collect();
        return Err(format!(
            "class {:?} is not in the dataset (classes: {})",
            a.class,
            names.join(", ")
        ));
    }
    let window = a.window.as_deref().map(parse_window).transpose()?;
    let data = training_set(&ds)?;
    let planes = support_planes(&ds, &data, a.plane_mask_value)?;
    let ids: Vec<u64> = ds
        .images
        .iter()
        .map(|r| r.id)
        .filter(|id| a.image_ids.as_ref().is_none_or(|ids| ids.contains(id)))
        .collect();
    let images = boost_images(&data, &planes, &a.class, &ids);
    let planes_from_mask = images.iter().filter(|i| i.plane.is_some()).count();
    let n_boxes: usize = images.iter().map(|i| i.boxes.len()).sum();
    eprintln!(
        "{} frames, {n_boxes} boxes of {:?}, {planes_from_mask} support planes from mask value {}",
        images.len(),
        a.class,
        a.plane_mask_value
    );
    let p = TrainParams {
        window,
        max_stumps: a.max_stumps,
        max_stage_stumps: a.max_stage_stumps,
        target_tpr: a.target_tpr,
        target_fpr: a.target_fpr,
        negatives: a.negatives,
        mining_rounds: a.mining_rounds,
        jitter: a.jitter,
        seed: a.seed,
        layout: a.feature_layout,
        ..Default::default()
    };
    let bars = Bars {
        bar: Mutex::new(None),
    };
    let (model, rep) = train(&images, &a.class, &p, &bars).map_err(|e| e.to_string())?;
    let name = a
        .name
        .clone()
        .unwrap_or_else(|| format!("{}-boost", a.class));
    let training = json!({
        "dataset": a.dataset.display().to_string(),
        "frames": images.len(),
        "boxes": n_boxes,
        "positives": rep.positives,
        "initial_negatives": rep.initial_negatives,
        "mined": rep.mined,
        "stumps": rep.stumps,
        "distinct_features": rep.distinct_features,
        "final_train_tpr": rep.final_tpr,
        "params": {
            "max_stumps": a.max_stumps, "max_stage_stumps": a.max_stage_stumps,
            "target_tpr": a.target_tpr, "target_fpr": a.target_fpr, "negatives": a.negatives,
            "mining_rounds": a.mining_rounds, "jitter": a.jitter, "seed": a.seed,
            "feature_layout": a.feature_layout.name(),
            "window": [model.window.0, model.window.1], "image_ids": a.image_ids,
        },
        "stages": rep.stages.iter().map(|s| json!({"stumps": s.stumps, "tpr": s.tpr, "fpr": s.fpr, "negatives": s.negatives})).collect::<Vec<_>>(),
    });
    let doc = to_json(&model, &name, env!("CARGO_PKG_VERSION"), training);
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    let text = serde_json::to_string_pretty(&doc).map_err(|e| e.to_string())?;
    std::fs::write(&a.out, text).map_err(|e| format!("{}: {e}", a.out.display()))?;
    let fmt_g = |g: &Option<depthprior::prior::geometric::Gaussian>| {
        g.map(|g| format!("{:.3} ± {:.3} m", g.mu, g.sigma))
            .unwrap_or_else(|| "not fitted".into())
    };
    eprintln!("── summary ─────────────────────────────");
    eprintln!("model        {name} → {}", a.out.display());
    eprintln!(
        "window       {}×{} px, scales {:.2}–{:.2} step {}",
        model.window.0, model.window.1, model.scales.min, model.scales.max, model.scales.step
    );
    eprintln!(
        "samples      {} positives, {} random negatives, mined {:?}",
        rep.positives, rep.initial_negatives, rep.mined
    );
    eprintln!(
        "cascade      {} stumps in {} stages, {} distinct features (of 4116)",
        rep.stumps,
        model.stages.len(),
        rep.distinct_features
    );
    eprintln!(
        "train TPR    {:.3} of positives pass every stage",
        rep.final_tpr
    );
    eprintln!(
        "stump search {:.1} ms mean on {:.0} samples × 4116 features",
        rep.ms_per_stump, rep.mean_samples
    );
    match &model.priors.size {
        Some([w, h]) => eprintln!(
            "size prior   width {:.3} ± {:.3} m, height {:.3} ± {:.3} m",
            w.mu, w.sigma, h.mu, h.sigma
        ),
        None => eprintln!("size prior   not fitted"),
    }
    eprintln!("height prior {}", fmt_g(&model.priors.height));
    eprintln!("spread prior {}", fmt_g(&model.priors.spread));
    eprintln!(
        "time         features {:.1} s, boosting {:.1} s, mining {:.1} s, total {:.1} s",
        rep.features_s,
        rep.boosting_s,
        rep.mining_s,
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}
