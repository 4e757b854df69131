//! `depthprior synth`: write a deterministic synthetic COCO-with-depth dataset.

use std::path::{Path, PathBuf};

use clap::Args;
use depthprior::dataset::{Category, DatasetWriter, NewAnnotation, NewFrame};
use depthprior::synth::{self, SynthConfig, SynthFrame};
use serde_json::{json, Value};

/// Arguments of `depthprior synth`.
#[derive(Args, Debug)]
pub struct SynthArgs {
    /// Output folder (created; must not already hold an annotations.json unless --force).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of frames.
    #[arg(long, default_value_t = 50)]
    pub frames: usize,
    /// Master seed: the same seed gives byte-identical files.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Probability that a frame carries wrong-scale poster distractors.
    #[arg(long, default_value_t = 0.4)]
    pub distractor_rate: f32,
    /// Overwrite an existing dataset in --out.
    #[arg(long)]
    pub force: bool,
}

/// Run the subcommand.
pub fn run(a: SynthArgs) -> Result<(), String> {
    if !(0.0..=1.0).contains(&a.distractor_rate) {
        return Err(format!(
            "--distractor-rate must be in [0, 1] (got {})",
            a.distractor_rate
        ));
    }
    if a.out.join("annotations.json").exists() && !a.force {
        return Err(format!(
            "{} already holds a dataset; pass --force to overwrite",
            a.out.display()
        ));
    }
    let cfg = SynthConfig {
        seed: a.seed,
        distractor_rate: a.distractor_rate,
        ..Default::default()
    };
    let (n_img, n_ann) = write_dataset(&a.out, &cfg, a.frames).map_err(|e| e.to_string())?;
    eprintln!("wrote {n_img} frames, {n_ann} boxes to {}", a.out.display());
    Ok(())
}

fn coco_bbox(b: &depthprior::geometry::BBox) -> Value {
    json!([b.x0, b.y0, b.width(), b.height()])
}

/// Generate `frames` frames with `cfg` and write them into `out`. Returns (frames, boxes).
pub fn write_dataset(
    out: &Path,
    cfg: &SynthConfig,
    frames: usize,
) -> Result<(usize, usize), depthprior::dataset::DatasetError> {
    let info = json!({
        "description": "depthprior synthetic table-top RGB-D scenes: mug, box, tin objects at 0.6-2.0 m \
                        before a cluttered wall/table at 2-4 m; unannotated wrong-scale poster distractors",
        "generator": "depthprior synth",
        "generator_version": env!("CARGO_PKG_VERSION"),
        "seed": cfg.seed,
        "frames": frames,
        "distractor_rate": cfg.distractor_rate,
        "depth_noise": format!("sigma = {} * z^2 m; no depth where 5x5 grey variance < {}", synth::DEPTH_NOISE_K, synth::TEXTURELESS_VAR),
        "mask": "uint8 instance map: 0 background (posters included), k >= 2 object with mask_value k",
        "license_note": "generated data, free to use",
        "bbox_convention": "COCO [x, y, width, height] in pixels; the box is the tight box of the visible mask",
    });
    let cats = synth::CATEGORIES
        .iter()
        .map(|(id, name)| Category::new(*id, name))
        .collect();
    let mut w = DatasetWriter::create(out, info, cats)?;
    let mut boxes = 0;
    for i in 0..frames {
        let f: SynthFrame = synth::generate_frame(cfg, i);
        let mut extra = serde_json::Map::new();
        extra.insert("subset".into(), json!("synth"));
        extra.insert(
            "distractors".into(),
            Value::Array(
                f.distractors
                    .iter()
                    .map(|d| {
                        json!({"class": d.class.name(), "bbox": coco_bbox(&d.bbox),
                               "implied_scale": d.implied_scale, "depth_m": d.depth_m})
                    })
                    .collect(),
            ),
        );
        let annotations: Vec<NewAnnotation> = f
            .objects
            .iter()
            .map(|o| {
                let mut extra = serde_json::Map::new();
                extra.insert("depth_m".into(), json!(o.depth_m));
                extra.insert(
                    "real_size_m".into(),
                    json!({"height": o.real_size_m.0, "width": o.real_size_m.1}),
                );
                if o.class == synth::SynthClass::Mug {
                    extra.insert(
                        "handle".into(),
                        json!(if o.handle_left { "left" } else { "right" }),
                    );
                }
                NewAnnotation {
                    category_id: o.class.category_id(),
                    bbox: o.bbox,
                    suspect: false,
                    mask_value: Some(o.mask_value as u32),
                    n_parts: Some(o.n_parts),
                    area: Some(o.area as f32),
                    extra,
                }
            })
            .collect();
        boxes += annotations.len();
        w.add_frame(NewFrame {
            name: &f.name,
            rgb: &f.rgb,
            depth: Some(&f.depth),
            depth_scale: synth::DEPTH_SCALE,
            camera: Some(cfg.camera),
            mask: Some(&f.mask),
            annotations,
            extra,
        })?;
    }
    w.finish()?;
    Ok((frames, boxes))
}

#[cfg(test)]
mod tests {
    use super::*;
    use depthprior::dataset::Dataset;

    fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
        let mut out = Vec::new();
        for sub in ["", "rgb", "depth", "mask"] {
            let d = dir.join(sub);
            let mut names: Vec<_> = std::fs::read_dir(&d)
                .unwrap()
                .map(|e| e.unwrap().path())
                .filter(|p| p.is_file())
                .collect();
            names.sort();
            for p in names {
                let rel = p.strip_prefix(dir).unwrap().display().to_string();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
        out
    }

    #[test]
    fn same_seed_gives_identical_bytes() {
        let (a, b, c) = (
            tempfile::tempdir().unwrap(),
            tempfile::tempdir().unwrap(),
            tempfile::tempdir().unwrap(),
        );
        let cfg = SynthConfig {
            seed: 11,
            ..Default::default()
        };
        write_dataset(a.path(), &cfg, 3).unwrap();
        write_dataset(b.path(), &cfg, 3).unwrap();
        let other = SynthConfig {
            seed: 12,
            ..Default::default()
        };
        write_dataset(c.path(), &other, 3).unwrap();
        let (fa, fb, fc) = (files(a.path()), files(b.path()), files(c.path()));
        assert_eq!(fa.len(), 1 + 3 * 3);
        assert!(fa == fb, "same seed wrote different files");
        assert_eq!(
            fa.iter().map(|f| &f.0).collect::<Vec<_>>(),
            fc.iter().map(|f| &f.0).collect::<Vec<_>>()
        );
        assert!(fa.iter().zip(&fc).all(|(x, y)| x.1 != y.1));

        // The written dataset reads back with consistent masks.
        let ds = Dataset::load(a.path()).unwrap();
        assert_eq!(ds.images.len(), 3);
        assert_eq!(ds.categories.len(), 11);
        assert_eq!(ds.category_id("mug"), Some(4));
        assert_eq!(ds.info["seed"], 11);
        for rec in &ds.images {
            let m = ds.load_mask(rec).unwrap().unwrap();
            let fr = ds.load_frame(rec).unwrap();
            assert_eq!(fr.camera.fx, 525.0);
            let d = fr.depth.unwrap();
            for an in ds.annotations_of(rec.id) {
                let v = an.mask_value.unwrap() as u8;
                let n = m.pixels().filter(|p| p[0] == v).count();
                assert_eq!(n as f32, an.area);
                // Median depth of the object's pixels, read back from the 16-bit PNG, is its
                // declared depth (noise, mm rounding and cylinder curvature are small).
                let mut zs: Vec<f32> = m
                    .enumerate_pixels()
                    .filter(|p| p.2[0] == v)
                    .map(|p| d.at(p.0 as usize, p.1 as usize))
                    .filter(|z| *z > 0.0)
                    .collect();
                if zs.len() < 10 {
                    continue; // inside a depth hole
                }
                zs.sort_by(f32::total_cmp);
                let want = an.extra["depth_m"].as_f64().unwrap() as f32;
                let med = zs[zs.len() / 2];
                assert!((med - want).abs() < 0.02, "{med} vs {want}");
            }
        }
    }
}
