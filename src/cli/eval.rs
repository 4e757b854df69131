//! `depthprior eval`: VOC average precision on a COCO-with-depth dataset, either of given
//! models on every frame, or cross-validated (`--folds K`): models are built on k−1 folds of
//! frames and measured on the held-out fold, so no figure is a training-set figure.

use std::path::PathBuf;
use std::time::Instant;

use depthprior::dataset::Dataset;
use depthprior::detect::{detect, DetectParams};
use depthprior::eval::plot::plot_pr;
use depthprior::eval::{evaluate, DetBox, EvalReport, FrameEval, GtBox};
use depthprior::model::{LoadedModel, ModelBody, Registry};
use depthprior::prior::PriorForm;
use serde_json::json;

use depthprior::chamfer::build::{build_models, BuildOptions};

use super::common::training_set;

/// Measure average precision per class (VOC all-point, IoU 0.5 by default).
#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// Model files or directories (omit with --folds to build models per fold).
    #[arg(long, num_args = 1..)]
    pub models: Vec<PathBuf>,
    /// Dataset directory (COCO with depth).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Frame-level k-fold cross-validation: build models on k−1 folds, test on the rest.
    #[arg(long)]
    pub folds: Option<usize>,
    /// Seed of the fold split.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Appearance only (no depth priors).
    #[arg(long)]
    pub no_prior: bool,
    /// Evaluate with and without the prior in one run (same models).
    #[arg(long)]
    pub compare: bool,
    /// The paper's Gaussian density instead of the peak-normalised prior.
    #[arg(long)]
    pub density_prior: bool,
    /// Depth-deviation term weight in the chamfer score (overrides the models).
    #[arg(long)]
    pub depth_dev: Option<f32>,
    /// Uniform prior on internal depth spread (overrides the models).
    #[arg(long)]
    pub spread_prior: bool,
    /// Intensity edges only (overrides the models).
    #[arg(long)]
    pub no_depth_edges: bool,
    /// Depth-pruning threshold, standard deviations.
    #[arg(long, default_value_t = 3.0)]
    pub prune_sigma: f32,
    /// IoU threshold for a true positive.
    #[arg(long, default_value_t = 0.5)]
    pub iou: f32,
    /// Views per class when building models (--folds).
    #[arg(long, default_value_t = 8)]
    pub views: usize,
    /// Floor of σ_s as a fraction of μ_s when building models (--folds).
    #[arg(long, default_value_t = 0.25)]
    pub sigma_floor: f32,
    /// Write the JSON report here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Draw the PR curves to this PNG.
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

/// One evaluated configuration.
struct Run {
    prior: bool,
    frames: Vec<FrameEval>,
    ms: Vec<f64>,
}

fn override_models(reg: &mut Registry, a: &EvalArgs) {
    for m in &mut reg.models {
        if let ModelBody::Chamfer(c) = &mut m.body {
            if let Some(w) = a.depth_dev {
                c.params.depth_dev_weight = w;
            }
            if a.spread_prior {
                c.params.spread_prior = true;
            }
            if a.no_depth_edges {
                c.params.edges.depth_edges = false;
            }
        }
    }
}

fn registry_of(models: Vec<depthprior::chamfer::ChamferModel>) -> Result<Registry, String> {
    let loaded = models
        .into_iter()
        .map(|m| LoadedModel {
            name: m.class.clone(),
            class: m.class.clone(),
            version: "cv".into(),
            sha256: String::new(),
            source: "built in memory".into(),
            size_prior: Some(m.size_prior),
            body: ModelBody::Chamfer(m),
        })
        .collect();
    Registry::from_models(loaded).map_err(|e| e.to_string())
}

fn gt_of(ds: &Dataset, id: u64) -> Vec<GtBox> {
    ds.annotations_of(id)
        .into_iter()
        .filter_map(|a| {
            ds.class_name(a.category_id).map(|c| GtBox {
                class: c.to_string(),
                bbox: a.bbox(),
                suspect: a.suspect,
            })
        })
        .collect()
}

/// Run the subcommand.
pub fn run(a: EvalArgs) -> Result<(), String> {
    let ds = Dataset::load(&a.dataset).map_err(|e| e.to_string())?;
    let data = training_set(&ds)?;
    let ids: Vec<u64> = ds.images.iter().map(|r| r.id).collect();
    let variants: Vec<bool> = if a.compare {
        vec![false, true]
    } else {
        vec![!a.no_prior]
    };
    let mut runs: Vec<Run> = variants
        .iter()
        .map(|&p| Run {
            prior: p,
            frames: Vec::new(),
            ms: Vec::new(),
        })
        .collect();
    let mut modelled: Vec<String> = Vec::new();
    let splits: Vec<(Vec<u64>, Registry)> = match a.folds {
        Some(k) => {
            if !a.models.is_empty() {
                return Err("give --models or --folds, not both".into());
            }
            if k < 2 || k > ids.len() {
                return Err(format!("--folds must be in [2, {}] (got {k})", ids.len()));
            }
            let folds = ds.folds(k, a.seed);
            let opts = BuildOptions {
                views: a.views,
                sigma_floor_frac: a.sigma_floor,
                ..BuildOptions::default()
            };
            let mut out = Vec::new();
            for (fi, test) in folds.iter().enumerate() {
                let train: Vec<u64> = ids.iter().copied().filter(|i| !test.contains(i)).collect();
                let classes = data.classes_in(&train);
                eprintln!(
                    "fold {}/{k}: {} train frames, {} test frames",
                    fi + 1,
                    train.len(),
                    test.len()
                );
                let models = build_models(&data, &train, &classes, &opts).models;
                out.push((test.clone(), registry_of(models)?));
            }
            out
        }
        None => {
            if a.models.is_empty() {
                return Err("give --models PATH... or --folds K".into());
            }
            vec![(
                ids.clone(),
                Registry::load_paths(&a.models).map_err(|e| e.to_string())?,
            )]
        }
    };
    for (test, mut reg) in splits {
        override_models(&mut reg, &a);
        for m in &reg.models {
            if !modelled.contains(&m.class) {
                modelled.push(m.class.clone());
            }
        }
        for run in runs.iter_mut() {
            // 100 detections per model and frame: a shared cap would let one class crowd
            // out the others and cut their PR curves short.
            let params = DetectParams {
                min_score: 0.001,
                max_detections: 100 * reg.models.len().max(1),
                use_prior: run.prior,
                prior_form: if a.density_prior {
                    PriorForm::Density
                } else {
                    PriorForm::PeakNormalized
                },
                prune_sigma: a.prune_sigma,
                ..DetectParams::default()
            };
            for tf in data.frames.iter().filter(|f| test.contains(&f.id)) {
                let frame = &tf.frame;
                let t = Instant::now();
                let out = detect(&reg, &[], frame, &params).map_err(|e| e.to_string())?;
                run.ms.push(t.elapsed().as_secs_f64() * 1e3);
                run.frames.push(FrameEval {
                    gt: gt_of(&ds, tf.id),
                    dets: out
                        .detections
                        .iter()
                        .map(|d| DetBox {
                            class: d.class.clone(),
                            bbox: d.bbox,
                            score: d.score,
                        })
                        .collect(),
                });
            }
        }
    }
    modelled.sort();
    let mut docs = Vec::new();
    let mut curves = Vec::new();
    for run in &runs {
        let rep = evaluate(&run.frames, a.iou, &modelled).map_err(|e| e.to_string())?;
        let mut ms = run.ms.clone();
        ms.sort_by(f64::total_cmp);
        let med = ms.get(ms.len() / 2).copied().unwrap_or(0.0);
        print_table(&rep, run.prior, med, run.frames.len());
        for c in &rep.evaluated {
            curves.push((
                format!("{c} {}", if run.prior { "prior" } else { "no prior" }),
                rep.classes[c].curve.clone(),
            ));
        }
        docs.push(report_json(&rep, &a, run.prior, run.frames.len(), med));
    }
    if let Some(p) = &a.out {
        let doc = if docs.len() == 1 {
            docs.pop().expect("one")
        } else {
            json!({ "runs": docs })
        };
        std::fs::write(p, serde_json::to_string_pretty(&doc).expect("json"))
            .map_err(|e| format!("{}: {e}", p.display()))?;
    }
    if let Some(p) = &a.plot {
        let png = plot_pr(&curves, 900, 600);
        std::fs::write(p, png).map_err(|e| format!("{}: {e}", p.display()))?;
    }
    Ok(())
}

fn print_table(rep: &EvalReport, prior: bool, ms: f64, frames: usize) {
    println!(
        "prior: {}   frames: {frames}   median ms/frame: {ms:.1}",
        if prior { "on" } else { "off" }
    );
    println!("{:<10} {:>6} {:>6} {:>8}", "class", "gt", "dets", "AP");
    for (name, c) in &rep.classes {
        if rep.evaluated.contains(name) {
            println!("{:<10} {:>6} {:>6} {:>8.3}", name, c.gt, c.detections, c.ap);
        }
    }
    println!(
        "{:<10} {:>6} {:>6} {:>8.3}   (mean over classes with a model and ≥ 1 non-suspect box)",
        "mean_ap", "", "", rep.mean_ap
    );
}

fn report_json(
    rep: &EvalReport,
    a: &EvalArgs,
    prior: bool,
    frames: usize,
    ms: f64,
) -> serde_json::Value {
    let classes: serde_json::Map<String, serde_json::Value> = rep
        .classes
        .iter()
        .filter(|(n, _)| rep.evaluated.contains(n))
        .map(|(n, c)| {
            (
                n.clone(),
                json!({"ap": c.ap, "gt": c.gt, "detections": c.detections}),
            )
        })
        .collect();
    json!({
        "iou": a.iou,
        "prior": prior,
        "prior_form": if a.density_prior { "density" } else { "peak" },
        "folds": a.folds,
        "frames": frames,
        "ms_per_frame": ms,
        "mean_ap": rep.mean_ap,
        "mean_ap_definition": "mean over classes that have at least one model and at least one non-suspect ground-truth box",
        "classes": classes,
    })
}
