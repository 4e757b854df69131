//! `eval --group-by`, `--splits-out` and `--detections-out` through the real binary, on a
//! small synthetic dataset whose frames are given a `subset` field by hand.

use std::path::Path;
use std::process::Command;

use serde_json::Value;

fn depthprior(args: &[&str], dir: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_depthprior"))
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap()
}

fn read_json(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// Four synthetic frames, `subset` a, b, a, b.
fn grouped_dataset(dir: &Path) -> Vec<(String, String)> {
    let out = depthprior(
        &["synth", "--out", "ds", "--frames", "4", "--seed", "5"],
        dir,
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let p = dir.join("ds/annotations.json");
    let mut coco = read_json(&p);
    let mut names = Vec::new();
    for (i, im) in coco["images"]
        .as_array_mut()
        .unwrap()
        .iter_mut()
        .enumerate()
    {
        let g = ["a", "b"][i % 2];
        im["subset"] = Value::from(g);
        names.push((im["file_name"].as_str().unwrap().to_string(), g.to_string()));
    }
    std::fs::write(&p, serde_json::to_string(&coco).unwrap()).unwrap();
    names
}

#[test]
fn group_by_tests_each_group_once_and_writes_splits_and_detections() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let frames = grouped_dataset(dir);
    let out = depthprior(
        &[
            "eval",
            "--dataset",
            "ds",
            "--group-by",
            "subset",
            "--search",
            "regions",
            "--views",
            "2",
            "--splits-out",
            "splits.json",
            "--detections-out",
            "dets.json",
            "--out",
            "report.json",
        ],
        dir,
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("per group (prior)"), "{stdout}");

    // The splits: one per group, in value order, each group's frames exactly its test set.
    let splits = read_json(&dir.join("splits.json"));
    let splits = splits.as_array().unwrap();
    assert_eq!(splits.len(), 2);
    let strs = |v: &Value| -> Vec<String> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|s| s.as_str().unwrap().to_string())
            .collect()
    };
    for (s, g) in splits.iter().zip(["a", "b"]) {
        assert_eq!(s["name"], g);
        let want: Vec<String> = frames
            .iter()
            .filter(|(_, x)| x == g)
            .map(|(f, _)| f.clone())
            .collect();
        let (train, test) = (strs(&s["train"]), strs(&s["test"]));
        let mut test_sorted = test.clone();
        test_sorted.sort();
        let mut want_sorted = want.clone();
        want_sorted.sort();
        assert_eq!(test_sorted, want_sorted, "group {g}");
        assert_eq!(train.len() + test.len(), frames.len());
        assert!(train.iter().all(|f| !test.contains(f)));
    }

    // The detections: every frame once, tagged with the split that tested it; the run's AP
    // table equals the report's.
    let dets = read_json(&dir.join("dets.json"));
    let run = &dets["runs"][0];
    let tested = run["frames"].as_array().unwrap();
    assert_eq!(tested.len(), frames.len());
    for f in tested {
        let name = f["file_name"].as_str().unwrap();
        let g = &frames.iter().find(|(n, _)| n == name).unwrap().1;
        assert_eq!(f["split"], g.as_str());
        for d in f["detections"].as_array().unwrap() {
            assert_eq!(d["bbox"].as_array().unwrap().len(), 4);
            // Cross-fitted calibrated scores: probabilities.
            let score = d["score"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&score), "{score}");
        }
    }
    let report = read_json(&dir.join("report.json"));
    assert_eq!(run["classes"], report["classes"]);
    assert_eq!(run["mean_ap"], report["mean_ap"]);
    assert_eq!(report["group_by"], "subset");
    assert_eq!(report["splits"].as_array().unwrap().len(), 2);
}

#[test]
fn a_frame_without_the_group_field_is_an_error_naming_it() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    grouped_dataset(dir);
    let p = dir.join("ds/annotations.json");
    let mut coco = read_json(&p);
    let im = &mut coco["images"][1];
    let name = im["file_name"].as_str().unwrap().to_string();
    im.as_object_mut().unwrap().remove("subset");
    std::fs::write(&p, serde_json::to_string(&coco).unwrap()).unwrap();
    let out = depthprior(&["eval", "--dataset", "ds", "--group-by", "subset"], dir);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("`subset`") && err.contains(&name), "{err}");
}
