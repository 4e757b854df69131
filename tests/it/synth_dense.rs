//! `depthprior synth --tabletop dense` through the real binary: the dataset it writes reads
//! back with `Dataset::load` (shipped category ids, intrinsics, masks matching the areas,
//! 16-bit depth), and `eval --proposals` reports its recall by clutter level.

use std::path::Path;
use std::process::{Command, Output};

use depthprior::dataset::Dataset;

/// The binary run with `args` in `dir`.
fn depthprior(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_depthprior"))
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap()
}

/// `synth --tabletop dense --count 2 --seed SEED` at 320×240 into `dir/ds`.
fn two_dense_frames(dir: &Path, seed: &str) {
    let out = depthprior(
        dir,
        &[
            "synth",
            "--tabletop",
            "dense",
            "--count",
            "2",
            "--seed",
            seed,
            "--width",
            "320",
            "--height",
            "240",
            "--out",
            "ds",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn dense_tabletop_dataset_round_trips_and_reports_clutter_levels() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| {
        let out = depthprior(tmp.path(), args);
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout).unwrap()
    };
    two_dense_frames(tmp.path(), "3");
    let ds = Dataset::load(tmp.path().join("ds")).unwrap();
    assert_eq!(ds.images.len(), 2);
    // The shared taxonomy's ids, as in the shipped data's annotations.json.
    let ids = "box=1 bowl=3 mug=4 can=5 tin=6 pot=7 tube=8";
    for (name, id) in ids.split(' ').filter_map(|p| p.split_once('=')) {
        assert_eq!(ds.category_id(name), Some(id.parse().unwrap()), "{name}");
    }
    for rec in &ds.images {
        let anns = ds.annotations_of(rec.id);
        assert!((10..=25).contains(&anns.len()), "{} objects", anns.len());
        let fr = ds.load_frame(rec).unwrap();
        // fx drawn in 260–1050 px at 640 px width: here half that.
        assert!(
            (130.0..=525.0).contains(&fr.camera.fx),
            "fx {}",
            fr.camera.fx
        );
        assert_eq!((fr.gray.width, fr.gray.height), (320, 240));
        let depth = fr.depth.expect("depth");
        let mask = ds.load_mask(rec).unwrap().expect("mask");
        for an in anns {
            let v = an.mask_value.unwrap() as u8;
            let px: Vec<(u32, u32)> = mask
                .enumerate_pixels()
                .filter(|p| p.2[0] == v)
                .map(|p| (p.0, p.1))
                .collect();
            assert_eq!(px.len() as f32, an.area);
            // The depth read back (mm) is near the object's centroid depth: within its size.
            let c = an.extra["centroid_m"][2].as_f64().unwrap() as f32;
            let e: f32 = (0..3)
                .map(|k| an.extra["extent_m"][k].as_f64().unwrap() as f32)
                .fold(0.0, f32::max);
            let zs: Vec<f32> = px
                .iter()
                .map(|(x, y)| depth.at(*x as usize, *y as usize))
                .filter(|z| *z > 0.0)
                .collect();
            assert!(zs.iter().all(|z| (z - c).abs() <= e + 0.05), "depth vs {c}");
        }
    }
    let out = run(&["eval", "--dataset", "ds", "--proposals"]);
    assert!(out.contains("by clutter"), "{out}");
    let rows: Vec<&str> = out
        .lines()
        .skip_while(|l| !l.starts_with("by clutter"))
        .skip(2)
        .take_while(|l| l.starts_with(|c: char| c.is_ascii_digit()))
        .collect();
    let frames: usize = rows
        .iter()
        .map(|l| {
            l.split_whitespace()
                .nth(1)
                .unwrap()
                .parse::<usize>()
                .unwrap()
        })
        .sum();
    assert_eq!(frames, 2, "{out}");
    assert!(rows
        .iter()
        .all(|l| ["6-10", "11-15", "16-25"].contains(&l.split_whitespace().next().unwrap())));
}

/// Issue 27: `eval --shape-train-extra` trains the shape classifier on a procedural dataset
/// too, and `--shape-train-extra-only` on it alone; `--shape-train-extra-max` caps its
/// samples and `--shape-train-extra-weigh-as` weighs them all down; a missing folder is an error that names the flag. Two small dense frames, the
/// same folder as the evaluated set, so this checks the plumbing, not accuracy.
#[test]
fn shape_training_takes_a_procedural_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    two_dense_frames(tmp.path(), "5");
    let run = |args: &[&str]| depthprior(tmp.path(), args);
    let eval = |extra: &[&str]| {
        let mut args = vec![
            "eval",
            "--dataset",
            "ds",
            "--folds",
            "2",
            "--shape-only",
            "--shape-noise-copies",
            "0",
        ];
        args.extend_from_slice(extra);
        run(&args)
    };
    let only = eval(&[
        "--shape-train-extra",
        "ds",
        "--shape-train-extra-only",
        "--shape-train-extra-max",
        "7",
    ]);
    let err = String::from_utf8_lossy(&only.stderr);
    assert!(only.status.success(), "{err}");
    // The procedural samples alone, capped at 7, computed for the first split and kept for
    // the second: both splits train on those 7.
    assert_eq!(err.matches("  shape: 7 segments").count(), 2, "{err}");
    assert_eq!(
        err.matches("  shape: 7 samples from ds").count(),
        1,
        "{err}"
    );
    assert!(String::from_utf8_lossy(&only.stdout).contains("mean"));
    // `--shape-train-extra-weigh-as N` keeps every sample, each weighing N / their number.
    let weighed = eval(&[
        "--shape-train-extra",
        "ds",
        "--shape-train-extra-only",
        "--shape-train-extra-weigh-as",
        "3",
    ]);
    let err = String::from_utf8_lossy(&weighed.stderr);
    assert!(weighed.status.success(), "{err}");
    let line = err
        .lines()
        .find(|l| l.contains(" samples from ds, each of weight "))
        .unwrap_or_else(|| panic!("{err}"));
    let count: f32 = line.split_whitespace().nth(1).unwrap().parse().unwrap();
    let weight: f32 = line.rsplit(' ').next().unwrap().parse().unwrap();
    assert!(count > 7.0, "{line}");
    assert!((weight - 3.0 / count).abs() < 1e-4, "{line}");
    let zero = eval(&[
        "--shape-train-extra",
        "ds",
        "--shape-train-extra-weigh-as",
        "0",
    ]);
    let err = String::from_utf8_lossy(&zero.stderr);
    assert!(!zero.status.success());
    assert!(err.contains("--shape-train-extra-weigh-as"), "{err}");
    // A subset and a weighting at once are refused by the argument parser.
    assert!(!eval(&[
        "--shape-train-extra",
        "ds",
        "--shape-train-extra-max",
        "7",
        "--shape-train-extra-weigh-as",
        "3",
    ])
    .status
    .success());
    let missing = eval(&["--shape-train-extra", "nowhere"]);
    let err = String::from_utf8_lossy(&missing.stderr);
    assert!(!missing.status.success());
    assert!(err.contains("--shape-train-extra"), "{err}");
    // `--shape-train-extra-only` alone is refused by the argument parser.
    assert!(!eval(&["--shape-train-extra-only"]).status.success());
    // `build-models` records how the procedural folder was rendered (its `synth` info), and
    // the weighting, in every shape model it writes.
    let built = run(&[
        "build-models",
        "--dataset",
        "ds",
        "--out",
        "m",
        "--families",
        "shape",
        "--shape-rounds",
        "5",
        "--shape-train-extra",
        "ds",
        "--shape-train-extra-weigh-as",
        "3",
    ]);
    assert!(
        built.status.success(),
        "{}",
        String::from_utf8_lossy(&built.stderr)
    );
    let files: Vec<_> = std::fs::read_dir(tmp.path().join("m"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(".shape.json"))
        .collect();
    assert!(!files.is_empty());
    for f in files {
        let doc: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&f).unwrap()).unwrap();
        assert_eq!(
            doc["training"]["procedural"]["weigh_as"],
            3,
            "{}",
            f.display()
        );
        assert!(doc["training"]["command"]
            .as_str()
            .unwrap()
            .contains("--shape-train-extra-weigh-as 3"));
        let r = &doc["training"]["procedural"]["rendered_by"];
        assert_eq!(r["seed"], 5, "{}: {r}", f.display());
        assert_eq!(r["layout"], "dense", "{}: {r}", f.display());
        assert_eq!(r["solids"], "none", "{}: {r}", f.display());
        assert_eq!(r["sensor"], "basic", "{}: {r}", f.display());
        assert_eq!(doc["layout"], depthprior::scene::shape::SHAPE_LAYOUT);
    }
}

/// Issue 27's bad input: an inverted, zero or non-numeric synthetic range is refused before
/// anything is rendered, with the flag and the rule named; a one-point range is a fixed value.
#[test]
fn synthetic_ranges_are_checked() {
    let tmp = tempfile::tempdir().unwrap();
    for (flag, bad) in [
        ("--fx-range", "500,400"),
        ("--fx-range", "0,100"),
        ("--distance-range", "2,1"),
        ("--pitch-range", "80,20"),
        ("--pitch-range", "x,20"),
    ] {
        let out = depthprior(
            tmp.path(),
            &[
                "synth",
                "--tabletop",
                "dense",
                "--frames",
                "1",
                "--out",
                "ds",
                flag,
                bad,
            ],
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{flag} {bad}");
        assert!(
            err.contains(flag) && err.contains(bad),
            "{flag} {bad}: {err}"
        );
        assert!(
            !tmp.path().join("ds").exists(),
            "{flag} {bad}: wrote a dataset"
        );
    }
}
