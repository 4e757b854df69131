//! `depthprior synth`: write a deterministic synthetic COCO-with-depth dataset: the flat
//! generator's frames, or with `--tabletop LAYOUT` ray-cast table-top scenes (`dense`: the
//! clutter of [`depthprior::synth::tabletop::Layout::Dense`]).

use std::path::{Path, PathBuf};

use clap::Args;
use depthprior::dataset::{Category, DatasetWriter, NewAnnotation, NewFrame};
use depthprior::synth::tabletop::{self, Features, Layout, Sensor, Solid, Support, TabletopConfig};
use depthprior::synth::{self, SynthConfig, SynthFrame};
use serde_json::{json, Value};

/// The item of `all` whose `name` is `s`, else an error listing the names (`what`: the kind).
fn by_name<T: Copy>(
    all: &[T],
    name: fn(T) -> &'static str,
    s: &str,
    what: &str,
) -> Result<T, String> {
    all.iter().copied().find(|l| name(*l) == s).ok_or_else(|| {
        let names: Vec<&str> = all.iter().map(|l| name(*l)).collect();
        format!("{s}: not a {what} ({})", names.join(", "))
    })
}

/// A table-top layout by its name ([`Layout::name`]).
fn parse_layout(s: &str) -> Result<Layout, String> {
    by_name(&Layout::ALL, Layout::name, s, "layout")
}

/// A sensor model by its name ([`Sensor::name`]).
fn parse_sensor(s: &str) -> Result<Sensor, String> {
    by_name(&Sensor::ALL, Sensor::name, s, "sensor model")
}

/// The dense layout's category features: `none`, `all`, a comma list of
/// [`Features::NAMES`], or `all,-NAME,...` (every feature but those).
pub fn parse_features(s: &str) -> Result<Features, String> {
    let mut f = Features::default();
    for (k, item) in s.split(',').map(str::trim).enumerate() {
        match item {
            "none" if k == 0 => {}
            "all" if k == 0 => f = Features::ALL,
            _ => {
                let (name, on) = match item.strip_prefix('-') {
                    Some(n) => (n, false),
                    None => (item, true),
                };
                *f.flag(name).ok_or_else(|| {
                    format!(
                        "--solids: {item}: not a feature (none, all, or {})",
                        Features::NAMES.join(", ")
                    )
                })? = on;
            }
        }
    }
    Ok(f)
}

/// `MIN,MAX` of a positive range.
fn parse_range(s: &str) -> Result<(f32, f32), String> {
    let (a, b) = s
        .split_once(',')
        .ok_or_else(|| format!("{s}: expected MIN,MAX"))?;
    let p = |v: &str| v.trim().parse::<f32>().map_err(|e| format!("{v}: {e}"));
    let (a, b) = (p(a)?, p(b)?);
    if !(a.is_finite() && b.is_finite() && a > 0.0 && a <= b) {
        return Err(format!("{s}: need 0 < MIN <= MAX"));
    }
    Ok((a, b))
}

/// Arguments of `depthprior synth`.
#[derive(Args, Debug)]
pub struct SynthArgs {
    /// Output folder (created; must not already hold an annotations.json unless --force).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of frames.
    #[arg(long, visible_alias = "count", default_value_t = 50)]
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
    /// Write ray-cast table-top frames of this layout (`mixed`, `isolated`, `touching`,
    /// `stacked`, `cylinder-against-box`, or `dense`: 10–25 objects of every shipped class,
    /// touching, stacked and leaning), with exact masks and 3D ground truth in each
    /// annotation, instead of the flat generator's frames; --distractor-rate does not apply.
    #[arg(long, value_parser = parse_layout)]
    pub tabletop: Option<Layout>,
    /// With --tabletop: image columns.
    #[arg(long, default_value_t = 640)]
    pub width: u32,
    /// With --tabletop: image rows.
    #[arg(long, default_value_t = 480)]
    pub height: u32,
    /// With --tabletop: focal length range `MIN,MAX`, pixels at 640 px width (default: the
    /// layout's, 525 fixed, or 260,1050 for dense).
    #[arg(long, value_parser = parse_range)]
    pub fx_range: Option<(f32, f32)>,
    /// With --tabletop: camera distance range `MIN,MAX` to the table along the optical axis,
    /// metres (default: the layout's; 0.4,2 for dense).
    #[arg(long, value_parser = parse_range)]
    pub distance_range: Option<(f32, f32)>,
    /// With --tabletop: camera pitch range `MIN,MAX`, degrees below the horizontal (default:
    /// 30,60; 20,80 for dense).
    #[arg(long, value_parser = parse_range)]
    pub pitch_range: Option<(f32, f32)>,
    /// With --tabletop: the depth sensor model: `basic` (σ ∝ z² noise and a few small holes,
    /// the frames until session 18), `kinect` (σ ∝ z², disparity quantisation), `stereo`
    /// (holes on textureless surfaces, flying pixels at depth edges), `tof` (σ ∝ z,
    /// multipath bias near concave corners) or `mixed` (one of the three per frame).
    #[arg(long, value_parser = parse_sensor, default_value = "basic")]
    pub sensor: Sensor,
    /// With --tabletop dense: the category solids and poses beyond session 15's: `none`,
    /// `all`, a comma list of `handles`, `feet`, `lids`, `upside-down`, `products`, `lying`,
    /// or `all,-NAME` to leave some out.
    #[arg(long, value_parser = parse_features, default_value = "none")]
    pub solids: Features,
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
    let (n_img, n_ann) = if let Some(layout) = a.tabletop {
        if a.width < 64 || a.height < 64 {
            return Err(format!(
                "--width and --height: at least 64 pixels (got {}x{})",
                a.width, a.height
            ));
        }
        if a.pitch_range.is_some_and(|p| p.1 >= 90.0) {
            return Err("--pitch-range: below 90 degrees".into());
        }
        let cfg = TabletopConfig {
            width: a.width,
            height: a.height,
            seed: a.seed,
            layout,
            fx_range: a.fx_range,
            distance_range: a.distance_range,
            pitch_range: a.pitch_range,
            features: a.solids,
            sensor: a.sensor,
            ..Default::default()
        };
        cfg.validate()
            .map_err(|e| format!("--{}", e.to_string().replace('_', "-")))?;
        write_tabletop_dataset(&a.out, &cfg, a.frames)
    } else {
        let cfg = SynthConfig {
            seed: a.seed,
            distractor_rate: a.distractor_rate,
            ..Default::default()
        };
        write_dataset(&a.out, &cfg, a.frames)
    }
    .map_err(|e| e.to_string())?;
    eprintln!("wrote {n_img} frames, {n_ann} boxes to {}", a.out.display());
    Ok(())
}

fn coco_bbox(b: &depthprior::geometry::BBox) -> Value {
    json!([b.x0, b.y0, b.width(), b.height()])
}

/// A writer into `out` with the shared taxonomy's categories and `info`, to which the fields
/// every generated dataset states are added.
fn create_writer(
    out: &Path,
    mut info: Value,
    seed: u64,
    frames: usize,
) -> Result<DatasetWriter, depthprior::dataset::DatasetError> {
    info["generator_version"] = json!(env!("CARGO_PKG_VERSION"));
    info["seed"] = json!(seed);
    info["frames"] = json!(frames);
    info["license_note"] = json!("generated data, free to use");
    info["bbox_convention"] =
        json!("COCO [x, y, width, height] in pixels; the box is the tight box of the visible mask");
    let cats = synth::CATEGORIES
        .iter()
        .map(|(id, name)| Category::new(*id, name))
        .collect();
    DatasetWriter::create(out, info, cats)
}

/// A generated object's annotation: never suspect, with its mask value and visible area.
fn object_annotation(
    class: synth::SynthClass,
    bbox: depthprior::geometry::BBox,
    mask_value: u8,
    area: f32,
    extra: serde_json::Map<String, Value>,
) -> NewAnnotation {
    NewAnnotation {
        category_id: class.category_id(),
        bbox,
        suspect: false,
        mask_value: Some(mask_value as u32),
        n_parts: None,
        area: Some(area),
        extra,
    }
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
        "distractor_rate": cfg.distractor_rate,
        "depth_noise": format!("sigma = {} * z^2 m; no depth where 5x5 grey variance < {}", synth::DEPTH_NOISE_K, synth::TEXTURELESS_VAR),
        "mask": "uint8 instance map: 0 background (posters included), k >= 2 object with mask_value k",
    });
    let mut w = create_writer(out, info, cfg.seed, frames)?;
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
                    n_parts: Some(o.n_parts),
                    ..object_annotation(o.class, o.bbox, o.mask_value, o.area as f32, extra)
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

/// Metres per depth unit of the table-top datasets written (millimetres).
const TABLETOP_DEPTH_SCALE: f32 = 0.001;

fn solid_kind(s: &Solid) -> &'static str {
    match s {
        Solid::Cuboid { .. } => "cuboid",
        Solid::Cylinder { .. } => "cylinder",
        Solid::Posed { shape, axes, .. } => {
            let upright = axes[2][2] > 1.0 - 1e-6;
            match (shape, upright) {
                (tabletop::Shape::Cup { .. }, _) => "cup",
                (tabletop::Shape::Bowl { .. }, _) => "bowl",
                (tabletop::Shape::Cuboid { .. }, true) => "cuboid",
                (tabletop::Shape::Cylinder { .. }, true) => "cylinder",
                (tabletop::Shape::Cuboid { .. }, false) => "tilted cuboid",
                (tabletop::Shape::Cylinder { .. }, false) => "tilted cylinder",
                (tabletop::Shape::Assembly { .. }, true) => "assembly",
                (tabletop::Shape::Assembly { .. }, false) if axes[2][2] < -1.0 + 1e-6 => {
                    "upside-down assembly"
                }
                (tabletop::Shape::Assembly { .. }, false) => "tilted assembly",
                (tabletop::Shape::RoundedBox { .. }, _) => "rounded box",
            }
        }
    }
}

/// Generate `frames` table-top frames with `cfg` and write them into `out`, each with its
/// intrinsics, its annotations' 3D ground truth (camera-frame centroid, top height above the
/// table, extent, support) and its frame's contacts. Returns (frames, boxes).
pub fn write_tabletop_dataset(
    out: &Path,
    cfg: &TabletopConfig,
    frames: usize,
) -> Result<(usize, usize), depthprior::dataset::DatasetError> {
    let info = json!({
        "description": format!("depthprior ray-cast table-top RGB-D scenes, layout {}: exact instance masks and 3D ground truth", cfg.layout.name()),
        "generator": "depthprior synth --tabletop",
        "layout": cfg.layout.name(),
        "fx_range": cfg.fx_range,
        "distance_range": cfg.distance_range,
        "pitch_range": cfg.pitch_range,
        "depth_noise": if cfg.sensor == Sensor::Basic {
            format!("sigma = {} * z^2 m, a few small holes, sparse dropouts", tabletop::TABLETOP_DEPTH_NOISE_K)
        } else {
            format!("sensor model {} (src/synth/tabletop/sensor.rs)", cfg.sensor.name())
        },
        "mask": "uint8 instance map: 0 background, k >= 2 object with mask_value k",
        "ground_truth": "per annotation: centroid_m (camera frame), top_height_m (above the table), extent_m, support (null: the table, else the mask_value of the object below), solid; per image: table plane, relations (mask values a, b and kind)",
    });
    let mut info = info;
    // Named only when not the default, so that default datasets stay byte-identical.
    if cfg.features != Features::default() {
        info["solids"] = json!(cfg.features.names());
    }
    if cfg.sensor != Sensor::Basic {
        info["sensor"] = json!(cfg.sensor.name());
    }
    let mut w = create_writer(out, info, cfg.seed, frames)?;
    let mut boxes = 0;
    for i in 0..frames {
        let f = tabletop::generate_tabletop(cfg, i);
        let mut extra = serde_json::Map::new();
        extra.insert(
            "subset".into(),
            json!(format!("tabletop-{}", cfg.layout.name())),
        );
        extra.insert("n_objects".into(), json!(f.objects.len()));
        extra.insert("camera_height_m".into(), json!(f.coords.camera_height));
        extra.insert("pitch_deg".into(), json!(f.coords.pitch_deg));
        extra.insert("table_plane".into(), json!(f.table.coeffs));
        extra.insert(
            "relations".into(),
            Value::Array(
                f.relations
                    .iter()
                    .map(|r| {
                        json!({"a": f.objects[r.a].mask_value, "b": f.objects[r.b].mask_value,
                               "kind": format!("{:?}", r.kind)})
                    })
                    .collect(),
            ),
        );
        let annotations: Vec<NewAnnotation> = f
            .objects
            .iter()
            .map(|o| {
                let mut extra = serde_json::Map::new();
                extra.insert("centroid_m".into(), json!(o.centroid_m));
                extra.insert("top_height_m".into(), json!(o.top_height_m));
                extra.insert("extent_m".into(), json!(o.extent_m));
                extra.insert(
                    "support".into(),
                    match o.support {
                        Support::Table => Value::Null,
                        Support::Object(k) => json!(f.objects[k].mask_value),
                    },
                );
                extra.insert("solid".into(), json!(solid_kind(&o.solid)));
                object_annotation(o.class, o.bbox, o.mask_value, o.area as f32, extra)
            })
            .collect();
        boxes += annotations.len();
        w.add_frame(NewFrame {
            name: &f.name,
            rgb: &f.rgb,
            depth: Some(&f.depth),
            depth_scale: TABLETOP_DEPTH_SCALE,
            camera: Some(f.camera),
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
