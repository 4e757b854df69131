//! Boosted detector benchmarks.
//!
//! - `stump/*`: one AdaBoost stump search on 2000 samples × 4116 features, one thread and
//!   all rayon threads.
//! - `frame/*`: a full 640×480 frame search (channels, integrals, priors, cascade) with one
//!   boosted model, with and without the priors.
//!
//! The frame benches use a real model and frame when `DEPTHPRIOR_BOOST_MODEL` (a
//! `*.boost.json`) and `DEPTHPRIOR_DATASET` (a COCO-with-depth folder; its first frame) are
//! set, else a synthetic table-top frame and a model with 60 random stumps over 40 features.
//! Before timing, a per-stage report (time per stage, fraction of windows reaching each
//! cascade stage, rejections per mechanism) is printed for both settings.
//!
//! Single-thread figures: `RAYON_NUM_THREADS=1 cargo bench --bench boost`.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use depthprior::boost::adaboost::{best_stump, Presorted, SampleMatrix};
use depthprior::boost::{search_detailed, BoostModel, ScaleRange, Stage, Stump};
use depthprior::detect::{DetectParams, FrameFeatures};
use depthprior::geometry::Camera;
use depthprior::model::{load_file, ModelBody};
use depthprior::prior::geometric::{Gaussian, GeometricPriors, MeasureParams, PriorSwitches};
use depthprior::raster::{Depth, Frame, Gray};

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
}

fn stump_problem() -> (SampleMatrix, Presorted, Vec<f64>) {
    let (n, nf) = (2000, 4116);
    let mut r = Rng(0x1234_5678);
    let labels: Vec<bool> = (0..n).map(|i| i % 4 == 0).collect();
    let mut values = vec![0.0f32; n * nf];
    for f in 0..nf {
        for i in 0..n {
            // Quantised like real patch statistics (many ties in HOG fractions).
            let shift = if labels[i] { 0.1 * (f % 7) as f32 } else { 0.0 };
            values[f * n + i] = ((r.unit() + shift) * 256.0).round() / 256.0;
        }
    }
    let m = SampleMatrix {
        n,
        n_features: nf,
        values,
        labels,
    };
    let ps = Presorted::new(&m);
    let w = vec![1.0 / n as f64; n];
    (m, ps, w)
}

fn synthetic_frame() -> Frame {
    let (w, h) = (640, 480);
    let cam = Camera::kinect_default(w, h);
    let mut r = Rng(99);
    let mut g = vec![0.0f32; w * h];
    let mut z = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            // A table plane seen from above at 45°, with texture and a few boxes.
            let ray_y = (y as f32 - cam.cy) / cam.fy;
            let den = 0.707 * ray_y + 0.707;
            let mut depth = 0.8 / den.max(0.3);
            let mut v = 120.0 + 30.0 * ((x as f32 * 0.05).sin() * (y as f32 * 0.07).cos());
            for (bx, by, s) in [(100, 200, 80), (300, 150, 120), (480, 260, 90)] {
                if x >= bx && x < bx + s && y >= by && y < by + s {
                    depth *= 0.85;
                    v = if (x / 6 + y / 9) % 2 == 0 {
                        220.0
                    } else {
                        60.0
                    };
                }
            }
            g[y * w + x] = v + (r.next() % 16) as f32;
            z[y * w + x] = if depth < 4.0 { depth } else { 0.0 };
        }
    }
    Frame::new(
        Gray {
            width: w,
            height: h,
            data: g,
        },
        Some(Depth::from_metres(w, h, z)),
        cam,
    )
    .expect("sizes match")
}

fn synthetic_model() -> BoostModel {
    let mut r = Rng(7);
    let feats: Vec<usize> = (0..40).map(|_| (r.next() % 4116) as usize).collect();
    let stumps: Vec<Stump> = (0..60)
        .map(|i| Stump {
            feature: feats[i % 40],
            threshold: 0.5 * r.unit(),
            polarity: if r.next().is_multiple_of(2) { 1 } else { -1 },
            alpha: 0.2 + r.unit(),
        })
        .collect();
    let ends = [2, 5, 10, 20, 35, 60];
    BoostModel {
        class: "synthetic".into(),
        window: (40, 40),
        scales: ScaleRange {
            min: 1.0,
            max: 6.0,
            step: 1.2,
        },
        stride_fraction: 0.1,
        stages: ends
            .iter()
            .map(|&e| Stage {
                end: e,
                threshold: -0.1 * e as f32,
            })
            .collect(),
        stumps,
        priors: GeometricPriors {
            size: Some([
                Gaussian {
                    mu: 0.12,
                    sigma: 0.03,
                },
                Gaussian {
                    mu: 0.12,
                    sigma: 0.03,
                },
            ]),
            height: Some(Gaussian {
                mu: 0.06,
                sigma: 0.02,
            }),
            spread: Some(Gaussian {
                mu: 0.02,
                sigma: 0.008,
            }),
        },
        measure: MeasureParams::default(),
        switches: PriorSwitches::ALL,
        layout: depthprior::boost::features::PoolLayout::V1,
    }
}

fn real_inputs() -> Option<(BoostModel, Frame)> {
    let mp = std::env::var("DEPTHPRIOR_BOOST_MODEL").ok()?;
    let dp = std::env::var("DEPTHPRIOR_DATASET").ok()?;
    let lm = load_file(std::path::Path::new(&mp)).expect("model file");
    let ModelBody::Boost(m) = lm.body else {
        panic!("{mp} is not a boosted model")
    };
    let ds = depthprior::dataset::Dataset::load(&dp).expect("dataset");
    let f = ds.load_frame(&ds.images[0]).expect("frame");
    Some((m, f))
}

fn report(model: &BoostModel, frame: &Frame) {
    for use_prior in [true, false] {
        let params = DetectParams {
            use_prior,
            ..Default::default()
        };
        let t = std::time::Instant::now();
        let feats = FrameFeatures::new(frame);
        let depth_ms = t.elapsed().as_secs_f64() * 1e3;
        let tp = std::time::Instant::now();
        let params = DetectParams {
            floor_plane: if use_prior {
                depthprior::scene::plane::estimate_support_plane(
                    frame.depth.as_ref(),
                    &frame.camera,
                )
            } else {
                None
            },
            ..params
        };
        let plane_ms = tp.elapsed().as_secs_f64() * 1e3;
        let (c, s) = search_detailed(model, &feats, &params.search()).expect("no deadline");
        let total = t.elapsed().as_secs_f64() * 1e3;
        println!(
            "priors {}: {} windows, {} candidates, total {total:.1} ms = depth integrals {depth_ms:.1} + channels+integrals {:.1} (of which integrals {:.1}) + plane {plane_ms:.1} + priors&cascade {:.1}",
            if use_prior { "on " } else { "off" },
            s.windows,
            c.len(),
            s.channels_ms,
            s.integrals_ms,
            s.cascade_ms
        );
        println!(
            "  rejected by priors alone: {} ({:.1} %)",
            s.rejected_prior,
            100.0 * s.rejected_prior as f64 / s.windows.max(1) as f64
        );
        for (i, st) in model.stages.iter().enumerate() {
            println!(
                "  stage {i} (stumps ..{}): reached {:.2} %, stage-rejected {}, bound-rejected {}",
                st.end,
                100.0 * s.reached[i] as f64 / s.windows.max(1) as f64,
                s.rejected_stage[i],
                s.rejected_bound[i]
            );
        }
    }
}

#[path = "util/cpu_time.rs"]
mod cpu_time;
use cpu_time::thread_cpu_ns;

/// Median (wall ms, thread-CPU ms) of `runs` calls of `f` on a one-thread rayon pool (the
/// closure and every parallel iterator inside it run on that one thread).
fn single_thread_ms<T: Send>(runs: usize, f: impl Fn() -> T + Sync) -> (f64, Option<f64>) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool");
    pool.install(|| {
        black_box(f());
        let (mut wall, mut cpu) = (Vec::new(), Vec::new());
        for _ in 0..runs {
            let c0 = thread_cpu_ns();
            let t = std::time::Instant::now();
            black_box(f());
            wall.push(t.elapsed().as_secs_f64() * 1e3);
            if let (Some(a), Some(b)) = (c0, thread_cpu_ns()) {
                cpu.push((b - a) as f64 * 1e-6);
            }
        }
        let med = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let c = (cpu.len() == runs).then(|| med(&mut cpu));
        (med(&mut wall), c)
    })
}

fn benches(c: &mut Criterion) {
    let (m, ps, w) = stump_problem();
    let (wall, cpu) = single_thread_ms(15, || best_stump(&m, &ps, &w, false));
    println!(
        "stump search 2000×4116, one thread: median wall {wall:.2} ms, thread CPU {:.2} ms",
        cpu.unwrap_or(f64::NAN)
    );
    c.bench_function("stump/2000x4116/serial", |b| {
        b.iter(|| black_box(best_stump(&m, &ps, &w, false)))
    });
    c.bench_function("stump/2000x4116/rayon", |b| {
        b.iter(|| black_box(best_stump(&m, &ps, &w, true)))
    });
    drop((m, ps, w));

    let (model, frame) = real_inputs().unwrap_or_else(|| (synthetic_model(), synthetic_frame()));
    println!(
        "frame {}×{}, model {:?}: {} stumps, {} stages, {} distinct features",
        frame.gray.width,
        frame.gray.height,
        model.class,
        model.stumps.len(),
        model.stages.len(),
        model.distinct_features().len()
    );
    report(&model, &frame);
    for use_prior in [true, false] {
        let params = DetectParams {
            use_prior,
            ..Default::default()
        };
        let (wall, cpu) = single_thread_ms(9, || {
            let feats = FrameFeatures::new(&frame);
            search_detailed(&model, &feats, &params.search()).expect("no deadline")
        });
        println!(
            "full frame, one thread, priors {}: median wall {wall:.1} ms, thread CPU {:.1} ms",
            if use_prior { "on" } else { "off" },
            cpu.unwrap_or(f64::NAN)
        );
    }
    let mut g = c.benchmark_group("frame");
    g.sample_size(10);
    for use_prior in [true, false] {
        let params = DetectParams {
            use_prior,
            ..Default::default()
        };
        g.bench_function(if use_prior { "priors" } else { "no_priors" }, |b| {
            b.iter(|| {
                let feats = FrameFeatures::new(&frame);
                black_box(search_detailed(&model, &feats, &params.search()).expect("no deadline"))
            })
        });
    }
    g.finish();
}

criterion_group!(boost_benches, benches);
criterion_main!(boost_benches);
