//! `depthprior train-grouping`: fit the scene stage's learned grouping
//! ([`depthprior::scene::grouping`]) on datasets with instance masks, and write
//! `grouping.json`.

use std::path::{Path, PathBuf};

use clap::Args;
use depthprior::chamfer::build::TrainFrame;
use depthprior::dataset::Dataset;
use depthprior::model::grouping_file::grouping_json;
use depthprior::scene::grouping::{
    fit_logistic, pair_truth, patch_truth, GroupingModel, PatchGraph, BACKGROUND, IGNORE, N_REL,
};
use depthprior::scene::{SceneGeometry, SceneParams};
use serde_json::json;

use super::common::training_set;

/// Arguments of `depthprior train-grouping`.
#[derive(Args, Debug)]
pub struct TrainGroupingArgs {
    /// Datasets with instance masks (COCO with depth, `mask_file` per frame).
    #[arg(long, num_args = 1.., required = true)]
    pub dataset: Vec<PathBuf>,
    /// Output file (a model directory's `grouping.json`).
    #[arg(long)]
    pub out: PathBuf,
    /// L2 penalty of the logistic fit (on the weights, not the bias).
    #[arg(long, default_value_t = 1.0)]
    pub l2: f64,
    /// Groups are joined while the mean probability of the pairs between them is at least
    /// this. On the 40 dense synthetic frames of seed 0, with a model fitted on seed 1,
    /// recall@0.5 was 0.862 at 0.5, 0.890 at 0.8, 0.907 at 0.9 and 0.905 at 0.95.
    #[arg(long, default_value_t = 0.9)]
    pub threshold: f32,
    /// A patch is an example only when at least this fraction of it shows one instance.
    #[arg(long, default_value_t = 0.7)]
    pub min_purity: f32,
    /// Also write every labelled pair as CSV (dataset, frame id, the relations, same), to
    /// study the relations outside.
    #[arg(long)]
    pub pairs_csv: Option<PathBuf>,
}

/// The frame's instance map: per full-resolution pixel, 1 + the index of the object whose
/// mask holds it ([`IGNORE`] for a doubtful object, [`BACKGROUND`] for none). A frame whose
/// objects have no masks gets `None`.
pub fn instance_map(tf: &TrainFrame) -> Option<Vec<u32>> {
    let n = tf.frame.gray.width * tf.frame.gray.height;
    if tf.objects.iter().all(|o| o.mask.is_none()) {
        return None;
    }
    let mut map = vec![BACKGROUND; n];
    for (k, o) in tf.objects.iter().enumerate() {
        let Some(m) = &o.mask else { continue };
        let v = if o.suspect { IGNORE } else { k as u32 + 1 };
        for (d, &s) in map.iter_mut().zip(m) {
            if s != 0 {
                *d = v;
            }
        }
    }
    Some(map)
}

/// The scene stage's patches of a training frame, with its grey image.
pub fn frame_patches(tf: &TrainFrame, p: &SceneParams) -> Option<PatchGraph> {
    let depth = tf.frame.depth.as_ref()?;
    let g = SceneGeometry::analyse_rgbd(
        Some(depth),
        Some(&tf.frame.gray),
        tf.frame.color.as_deref(),
        &tf.frame.camera,
        None,
        p,
    );
    Some(g.patches)
}

/// `depthprior train-grouping`.
pub fn run(a: TrainGroupingArgs) -> Result<(), String> {
    if !(a.threshold > 0.0 && a.threshold < 1.0) {
        return Err(format!(
            "--threshold: a probability in (0, 1) (got {})",
            a.threshold
        ));
    }
    if !(a.l2.is_finite() && a.l2 >= 0.0) {
        return Err(format!("--l2: a penalty >= 0 (got {})", a.l2));
    }
    if !(a.min_purity > 0.5 && a.min_purity <= 1.0) {
        return Err(format!(
            "--min-purity: a fraction in (0.5, 1] (got {})",
            a.min_purity
        ));
    }
    let p = SceneParams::default();
    let mut x: Vec<[f32; N_REL]> = Vec::new();
    let mut y: Vec<bool> = Vec::new();
    let mut sources = Vec::new();
    let mut csv = String::new();
    if a.pairs_csv.is_some() {
        csv.push_str("dataset,frame,");
        csv.push_str(&depthprior::scene::grouping::RELATIONS.join(","));
        csv.push_str(",same\n");
    }
    for dir in &a.dataset {
        let ds = Dataset::load(dir).map_err(|e| format!("--dataset {}: {e}", dir.display()))?;
        let data = training_set(&ds).map_err(|e| format!("--dataset {}: {e}", dir.display()))?;
        let (mut frames, mut pos, mut neg) = (0usize, 0usize, 0usize);
        for tf in &data.frames {
            let (Some(inst), Some(graph)) = (instance_map(tf), frame_patches(tf, &p)) else {
                continue;
            };
            frames += 1;
            let truth = patch_truth(&graph, &inst, tf.frame.gray.width);
            for (q, t) in graph
                .pairs
                .iter()
                .zip(pair_truth(&graph, &truth, a.min_purity))
            {
                if let Some(t) = t {
                    if a.pairs_csv.is_some() {
                        let vals: Vec<String> = q.rel.iter().map(|v| v.to_string()).collect();
                        csv.push_str(&format!(
                            "{},{},{},{}\n",
                            display_name(dir),
                            tf.id,
                            vals.join(","),
                            t as u8
                        ));
                    }
                    x.push(q.rel);
                    y.push(t);
                    pos += t as usize;
                    neg += !t as usize;
                }
            }
        }
        if frames == 0 {
            return Err(format!(
                "--dataset {}: no frame with depth and instance masks",
                dir.display()
            ));
        }
        eprintln!(
            "  {}: {frames} frames, {pos} same-object pairs, {neg} different",
            dir.display()
        );
        sources.push(json!({
            "dataset": display_name(dir),
            "frames": frames,
            "same_object_pairs": pos,
            "different_pairs": neg,
        }));
    }
    if let Some(f) = &a.pairs_csv {
        std::fs::write(f, &csv).map_err(|e| format!("--pairs-csv {}: {e}", f.display()))?;
    }
    if !y.iter().any(|&t| t) || !y.iter().any(|&t| !t) {
        return Err("the datasets give no pair of one of the two kinds: nothing to learn".into());
    }
    let weights = fit_logistic(&x, &y, a.l2);
    let model = GroupingModel {
        weights,
        threshold: a.threshold,
    };
    let correct = x
        .iter()
        .zip(&y)
        .filter(|(r, &t)| (model.probability(r) >= a.threshold) == t)
        .count();
    eprintln!(
        "  training accuracy {:.3} on {} pairs",
        correct as f64 / y.len() as f64,
        y.len()
    );
    let doc = grouping_json(
        &model,
        json!({
            "command": std::env::args().collect::<Vec<_>>().join(" "),
            "datasets": sources,
            "l2": a.l2,
            "min_purity": a.min_purity,
            "pairs": y.len(),
            "training_accuracy": correct as f64 / y.len() as f64,
        }),
    );
    let text = serde_json::to_string_pretty(&doc).map_err(|e| e.to_string())?;
    std::fs::write(&a.out, text + "\n").map_err(|e| format!("{}: {e}", a.out.display()))?;
    eprintln!("wrote {}", a.out.display());
    Ok(())
}

/// The dataset folder's last component (provenance without the machine's paths).
fn display_name(dir: &Path) -> String {
    dir.file_name()
        .map_or_else(|| dir.display().to_string(), |s| s.to_string_lossy().into())
}
