//! Raster benchmarks against baselines, on a 640×480 frame.
//!
//! - edges: ours (`detect_edges`) vs `imageproc::edges::canny` (imageproc built without rayon, so
//!   both are single-threaded);
//! - distance transform: ours (with nearest-edgel labels) vs imageproc's squared EDT (no labels)
//!   at 640×480, and vs brute force on 80×60;
//! - integral images: building `DepthIntegrals` and querying boxes vs naive per-box loops.
//!
//! The frame is `$DEPTHPRIOR_BENCH_FRAME` or `/work/shared/data/mosd-learn/rgb/learn0.png` (with
//! its depth from `../depth/`), else a generated textured image. After the criterion groups, a
//! ratio summary (median of repeated runs, measured in the same process) is printed.
//!
//! Run: `cargo bench --bench raster -- --warm-up-time 1 --measurement-time 3`.

use criterion::Criterion;
use depthprior::raster::dt::distance_transform;
use depthprior::raster::edges::{detect_edges, EdgeParams};
use depthprior::raster::integral::DepthIntegrals;
use depthprior::raster::{Depth, Gray};
use std::hint::black_box;
use std::time::Instant;

struct Input {
    source: String,
    gray: Gray,
    luma: image::GrayImage,
    depth: Depth,
}

fn load() -> Input {
    let path = std::env::var("DEPTHPRIOR_BENCH_FRAME")
        .unwrap_or_else(|_| "/work/shared/data/mosd-learn/rgb/learn0.png".to_string());
    if let Ok(img) = image::open(&path) {
        let rgb = img.to_rgb8();
        let gray = Gray::from_rgb(&rgb);
        let depth_path = path.replace("/rgb/", "/depth/");
        let depth = match image::open(&depth_path) {
            Ok(d) if depth_path != path => {
                let d = d.to_luma16();
                let z = d.as_raw().iter().map(|&v| v as f32 * 0.001).collect();
                Depth::from_metres(gray.width, gray.height, z)
            }
            _ => synthetic_depth(gray.width, gray.height),
        };
        let luma = to_luma(&gray);
        return Input {
            source: path,
            gray,
            luma,
            depth,
        };
    }
    let (w, h) = (640, 480);
    let data = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f32, (i / w) as f32);
            let blob = if (x - 320.0).powi(2) + (y - 240.0).powi(2) < 90.0f32.powi(2) {
                60.0
            } else {
                0.0
            };
            128.0 + 40.0 * (x * 0.07).sin() * (y * 0.05).cos() + blob + ((i * 7919) % 17) as f32
        })
        .collect();
    let gray = Gray {
        width: w,
        height: h,
        data,
    };
    Input {
        source: "generated 640x480 texture".to_string(),
        luma: to_luma(&gray),
        depth: synthetic_depth(w, h),
        gray,
    }
}

fn synthetic_depth(w: usize, h: usize) -> Depth {
    let z = (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            if (200..440).contains(&x) && (150..350).contains(&y) {
                0.8
            } else {
                1.2 + y as f32 * 0.001
            }
        })
        .collect();
    Depth::from_metres(w, h, z)
}

fn to_luma(g: &Gray) -> image::GrayImage {
    image::GrayImage::from_raw(
        g.width as u32,
        g.height as u32,
        g.data
            .iter()
            .map(|v| v.round().clamp(0.0, 255.0) as u8)
            .collect(),
    )
    .expect("buffer size")
}

/// imageproc's Canny thresholds are on the raw (unnormalised) Sobel magnitude: ours × 8.
fn imageproc_canny(luma: &image::GrayImage, p: &EdgeParams) -> image::GrayImage {
    imageproc::edges::canny(luma, p.low * 8.0, p.high * 8.0)
}

fn brute_dt(w: usize, h: usize, mask: &[u8]) -> Vec<f32> {
    let edgels: Vec<(f32, f32)> = (0..w * h)
        .filter(|&i| mask[i] != 0)
        .map(|i| ((i % w) as f32, (i / w) as f32))
        .collect();
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f32, (i / w) as f32);
            edgels
                .iter()
                .map(|&(ex, ey)| (ex - x) * (ex - x) + (ey - y) * (ey - y))
                .fold(f32::INFINITY, f32::min)
                .sqrt()
        })
        .collect()
}

/// Sliding `size × size` windows with the given stride, in raster order (how the detector
/// scans), so table look-ups have the locality they have in use.
fn boxes(w: usize, h: usize, size: usize, stride: usize) -> Vec<[usize; 4]> {
    let mut out = Vec::new();
    for y0 in (0..=h - size).step_by(stride) {
        for x0 in (0..=w - size).step_by(stride) {
            out.push([x0, y0, x0 + size, y0 + size]);
        }
    }
    out
}

fn naive_stats(d: &Depth, b: &[usize; 4]) -> (f64, f64, f64) {
    let (mut n, mut s, mut s2) = (0f64, 0f64, 0f64);
    for y in b[1]..b[3] {
        for &z in &d.data[y * d.width + b[0]..y * d.width + b[2]] {
            if z > 0.0 {
                n += 1.0;
                s += z as f64;
                s2 += (z as f64) * (z as f64);
            }
        }
    }
    (n, s, s2)
}

fn small_mask(input: &Input) -> (usize, usize, Vec<u8>) {
    let full = detect_edges(&input.gray, None, &EdgeParams::intensity_only());
    let (w, h) = (80, 60);
    let (fw, fh) = (input.gray.width, input.gray.height);
    let mask = (0..w * h)
        .map(|i| full.edges[((i / w) * fh / h) * fw + (i % w) * fw / w])
        .collect();
    (w, h, mask)
}

fn benches(c: &mut Criterion, input: &Input) {
    let p = EdgeParams::default();
    let pi = EdgeParams::intensity_only();
    let (w, h) = (input.gray.width, input.gray.height);

    let mut g = c.benchmark_group("edges");
    g.bench_function("ours_intensity", |b| {
        b.iter(|| detect_edges(black_box(&input.gray), None, &pi))
    });
    g.bench_function("ours_intensity_plus_depth", |b| {
        b.iter(|| detect_edges(black_box(&input.gray), Some(&input.depth), &p))
    });
    g.bench_function("imageproc_canny", |b| {
        b.iter(|| imageproc_canny(black_box(&input.luma), &pi))
    });
    g.finish();

    let mask = detect_edges(&input.gray, Some(&input.depth), &p).edges;
    let mask_img =
        image::GrayImage::from_raw(w as u32, h as u32, mask.iter().map(|&m| m * 255).collect())
            .unwrap();
    let mut g = c.benchmark_group("distance_transform");
    g.bench_function("ours_with_labels_640x480", |b| {
        b.iter(|| distance_transform(w, h, black_box(&mask)))
    });
    g.bench_function("imageproc_squared_edt_640x480", |b| {
        b.iter(|| {
            imageproc::distance_transform::euclidean_squared_distance_transform(black_box(
                &mask_img,
            ))
        })
    });
    let (sw, sh, small) = small_mask(input);
    g.bench_function("ours_with_labels_80x60", |b| {
        b.iter(|| distance_transform(sw, sh, black_box(&small)))
    });
    g.bench_function("brute_force_80x60", |b| {
        b.iter(|| brute_dt(sw, sh, black_box(&small)))
    });
    g.finish();

    let bx = boxes(w, h, 48, 8);
    let mut g = c.benchmark_group("integral");
    g.bench_function("ours_build_plus_stats_48px_windows_stride8", |b| {
        b.iter(|| {
            let di = DepthIntegrals::new(black_box(&input.depth));
            bx.iter()
                .map(|q| di.stats(q[0], q[1], q[2], q[3]).mean)
                .sum::<f64>()
        })
    });
    g.bench_function("naive_stats_48px_windows_stride8", |b| {
        b.iter(|| {
            bx.iter()
                .map(|q| naive_stats(black_box(&input.depth), q).1)
                .sum::<f64>()
        })
    });
    g.finish();
}

#[path = "util/cpu_time.rs"]
mod cpu_time;
use cpu_time::thread_cpu_ns;

/// Median (wall ms, CPU ms) per call over `runs` batches; each batch repeats `f` enough times to
/// last ≥ 2 ms, so the cost of reading the clocks is negligible.
fn median_ms<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, Option<f64>) {
    let s = Instant::now();
    black_box(f());
    let once = s.elapsed().as_secs_f64();
    let reps = ((2e-3 / once.max(1e-9)).ceil() as usize).clamp(1, 10_000);
    let mut wall = Vec::with_capacity(runs);
    let mut cpu = Vec::with_capacity(runs);
    for _ in 0..runs {
        let c0 = thread_cpu_ns();
        let s = Instant::now();
        for _ in 0..reps {
            black_box(f());
        }
        wall.push(s.elapsed().as_secs_f64() * 1e3 / reps as f64);
        if let (Some(c0), Some(c1)) = (c0, thread_cpu_ns()) {
            cpu.push((c1 - c0) as f64 * 1e-6 / reps as f64);
        }
    }
    let med = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let c = (cpu.len() == runs).then(|| med(&mut cpu));
    (med(&mut wall), c)
}

fn ratio_summary(input: &Input) {
    let p = EdgeParams::default();
    let pi = EdgeParams::intensity_only();
    let (w, h) = (input.gray.width, input.gray.height);
    let ours_e = detect_edges(&input.gray, None, &pi);
    let theirs_e = imageproc_canny(&input.luma, &pi);
    let theirs_count = theirs_e.as_raw().iter().filter(|&&v| v != 0).count();
    let mask = detect_edges(&input.gray, Some(&input.depth), &p).edges;
    let mask_img =
        image::GrayImage::from_raw(w as u32, h as u32, mask.iter().map(|&m| m * 255).collect())
            .unwrap();
    let (sw, sh, small) = small_mask(input);
    let bx = boxes(w, h, 48, 8);

    println!(
        "\n== ratio summary (median of 21 batches each, same process; wall and thread CPU) =="
    );
    println!("frame: {} ({w}x{h})", input.source);
    let row = |name: &str, ours: (f64, Option<f64>), base: (f64, Option<f64>)| {
        println!(
            "{name:<38} wall: ours {:8.3} ms, baseline {:9.3} ms, baseline/ours {:5.1}x",
            ours.0,
            base.0,
            base.0 / ours.0
        );
        if let (Some(a), Some(b)) = (ours.1, base.1) {
            println!(
                "{:<38}  cpu: ours {a:8.3} ms, baseline {b:9.3} ms, baseline/ours {:5.1}x",
                "",
                b / a
            );
        }
    };
    let a = median_ms(21, || detect_edges(&input.gray, None, &pi));
    let b = median_ms(21, || imageproc_canny(&input.luma, &pi));
    row("edges vs imageproc::canny", a, b);
    println!(
        "    edgels: ours {} (sigma {}), imageproc {theirs_count} (sigma 1.4), same thresholds",
        ours_e.count(),
        pi.sigma
    );
    let a = median_ms(21, || detect_edges(&input.gray, Some(&input.depth), &p));
    println!(
        "{:<38} wall: ours {:8.3} ms, cpu {:.3?} ms",
        "edges incl. depth discontinuities", a.0, a.1
    );
    let a = median_ms(21, || distance_transform(w, h, &mask));
    let b = median_ms(21, || {
        imageproc::distance_transform::euclidean_squared_distance_transform(&mask_img)
    });
    row("DT 640x480 vs imageproc squared EDT", a, b);
    let a = median_ms(21, || distance_transform(sw, sh, &small));
    let b = median_ms(21, || brute_dt(sw, sh, &small));
    row("DT 80x60 vs brute force", a, b);
    let a = median_ms(21, || {
        let di = DepthIntegrals::new(&input.depth);
        bx.iter()
            .map(|q| di.stats(q[0], q[1], q[2], q[3]).mean)
            .sum::<f64>()
    });
    let b = median_ms(21, || {
        bx.iter()
            .map(|q| naive_stats(&input.depth, q).1)
            .sum::<f64>()
    });
    row(
        &format!("integral build + {} windows vs naive", bx.len()),
        a,
        b,
    );
}

fn main() {
    let input = load();
    let mut c = Criterion::default().configure_from_args();
    benches(&mut c, &input);
    c.final_summary();
    ratio_summary(&input);
}
