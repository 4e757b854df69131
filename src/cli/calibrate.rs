//! `depthprior calibrate`: refit eq. 11's α0, α1 of chamfer model files on a dataset and write
//! them back into the files.

use std::path::PathBuf;

use depthprior::chamfer::build::{calibration_samples, fit_calibrations, BuildOptions};
use depthprior::dataset::Dataset;
use depthprior::model::chamfer_file::{validate, ChamferFile, LogisticFile};

use super::common::{read, training_set};

/// Fit the logistic calibration of chamfer models by maximum likelihood (IRLS) on windows of a
/// COCO-with-depth dataset: each box's best window with IoU ≥ 0.5 is a positive, the best
/// windows with IoU < 0.3 are negatives. Per-class fits are pulled toward the pooled fit.
#[derive(clap::Args, Debug)]
pub struct CalibrateArgs {
    /// Chamfer model files to recalibrate (rewritten in place).
    #[arg(long, num_args = 1.., required = true)]
    pub models: Vec<PathBuf>,
    /// Dataset directory (COCO with depth).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Only these image ids (default: all frames).
    #[arg(long, num_args = 1..)]
    pub image_ids: Vec<u64>,
}

/// Run the subcommand.
pub fn run(a: CalibrateArgs) -> Result<(), String> {
    let ds = Dataset::load(&a.dataset).map_err(|e| e.to_string())?;
    let data = training_set(&ds)?;
    let ids: Vec<u64> = if a.image_ids.is_empty() {
        ds.images.iter().map(|r| r.id).collect()
    } else {
        a.image_ids.clone()
    };
    let opts = BuildOptions::default();
    let mut files = Vec::new();
    for p in &a.models {
        let text = read(p)?;
        let f: ChamferFile =
            serde_json::from_slice(&text).map_err(|e| format!("{}: {e}", p.display()))?;
        let m = validate(&p.display().to_string(), &f).map_err(|e| e.to_string())?;
        let s = calibration_samples(&data, &ids, &m, opts.negatives_per_frame);
        let pos = s.iter().filter(|x| x.1).count();
        eprintln!(
            "{}: {} positive and {} negative windows",
            p.display(),
            pos,
            s.len() - pos
        );
        files.push((p.clone(), f, s));
    }
    let samples: Vec<Vec<(f32, bool)>> = files.iter().map(|f| f.2.clone()).collect();
    let (pooled, fits) = fit_calibrations(&samples, opts.calib_penalty);
    eprintln!(
        "pooled: alpha0 {:.3} alpha1 {:.3}",
        pooled.alpha0, pooled.alpha1
    );
    for ((p, mut f, _), l) in files.into_iter().zip(fits) {
        f.logistic = LogisticFile {
            alpha0: l.alpha0,
            alpha1: l.alpha1,
        };
        validate(&p.display().to_string(), &f).map_err(|e| e.to_string())?;
        std::fs::write(&p, serde_json::to_string(&f).expect("json"))
            .map_err(|e| format!("{}: {e}", p.display()))?;
        eprintln!(
            "{}: alpha0 {:.3} alpha1 {:.3}",
            p.display(),
            l.alpha0,
            l.alpha1
        );
    }
    Ok(())
}
