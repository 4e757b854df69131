//! `depthprior bench`: time the whole detector on real frames, the full window search with and
//! without the prior and the depth-first region search (with its scene-geometry stage timed
//! on its own), beside a naive full evaluation (no prior, no early exit) measured in the same
//! run.

use std::path::PathBuf;
use std::time::Instant;

use depthprior::dataset::Dataset;
use depthprior::detect::{detect, DetectParams, SearchMode, SearchStats};
use depthprior::model::Registry;
use serde_json::json;

/// Median milliseconds per frame and windows evaluated, per configuration.
#[derive(clap::Args, Debug)]
pub struct BenchArgs {
    /// Model files or directories.
    #[arg(long, num_args = 1.., default_value = "models")]
    pub models: Vec<PathBuf>,
    /// Dataset directory (COCO with depth).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Use at most this many frames.
    #[arg(long, default_value_t = 20)]
    pub frames: usize,
    /// Score threshold of the pruned configurations.
    #[arg(long, default_value_t = 0.3)]
    pub min_score: f32,
    /// Write the figures as JSON here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Resample every frame to this factor of its resolution first (image, depth by nearest
    /// neighbour, intrinsics), to time a camera of another resolution; 0.25 to 4.
    #[arg(long, default_value_t = 1.0)]
    pub resize: f32,
}

struct Config {
    name: &'static str,
    threads: usize,
    params: DetectParams,
}

/// Run the subcommand.
pub fn run(a: BenchArgs) -> Result<(), String> {
    let reg = Registry::load_paths(&a.models).map_err(|e| e.to_string())?;
    let ds = Dataset::load(&a.dataset).map_err(|e| e.to_string())?;
    let mut frames = Vec::new();
    if !(0.25..=4.0).contains(&a.resize) {
        return Err(format!(
            "--resize: a factor in [0.25, 4] (got {})",
            a.resize
        ));
    }
    for rec in ds.images.iter().take(a.frames) {
        let f = ds.load_frame(rec).map_err(|e| e.to_string())?;
        frames.push(if a.resize == 1.0 {
            f
        } else {
            f.resampled(a.resize)
                .ok_or_else(|| format!("--resize {}: no pixel left", a.resize))?
        });
    }
    if frames.is_empty() {
        return Err("the dataset has no frames".into());
    }
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let base = DetectParams {
        min_score: a.min_score,
        ..DetectParams::default()
    };
    let windows = DetectParams {
        search: SearchMode::Windows,
        ..base.clone()
    };
    let regions = DetectParams {
        search: SearchMode::Auto,
        ..base.clone()
    };
    let configs = [
        Config {
            name: "naive: windows, no prior, min_score 0",
            threads: 1,
            params: DetectParams {
                min_score: 0.0,
                use_prior: false,
                ..windows.clone()
            },
        },
        Config {
            name: "windows, no prior, early exit",
            threads: 1,
            params: DetectParams {
                use_prior: false,
                ..windows.clone()
            },
        },
        Config {
            name: "windows, prior, early exit",
            threads: 1,
            params: windows.clone(),
        },
        Config {
            name: "auto (regions), prior, early exit",
            threads: 1,
            params: regions.clone(),
        },
        Config {
            name: "auto (regions), no prior",
            threads: 1,
            params: DetectParams {
                use_prior: false,
                ..regions.clone()
            },
        },
        Config {
            name: "auto (regions), prior, all cores",
            threads: cores,
            params: regions.clone(),
        },
        // The design before `segment-first`: every model scores the segments.
        Config {
            name: "auto (regions), every model on segments",
            threads: 1,
            params: DetectParams {
                region_models: depthprior::detect::RegionModels::All,
                ..regions.clone()
            },
        },
    ];
    let templates: usize = reg
        .models
        .iter()
        .map(|m| match &m.body {
            depthprior::model::ModelBody::Chamfer(c) => c.templates.len(),
            _ => 0,
        })
        .sum();
    println!(
        "{} frames of {}x{}, {} models, {} chamfer templates (mirrors included)",
        frames.len(),
        frames[0].gray.width,
        frames[0].gray.height,
        reg.models.len(),
        templates
    );
    let mut rows = Vec::new();
    let mut naive_ms = None;
    for c in &configs {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(c.threads)
            .build()
            .map_err(|e| e.to_string())?;
        let mut ms = Vec::new();
        let mut stats = SearchStats::default();
        let mut dets = 0usize;
        let mut scene_ms = Vec::new();
        let mut facts_ms = Vec::new();
        let mut image_ms = Vec::new();
        let mut scorers_ms = Vec::new();
        let mut ran_regions = 0usize;
        for f in &frames {
            let t = Instant::now();
            let out = pool
                .install(|| detect(&reg, &[], f, &c.params))
                .map_err(|e| e.to_string())?;
            ms.push(t.elapsed().as_secs_f64() * 1e3);
            stats.add(&out.stats);
            dets += out.detections.len();
            if out.scene.is_some() {
                scene_ms.push(out.timing.scene_ms);
                facts_ms.push(out.timing.facts_ms);
            }
            ran_regions += (out.search == SearchMode::Regions) as usize;
            if out.timing.image_ms > 0.0 {
                image_ms.push(out.timing.image_ms);
            }
            scorers_ms.push((out.timing.search_ms - out.timing.image_ms).max(0.0));
        }
        ms.sort_by(f64::total_cmp);
        let med = ms[ms.len() / 2];
        scene_ms.sort_by(f64::total_cmp);
        let scene_med = scene_ms.get(scene_ms.len() / 2).copied();
        facts_ms.sort_by(f64::total_cmp);
        let facts_med = facts_ms.get(facts_ms.len() / 2).copied();
        let facts_max = facts_ms.last().copied();
        image_ms.sort_by(f64::total_cmp);
        let image_med = image_ms.get(image_ms.len() / 2).copied();
        scorers_ms.sort_by(f64::total_cmp);
        let scorers_med = scorers_ms[scorers_ms.len() / 2];
        let naive = *naive_ms.get_or_insert(med);
        let n = frames.len() as f64;
        println!(
            "{:<46} threads {:>2}  median {:>8.1} ms  ({:>5.1}x vs naive)  windows/frame {:>9.0}  evaluated/frame {:>9.0}  pruned {:>5.1}%  early exits {:>5.1}%",
            c.name,
            c.threads,
            med,
            naive / med,
            stats.windows as f64 / n,
            stats.evaluated as f64 / n,
            100.0 * stats.pruned_by_prior as f64 / stats.windows.max(1) as f64,
            100.0 * stats.early_exits as f64 / stats.evaluated.max(1) as f64,
        );
        if let Some(sm) = scene_med {
            println!(
                "{:<46}   scene geometry median {:>6.1} ms; regions ran on {}/{} frames; windows outside regions {:>5.1}%",
                "",
                sm,
                ran_regions,
                frames.len(),
                100.0 * stats.outside_regions as f64 / stats.windows.max(1) as f64
            );
        }
        if scene_med.is_some() {
            // The search stage without the image models: the classical families' own
            // scoring. Under `segment-first` with the shipped models (every class has a shape
            // model), that is the shape family: each segment's descriptor and the shared
            // classifier (issue 27's share of a frame).
            println!(
                "{:<46}   scorers (search stage without image models) median {:>6.1} ms per frame ({:.1}% of the frame's median)",
                "",
                scorers_med,
                100.0 * scorers_med / med
            );
        }
        if let (Some(fm), Some(fx)) = (facts_med, facts_max) {
            println!(
                "{:<46}   3D facts with box3d median {:>6.3} ms, max {:>6.3} ms per frame ({:.1}% of the frame's median)",
                "",
                fm,
                fx,
                100.0 * fm / med
            );
        }
        if let Some(im) = image_med {
            println!(
                "{:<46}   image model (onnx: letterbox, inference, decode) median {:>6.1} ms per frame ({:.1}% of the frame's median)",
                "",
                im,
                100.0 * im / med
            );
        }
        rows.push(json!({
            "config": c.name, "threads": c.threads, "median_ms": med, "speedup_vs_naive": naive / med,
            "windows_per_frame": stats.windows as f64 / n, "evaluated_per_frame": stats.evaluated as f64 / n,
            "pruned_by_prior": stats.pruned_by_prior, "early_exits": stats.early_exits, "detections": dets,
            "scene_median_ms": scene_med, "facts_median_ms": facts_med, "facts_max_ms": facts_max, "frames_searched_by_regions": ran_regions, "outside_regions": stats.outside_regions,
            "image_model_median_ms": image_med, "scorers_median_ms": scorers_med,
        }));
    }
    let boost_rows = bench_boosted(&reg, &frames, &base)?;
    if let Some(p) = &a.out {
        let doc = json!({"frames": frames.len(), "templates": templates, "runs": rows, "boosted": boost_rows});
        std::fs::write(p, serde_json::to_string_pretty(&doc).expect("json"))
            .map_err(|e| format!("{}: {e}", p.display()))?;
    }
    Ok(())
}

/// Per boosted model, one thread, priors on and off: median ms per frame of the whole search
/// (features included) and of its stages, and the fraction of windows reaching each stage.
fn bench_boosted(
    reg: &Registry,
    frames: &[depthprior::raster::Frame],
    base: &DetectParams,
) -> Result<Vec<serde_json::Value>, String> {
    use depthprior::boost::search_detailed;
    use depthprior::detect::FrameFeatures;
    use depthprior::model::ModelBody;
    use depthprior::scene::plane::estimate_support_plane;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| e.to_string())?;
    let med = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let mut rows = Vec::new();
    for m in &reg.models {
        let ModelBody::Boost(bm) = &m.body else {
            continue;
        };
        for prior in [true, false] {
            let params = DetectParams {
                use_prior: prior,
                ..base.clone()
            };
            let (mut total, mut chan, mut integ, mut casc) = (vec![], vec![], vec![], vec![]);
            let mut reached = vec![0u64; bm.stages.len()];
            let (mut windows, mut by_prior, mut by_bound, mut by_stage) = (0u64, 0u64, 0u64, 0u64);
            for f in frames {
                let t = Instant::now();
                let (_, st) = pool
                    .install(|| {
                        // As the facade does for a request without a plane.
                        let params = DetectParams {
                            floor_plane: if prior {
                                estimate_support_plane(f.depth.as_ref(), &f.camera)
                            } else {
                                None
                            },
                            ..params.clone()
                        };
                        let feats = FrameFeatures::new(f);
                        search_detailed(bm, &feats, &params.search())
                    })
                    .map_err(|e| e.to_string())?;
                total.push(t.elapsed().as_secs_f64() * 1e3);
                chan.push(st.channels_ms - st.integrals_ms);
                integ.push(st.integrals_ms);
                casc.push(st.cascade_ms);
                windows += st.windows;
                by_prior += st.rejected_prior;
                by_bound += st.rejected_bound.iter().sum::<u64>();
                by_stage += st.rejected_stage.iter().sum::<u64>();
                for (r, x) in reached.iter_mut().zip(&st.reached) {
                    *r += x;
                }
            }
            let frac: Vec<f64> = reached
                .iter()
                .map(|r| *r as f64 / windows.max(1) as f64)
                .collect();
            let pct = |x: u64| 100.0 * x as f64 / windows.max(1) as f64;
            println!(
                "boosted {:<12} priors {:<3}  1 thread  median {:>7.1} ms/frame (channels {:.1}, integrals {:.1}, cascade {:.1})  windows/frame {:.0}  rejected: prior {:.1}%, bound {:.1}%, stage {:.1}%",
                m.name,
                if prior { "on" } else { "off" },
                med(total.clone()),
                med(chan.clone()),
                med(integ.clone()),
                med(casc.clone()),
                windows as f64 / frames.len() as f64,
                pct(by_prior),
                pct(by_bound),
                pct(by_stage),
            );
            let fr: Vec<String> = frac.iter().map(|f| format!("{:.3}", f)).collect();
            println!(
                "  fraction of windows reaching each stage: {}",
                fr.join(" ")
            );
            rows.push(json!({
                "model": m.name, "priors": prior, "median_ms": med(total), "channels_ms": med(chan),
                "integrals_ms": med(integ), "cascade_ms": med(casc),
                "windows_per_frame": windows as f64 / frames.len() as f64,
                "rejected_prior": by_prior, "rejected_bound": by_bound, "rejected_stage": by_stage,
                "reached_fraction": frac,
            }));
        }
    }
    Ok(rows)
}
