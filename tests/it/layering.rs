//! The layering rule of ARCHITECTURE.md, checked on the source text: a module imports only
//! the layers below it (and a family never another family). Every `crate::<module>` path in a
//! layer's files counts, doc comments included, so an upward reference cannot hide in a doc
//! link or a test.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The layers, lowest first. A module may name modules of a lower layer; within a layer only
/// the ones listed in [`SAME_LAYER_OK`]. Any module not listed here (`dataset`, `draw`, `eval`,
/// `synth`, `engine`, the doors `server` and `ros2`, the CLI) is above all of them.
const LAYERS: &[&[&str]] = &[
    &["geometry"],
    &["raster"],
    &["scene"],
    &["prior"],
    &["window"],
    &["chamfer", "boost", "shape", "onnx"],
    &["model"],
    &["detect"],
];

/// Same-layer imports that are allowed: none. `scene` sits below `prior` (the priors may read
/// the scene's planes; the scene never names a prior), and the families never import each
/// other.
const SAME_LAYER_OK: &[(&str, &str)] = &[];

fn rust_files(p: &Path, out: &mut Vec<PathBuf>) {
    if p.is_dir() {
        let mut entries: Vec<_> = std::fs::read_dir(p)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        entries.sort();
        for e in entries {
            rust_files(&e, out);
        }
    } else if p.extension().is_some_and(|x| x == "rs") {
        out.push(p.to_path_buf());
    }
}

/// The top-level modules a source text names through `crate::…`, grouped imports
/// (`crate::{a, b::c}`) included.
fn crate_modules(src: &str) -> BTreeSet<String> {
    let ident = |s: &str| -> String {
        s.trim_start()
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect()
    };
    let mut out = BTreeSet::new();
    for (i, _) in src.match_indices("crate::") {
        // `depthprior_crate::` or `mycrate::` are not this crate.
        let before = src[..i].chars().next_back();
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
            continue;
        }
        let rest = &src[i + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            // Top-level items of the group: split at commas outside nested braces.
            let mut depth = 0;
            let mut start = 0;
            for (k, c) in group.char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => {
                        out.insert(ident(&group[start..k]));
                        break;
                    }
                    '}' => depth -= 1,
                    ',' if depth == 0 => {
                        out.insert(ident(&group[start..k]));
                        start = k + 1;
                    }
                    _ => {}
                }
            }
        } else {
            out.insert(ident(rest));
        }
    }
    out.remove("");
    out
}

#[test]
fn lower_layers_never_import_higher_ones() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let rank = |m: &str| LAYERS.iter().position(|l| l.contains(&m));
    let mut violations = Vec::new();
    for (r, layer) in LAYERS.iter().enumerate() {
        for &module in *layer {
            let mut files = Vec::new();
            let dir = src.join(module);
            if dir.is_dir() {
                rust_files(&dir, &mut files);
            } else {
                rust_files(&src.join(format!("{module}.rs")), &mut files);
            }
            assert!(!files.is_empty(), "no source files for module `{module}`");
            for f in files {
                let text = std::fs::read_to_string(&f).unwrap();
                for used in crate_modules(&text) {
                    let ok = used == module
                        || match rank(&used) {
                            Some(u) if u < r => true,
                            Some(u) if u == r => SAME_LAYER_OK.contains(&(module, used.as_str())),
                            _ => false,
                        };
                    if !ok {
                        let f = f.strip_prefix(&src).unwrap().display().to_string();
                        violations.push(format!("src/{f} (`{module}`) names `crate::{used}`"));
                    }
                }
            }
        }
    }
    assert!(
        violations.is_empty(),
        "upward or sideways imports (see ARCHITECTURE.md, Layering):\n{}",
        violations.join("\n")
    );
}

/// The doors to the outside world. Each may import the core and [`SHARED_BY_DOORS`], never
/// another door; the shared modules import no door.
const DOORS: &[&str] = &["server", "ros2"];

/// What the doors share: the engine (registry, reload, worker pool).
const SHARED_BY_DOORS: &[&str] = &["engine"];

fn module_files(src: &Path, module: &str) -> Vec<PathBuf> {
    let mut files = Vec::new();
    let dir = src.join(module);
    if dir.is_dir() {
        rust_files(&dir, &mut files);
    } else {
        rust_files(&src.join(format!("{module}.rs")), &mut files);
    }
    files
}

#[test]
fn doors_never_import_each_other_and_the_engine_no_door() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut violations = Vec::new();
    for &module in DOORS.iter().chain(SHARED_BY_DOORS) {
        let files = module_files(&src, module);
        assert!(!files.is_empty(), "no source files for module `{module}`");
        for f in files {
            let text = std::fs::read_to_string(&f).unwrap();
            for used in crate_modules(&text) {
                if used != module && DOORS.contains(&used.as_str()) {
                    let f = f.strip_prefix(&src).unwrap().display().to_string();
                    violations.push(format!("src/{f} (`{module}`) names `crate::{used}`"));
                }
            }
        }
    }
    assert!(
        violations.is_empty(),
        "a door imports another door, or the engine imports a door (see ARCHITECTURE.md, Layering):\n{}",
        violations.join("\n")
    );
}

#[test]
fn the_checker_sees_grouped_and_nested_paths() {
    let m = crate_modules(
        "use crate::{detect::X, model};\nuse crate::raster::{a, b};\n/// [`crate::server`]\nmycrate::boost",
    );
    let want: BTreeSet<String> = ["detect", "model", "raster", "server"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    assert_eq!(m, want);
}
