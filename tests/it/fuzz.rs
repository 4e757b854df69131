//! Bounded, structure-aware fuzzing on stable (the proptest-equivalent of cargo-fuzz): start
//! from valid inputs, mutate bytes and structure, and feed (1) multipart bodies through the
//! server's parser into a `Frame` and (2) model files through the loader (and, when one
//! loads, a detection with it). A crash is a panic, or a decode that held more memory at
//! once than the limits allow; crashing inputs are written to `target/fuzz-crashes/`.
//!
//! Each target runs for `DEPTHPRIOR_FUZZ_SECS` seconds (default 2, so `cargo test` keeps a
//! short run); `DEPTHPRIOR_FUZZ_SEED` picks the seed. Long run:
//! `DEPTHPRIOR_FUZZ_SECS=60 cargo test --test it fuzz -- --nocapture`.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use bytes::Bytes;
use depthprior::detect::{detect, DetectParams};
use depthprior::geometry::Camera;
use depthprior::model::{parse_model, Registry};
use depthprior::raster::decode::Limits;
use depthprior::raster::{Frame, Gray};
use depthprior::server::extract::{
    decode_frame, parse_json_body, parse_multipart, Resolved, RouteKind,
};
use serde_json::Value;

use crate::alloc::peak_bytes;
use crate::reliability::{boost_file_bytes, jpeg, npy_f32, pfm, rgb_png, tiff_f32};
use crate::server::{depth_png, gray_png, model_file_bytes, registry, BOUNDARY};

/// xorshift64*: small, seedable, good enough to pick mutations.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    fn chance(&mut self, one_in: usize) -> bool {
        self.below(one_in) == 0
    }
}

fn budget() -> Duration {
    let s = std::env::var("DEPTHPRIOR_FUZZ_SECS")
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
        .unwrap_or(2.0);
    Duration::from_secs_f64(s.max(0.1))
}

fn seed() -> u64 {
    std::env::var("DEPTHPRIOR_FUZZ_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0x5eed_0007)
}

const INTERESTING_U32: &[u32] = &[
    0,
    1,
    2,
    0x7f,
    0xff,
    0x7fff,
    0xffff,
    100_000,
    0x7fff_ffff,
    0xffff_ffff,
];
const INTERESTING_BYTES: &[u8] = b"\x00\xff\x7f\x80\x01-+.0123456789eE\"{}[],:\r\n";

/// One to four byte-level mutations; `other` is spliced from.
fn mutate_bytes(rng: &mut Rng, data: &mut Vec<u8>, other: &[u8]) {
    for _ in 0..1 + rng.below(4) {
        let len = data.len();
        match rng.below(9) {
            0 if len > 0 => {
                let i = rng.below(len);
                data[i] ^= 1 << rng.below(8);
            }
            1 if len > 0 => {
                let i = rng.below(len);
                data[i] = INTERESTING_BYTES[rng.below(INTERESTING_BYTES.len())];
            }
            2 if len > 0 => {
                let i = rng.below(len);
                let n = 1 + rng.below((len - i).min(64));
                data.drain(i..i + n);
            }
            3 => {
                let i = rng.below(len + 1);
                let n = 1 + rng.below(16);
                let ins: Vec<u8> = (0..n).map(|_| rng.next() as u8).collect();
                data.splice(i..i, ins);
            }
            4 if len > 0 => {
                let i = rng.below(len);
                let n = 1 + rng.below((len - i).min(256));
                let chunk = data[i..i + n].to_vec();
                let at = rng.below(len + 1);
                data.splice(at..at, chunk);
            }
            5 if len > 1 => data.truncate(rng.below(len)),
            6 if !other.is_empty() => {
                let i = rng.below(other.len());
                let n = 1 + rng.below((other.len() - i).min(256));
                let at = rng.below(len + 1);
                data.splice(at..at, other[i..i + n].iter().copied());
            }
            7 if len >= 4 => {
                let i = rng.below(len - 3);
                let v = INTERESTING_U32[rng.below(INTERESTING_U32.len())];
                let b = if rng.chance(2) {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                };
                data[i..i + 4].copy_from_slice(&b);
            }
            _ if len > 0 => {
                let i = rng.below(len);
                data[i] = rng.next() as u8;
            }
            _ => data.push(rng.next() as u8),
        }
    }
}

/// Inputs that once crashed a target, kept as regressions: `tests/data/fuzz/<target>-*.bin`.
fn regressions(name: &str) -> Vec<Vec<u8>> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/fuzz");
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| rd.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    files.retain(|p| {
        p.file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.starts_with(&format!("{name}-")))
    });
    files.sort();
    files.iter().map(|p| std::fs::read(p).unwrap()).collect()
}

/// Run `exec` on the saved regressions, then on mutated inputs for the budget; return
/// (executions, crashes).
fn run_target(
    name: &str,
    mut next_input: impl FnMut(&mut Rng) -> Vec<u8>,
    exec: impl Fn(&[u8]) -> Result<(), String>,
) -> (u64, u64) {
    let mut rng = Rng(seed() ^ name.len() as u64);
    let t = Instant::now();
    let (mut execs, mut crashes) = (0u64, 0u64);
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/fuzz-crashes");
    let mut saved = regressions(name).into_iter();
    while t.elapsed() < budget() {
        let input = saved.next().unwrap_or_else(|| next_input(&mut rng));
        execs += 1;
        let r = catch_unwind(AssertUnwindSafe(|| exec(&input)));
        let why = match r {
            Ok(Ok(())) => continue,
            Ok(Err(why)) => why,
            Err(p) => p
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "panic".into()),
        };
        crashes += 1;
        let _ = std::fs::create_dir_all(&dir);
        let f = dir.join(format!("{name}-{execs}.bin"));
        let _ = std::fs::write(&f, &input);
        eprintln!(
            "fuzz {name}: crash #{crashes}: {why} (input saved to {})",
            f.display()
        );
    }
    eprintln!(
        "fuzz {name}: {execs} executions, {crashes} crashes in {:.1} s (seed {:#x})",
        t.elapsed().as_secs_f64(),
        seed()
    );
    (execs, crashes)
}

type Part = (String, Option<&'static str>, Vec<u8>);

fn body_of(parts: &[Part]) -> Vec<u8> {
    let mut b = Vec::new();
    for (name, file, data) in parts {
        b.extend_from_slice(format!("--{BOUNDARY}\r\n").as_bytes());
        match file {
            Some(f) => b.extend_from_slice(
                format!(
                    "Content-Disposition: form-data; name=\"{name}\"; filename=\"{f}\"\r\n\r\n"
                )
                .as_bytes(),
            ),
            None => b.extend_from_slice(
                format!("Content-Disposition: form-data; name=\"{name}\"\r\n\r\n").as_bytes(),
            ),
        }
        b.extend_from_slice(data);
        b.extend_from_slice(b"\r\n");
    }
    b.extend_from_slice(format!("--{BOUNDARY}--\r\n").as_bytes());
    b
}

fn part(name: &str, file: Option<&'static str>, data: Vec<u8>) -> Part {
    (name.to_string(), file, data)
}

fn multipart_seeds() -> Vec<Vec<Part>> {
    let (w, h) = (24u32, 18u32);
    let n = (w * h) as usize;
    vec![
        vec![part("image", Some("a.png"), gray_png(w, h))],
        vec![
            part("image", Some("a.png"), rgb_png(w, h)),
            part("depth", Some("d.png"), depth_png(w, h, 1200)),
            part(
                "params",
                None,
                br#"{"min_score": 0.2, "fx": 300, "models": ["box"], "max_detections": 5}"#
                    .to_vec(),
            ),
        ],
        vec![
            part("image", Some("a.jpg"), jpeg(w, h)),
            part("depth", Some("d.tiff"), tiff_f32(w, h, &vec![1.5; n])),
            part("fx", None, b"500".to_vec()),
            part("use_prior", None, b"true".to_vec()),
        ],
        vec![
            part("image", Some("a.png"), gray_png(w, h)),
            part(
                "depth",
                Some("d.npy"),
                npy_f32(w as usize, h as usize, &vec![0.8; n]),
            ),
            part("floor_plane", None, b"0,-1,0,1.2".to_vec()),
        ],
        vec![
            part("image", Some("a.png"), gray_png(w, h)),
            part("depth", Some("d.pfm"), pfm(w as usize, h as usize, 12.0)),
            part("baseline_m", None, b"0.12".to_vec()),
            part("fx", None, b"525".to_vec()),
            part(
                "params",
                None,
                br#"{"camera_height_m": 1.1, "camera_pitch_deg": 20, "timeout_ms": 5000}"#.to_vec(),
            ),
        ],
        vec![
            part("image", Some("a.ppm"), {
                let mut b = format!("P6\n{w} {h}\n255\n").into_bytes();
                b.extend(std::iter::repeat_n(120u8, n * 3));
                b
            }),
            part("min_confidence", None, b"0.4".to_vec()),
            part("api_key", None, b"k".to_vec()),
        ],
    ]
}

/// Structure-aware: mutate one part's content, a part's name, the set of parts, or the
/// whole body's bytes.
fn mutate_multipart(rng: &mut Rng, seeds: &[Vec<Part>]) -> Vec<u8> {
    let mut parts = seeds[rng.below(seeds.len())].clone();
    let donor = &seeds[rng.below(seeds.len())];
    let donor_part = &donor[rng.below(donor.len())].2;
    match rng.below(6) {
        0..=2 => {
            let i = rng.below(parts.len());
            mutate_bytes(rng, &mut parts[i].2, donor_part);
        }
        3 => {
            let names = [
                "image",
                "depth",
                "params",
                "fx",
                "models",
                "min_score",
                "max_detections",
                "x",
                "",
            ];
            let i = rng.below(parts.len());
            parts[i].0 = names[rng.below(names.len())].to_string();
        }
        4 => {
            let i = rng.below(parts.len());
            if rng.chance(2) {
                parts.remove(i);
            } else {
                let p = parts[i].clone();
                parts.push(p);
            }
        }
        _ => {
            let mut b = body_of(&parts);
            mutate_bytes(rng, &mut b, donor_part);
            return b;
        }
    }
    body_of(&parts)
}

/// Limits of the fuzz runs, and the most a decode may hold at once: the decoder's budget
/// (8 bytes a pixel + 1 MiB) plus the frame (RGB, grey, depth: 11 bytes a pixel), the input
/// and its copies. A bomb that escaped the header check would exceed it by orders of magnitude.
const LIMITS: Limits = Limits {
    max_pixels: 65_536,
    max_bytes: 1 << 20,
};

fn alloc_bound(input: usize) -> usize {
    LIMITS.max_pixels as usize * 24 + (2 << 20) + 4 * input
}

/// A decode's outcome is fine when an error is a table code with a message and the decode
/// held no more than [`alloc_bound`] at once.
fn verdict(
    r: &Result<(), depthprior::server::ApiError>,
    peak: usize,
    input: usize,
) -> Result<(), String> {
    if let Err(e) = r {
        assert!(!e.message.is_empty(), "{e:?}");
    }
    if peak > alloc_bound(input) {
        return Err(format!("{peak} bytes held at once for a {input} byte body"));
    }
    Ok(())
}

#[test]
fn fuzz_multipart_into_frame() {
    let seeds = multipart_seeds();
    let reg = registry();
    let rt = tokio::runtime::Builder::new_current_thread()
        .build()
        .unwrap();
    let ct = format!("multipart/form-data; boundary={BOUNDARY}");
    let (execs, crashes) = run_target(
        "multipart",
        |rng| mutate_multipart(rng, &seeds),
        |body| {
            let kind = if body.len() % 2 == 0 {
                RouteKind::Detect
            } else {
                RouteKind::DeepStack
            };
            let (r, peak) = peak_bytes(|| {
                let up = rt.block_on(parse_multipart(&ct, Bytes::copy_from_slice(body), kind))?;
                let res = Resolved::new(&up.params, &reg, Duration::from_secs(60))?;
                decode_frame(&up, &res, &LIMITS).map(|_| ())
            });
            verdict(&r, peak, body.len())
        },
    );
    assert!(execs > 0);
    assert_eq!(crashes, 0, "see target/fuzz-crashes/");
}

#[test]
fn fuzz_json_body_into_frame() {
    use base64::Engine;
    let b64 = |b: &[u8]| base64::engine::general_purpose::STANDARD.encode(b);
    let seeds: Vec<Vec<u8>> = vec![
        serde_json::json!({"image": b64(&gray_png(24, 18)), "params": {"min_score": 0.1}}).to_string().into_bytes(),
        serde_json::json!({"image": b64(&rgb_png(24, 18)), "depth": b64(&depth_png(24, 18, 900)), "params": {"fx": 400, "models": ["box2"]}}).to_string().into_bytes(),
    ];
    let reg = registry();
    let (execs, crashes) = run_target(
        "json",
        |rng| {
            let mut b = seeds[rng.below(seeds.len())].clone();
            let other = &seeds[rng.below(seeds.len())];
            mutate_bytes(rng, &mut b, other);
            b
        },
        |body| {
            let (r, peak) = peak_bytes(|| {
                let up = parse_json_body(body)?;
                let res = Resolved::new(&up.params, &reg, Duration::from_secs(60))?;
                decode_frame(&up, &res, &LIMITS).map(|_| ())
            });
            verdict(&r, peak, body.len())
        },
    );
    assert!(execs > 0);
    assert_eq!(crashes, 0, "see target/fuzz-crashes/");
}

/// JSON-aware mutation of a model file: replace a leaf by an extreme value, drop a key, or
/// duplicate an array element.
fn mutate_model_json(rng: &mut Rng, v: &mut Value) {
    fn leaves(v: &Value, path: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
        match v {
            Value::Object(m) => {
                for (k, c) in m {
                    path.push(k.clone());
                    out.push(path.clone());
                    leaves(c, path, out);
                    path.pop();
                }
            }
            Value::Array(a) => {
                for (i, c) in a.iter().enumerate().take(8) {
                    path.push(i.to_string());
                    out.push(path.clone());
                    leaves(c, path, out);
                    path.pop();
                }
            }
            _ => {}
        }
    }
    let mut all = Vec::new();
    leaves(v, &mut Vec::new(), &mut all);
    if all.is_empty() {
        return;
    }
    let path = &all[rng.below(all.len())];
    let (last, parent_path) = path.split_last().unwrap();
    let mut parent = &mut *v;
    for k in parent_path {
        parent = match parent {
            Value::Object(m) => m.get_mut(k).unwrap(),
            Value::Array(a) => &mut a[k.parse::<usize>().unwrap()],
            _ => return,
        };
    }
    let extremes = [
        serde_json::json!(0),
        serde_json::json!(-1),
        serde_json::json!(1e300),
        serde_json::json!(-1e300),
        serde_json::json!(1e-300),
        serde_json::json!(u64::MAX),
        serde_json::json!(4097),
        serde_json::json!(64),
        serde_json::json!(0.5),
        serde_json::json!("NaN"),
        serde_json::json!("../../etc/passwd"),
        serde_json::json!(null),
        serde_json::json!([]),
        serde_json::json!({}),
    ];
    match (rng.below(4), parent) {
        (0, Value::Object(m)) => {
            m.remove(last);
        }
        (1, Value::Array(a)) if !a.is_empty() => {
            let i = rng.below(a.len());
            let e = a[i].clone();
            for _ in 0..1 + rng.below(40) {
                a.push(e.clone());
            }
        }
        (_, Value::Object(m)) => {
            m.insert(last.clone(), extremes[rng.below(extremes.len())].clone());
        }
        (_, Value::Array(a)) => {
            let i: usize = last.parse().unwrap();
            a[i] = extremes[rng.below(extremes.len())].clone();
        }
        _ => {}
    }
}

#[test]
fn fuzz_model_loading() {
    let seeds: Vec<Vec<u8>> = vec![model_file_bytes("cube", "1"), boost_file_bytes("cascade")];
    let values: Vec<Value> = seeds
        .iter()
        .map(|b| serde_json::from_slice(b).unwrap())
        .collect();
    let frame = {
        let (w, h) = (48usize, 36usize);
        let mut g = Gray::filled(w, h, 30.0);
        for y in 8..28 {
            for x in 12..36 {
                g.data[y * w + x] = 210.0;
            }
        }
        Frame::new(g, None, Camera::kinect_default(w, h)).unwrap()
    };
    let (execs, crashes) = run_target(
        "model",
        |rng| {
            let i = rng.below(seeds.len());
            if rng.chance(3) {
                let mut b = seeds[i].clone();
                mutate_bytes(rng, &mut b, &seeds[1 - i]);
                b
            } else {
                let mut v = values[i].clone();
                for _ in 0..1 + rng.below(3) {
                    mutate_model_json(rng, &mut v);
                }
                serde_json::to_vec(&v).unwrap()
            }
        },
        |bytes| {
            match parse_model("fuzz.model.json", bytes) {
                Err(e) => {
                    let msg = e.to_string();
                    assert!(msg.starts_with("fuzz.model.json: "), "{msg}");
                }
                Ok(m) => {
                    // A model that loads must also run (bounded by a deadline).
                    let reg = Registry::from_models(vec![m]).unwrap();
                    let p = DetectParams {
                        deadline: Some(Instant::now() + Duration::from_millis(500)),
                        ..DetectParams::default()
                    };
                    let _ = detect(&reg, &[], &frame, &p);
                }
            }
            Ok(())
        },
    );
    assert!(execs > 0);
    assert_eq!(crashes, 0, "see target/fuzz-crashes/");
}

/// Replay saved inputs, stage by stage, with what each held at most:
/// `DEPTHPRIOR_FUZZ_REPLAY=target/fuzz-crashes/multipart-1.bin cargo test --test it fuzz_replay -- --ignored --nocapture`
/// (several paths: separated by `:`).
#[test]
#[ignore = "replays DEPTHPRIOR_FUZZ_REPLAY"]
fn fuzz_replay() {
    use depthprior::raster::decode::{decode_depth, decode_image, DepthSpec};
    let paths = std::env::var("DEPTHPRIOR_FUZZ_REPLAY").unwrap_or_default();
    let rt = tokio::runtime::Builder::new_current_thread()
        .build()
        .unwrap();
    let ct = format!("multipart/form-data; boundary={BOUNDARY}");
    for p in paths.split(':').filter(|p| !p.is_empty()) {
        let bytes = std::fs::read(p).unwrap();
        let name = PathBuf::from(p)
            .file_name()
            .unwrap()
            .to_string_lossy()
            .to_string();
        eprintln!("== {p} ({} bytes)", bytes.len());
        if name.starts_with("model") {
            eprintln!(
                "{:?}",
                parse_model("replay.model.json", &bytes).map(|m| m.name)
            );
            continue;
        }
        let up = if name.starts_with("json") {
            parse_json_body(&bytes)
        } else {
            rt.block_on(parse_multipart(&ct, Bytes::from(bytes), RouteKind::Detect))
        };
        let up = match up {
            Ok(u) => u,
            Err(e) => {
                eprintln!("parse: {e}");
                continue;
            }
        };
        let (r, peak) = peak_bytes(|| decode_image(&up.image, &LIMITS).map(|i| i.dimensions()));
        eprintln!("image: {r:?}, held {peak} bytes");
        if let Some(d) = &up.depth {
            let spec = DepthSpec {
                depth_scale: None,
                baseline_m: up.params.baseline_m.map(|b| b as f32),
                fx: Some(500.0),
            };
            let (r, peak) =
                peak_bytes(|| decode_depth(d, &spec, &LIMITS).map(|d| (d.width, d.height)));
            eprintln!("depth: {r:?}, held {peak} bytes");
        }
    }
}
