//! `depthprior build-models`: rebuild every shipped chamfer model from a dataset,
//! deterministically.

use std::path::PathBuf;

use depthprior::dataset::Dataset;
use depthprior::model::chamfer_file::{to_file, validate};
use serde_json::json;

use depthprior::chamfer::build::{build_models, BuildOptions};

use super::common::training_set;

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
    std::fs::create_dir_all(&a.out).map_err(|e| format!("{}: {e}", a.out.display()))?;
    for m in &models {
        let prov = json!({
            "source": a.dataset.display().to_string(),
            "frames": ids.len(),
            "command": format!("depthprior build-models --dataset {} --out {} --views {} --sigma-floor {}", a.dataset.display(), a.out.display(), a.views, a.sigma_floor),
        });
        let f = to_file(&m.class, "1", m, prov);
        let path = a.out.join(format!("{}.chamfer.json", m.class));
        validate(&path.display().to_string(), &f).map_err(|e| e.to_string())?;
        std::fs::write(&path, serde_json::to_string(&f).expect("json"))
            .map_err(|e| format!("{}: {e}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}
