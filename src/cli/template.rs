//! `depthprior template`: extract a silhouette template from a prototype and write or extend a
//! chamfer model file.

use std::path::PathBuf;

use depthprior::chamfer::template::{extract_template, mask_from_box};
use depthprior::chamfer::{ChamferModel, ChamferParams, Logistic};
use depthprior::geometry::BBox;
use depthprior::model::chamfer_file::{self, to_file};
use depthprior::prior::{SizeDimension, SizePrior};
use depthprior::raster::decode::{decode_image, Limits};
use depthprior::raster::Gray;

use super::common::read;

/// Extract the exterior silhouette of a prototype (image + mask, or a box on a clean
/// background) into a chamfer model file. With `--append`, adds the view to an existing file.
#[derive(clap::Args, Debug)]
pub struct TemplateArgs {
    /// Prototype image.
    #[arg(long)]
    pub image: PathBuf,
    /// Object mask image (8-bit; object where the value equals --mask-value, or non-zero).
    #[arg(long, conflicts_with = "bbox")]
    pub mask: Option<PathBuf>,
    /// Mask value of the object (default: any non-zero value).
    #[arg(long)]
    pub mask_value: Option<u8>,
    /// Box `x,y,w,h` around the object on a clean background (instead of --mask).
    #[arg(long = "box", value_name = "X,Y,W,H")]
    pub bbox: Option<String>,
    /// Grey-level difference from the box border that counts as object (with --box).
    #[arg(long, default_value_t = 25.0)]
    pub bg_threshold: f32,
    /// Class name.
    #[arg(long)]
    pub class: String,
    /// Model name (default: the class).
    #[arg(long)]
    pub name: Option<String>,
    /// Template id (default: viewN).
    #[arg(long)]
    pub id: Option<String>,
    /// Mean real size of the class, metres.
    #[arg(long)]
    pub mu_m: f32,
    /// Real-size spread of the class, metres (the class's, not one instance's).
    #[arg(long)]
    pub sigma_m: f32,
    /// Which box dimension the size prior measures.
    #[arg(long, default_value = "height", value_parser = ["height", "width"])]
    pub dimension: String,
    /// Edgels kept per template.
    #[arg(long, default_value_t = 240)]
    pub max_edgels: usize,
    /// Output model file (`NAME.chamfer.json`).
    #[arg(long)]
    pub out: PathBuf,
    /// Add to the templates already in --out instead of replacing the file.
    #[arg(long)]
    pub append: bool,
}

fn parse_box(s: &str) -> Result<BBox, String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|p| p.trim().parse::<f32>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("--box must be X,Y,W,H numbers (got {s:?})"))?;
    if v.len() != 4 || v[2] <= 0.0 || v[3] <= 0.0 || v.iter().any(|x| !x.is_finite()) {
        return Err(format!("--box must be X,Y,W,H with W, H > 0 (got {s:?})"));
    }
    Ok(BBox::from_xywh(v[0], v[1], v[2], v[3]))
}

/// Run the subcommand.
pub fn run(a: TemplateArgs) -> Result<(), String> {
    let limits = Limits::default();
    let rgb = decode_image(&read(&a.image)?, &limits)
        .map_err(|e| format!("{}: {e}", a.image.display()))?;
    let gray = Gray::from_rgb(&rgb);
    let (w, h) = (gray.width, gray.height);
    let mask: Vec<u8> = match (&a.mask, &a.bbox) {
        (Some(p), None) => {
            let m = image::load_from_memory(&read(p)?)
                .map_err(|e| format!("{}: {e}", p.display()))?
                .to_luma8();
            if (m.width() as usize, m.height() as usize) != (w, h) {
                return Err(format!(
                    "{}: mask is {}x{} but image is {w}x{h}",
                    p.display(),
                    m.width(),
                    m.height()
                ));
            }
            m.pixels()
                .map(|px| u8::from(a.mask_value.map_or(px[0] != 0, |v| px[0] == v)))
                .collect()
        }
        (None, Some(b)) => mask_from_box(&gray, &parse_box(b)?, a.bg_threshold),
        _ => return Err("give --mask FILE or --box X,Y,W,H".into()),
    };
    let mut model = if a.append && a.out.exists() {
        let bytes = read(&a.out)?;
        let f: chamfer_file::ChamferFile =
            serde_json::from_slice(&bytes).map_err(|e| format!("{}: {e}", a.out.display()))?;
        chamfer_file::validate(&a.out.display().to_string(), &f).map_err(|e| e.to_string())?
    } else {
        ChamferModel {
            class: a.class.clone(),
            templates: Vec::new(),
            size_prior: SizePrior {
                dimension: if a.dimension == "width" {
                    SizeDimension::Width
                } else {
                    SizeDimension::Height
                },
                mu_m: a.mu_m,
                sigma_m: a.sigma_m,
            },
            logistic: Logistic::default(),
            params: ChamferParams::default(),
        }
    };
    let n = model.templates.iter().filter(|t| !t.mirrored).count();
    let id = a.id.clone().unwrap_or_else(|| format!("view{n}"));
    let t = extract_template(&id, w, h, &mask, a.max_edgels)
        .map_err(|e| format!("{}: {e}", a.image.display()))?;
    eprintln!(
        "template {id}: {} edgels, {:.0} px high, aspect {:.2}",
        t.edgels.len(),
        t.model_height_px,
        t.aspect
    );
    model.templates.push(t.mirror());
    model.templates.push(t);
    let name = a.name.clone().unwrap_or_else(|| a.class.clone());
    let file = to_file(
        &name,
        "1",
        &model,
        serde_json::json!({"command": "depthprior template", "image": a.image.display().to_string()}),
    );
    // Validate what we are about to write, exactly as the server will read it.
    chamfer_file::validate(&a.out.display().to_string(), &file).map_err(|e| e.to_string())?;
    let text = serde_json::to_string(&file).expect("model serialises");
    std::fs::write(&a.out, text).map_err(|e| format!("{}: {e}", a.out.display()))?;
    Ok(())
}
