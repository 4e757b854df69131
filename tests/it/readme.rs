//! The README's commands, run as a newcomer would paste them: every `curl` command of its
//! ```` ```sh ```` blocks against live servers started in-process with the models its `serve`
//! commands name, after the commands that make the files they send (`synth`, and `detect`
//! for good measure) have run with the built binary. Each answer must be the right kind (JSON
//! with `success: true`, or a PNG where the command writes one) and honour the thresholds
//! the command asks for, so a renamed field or a stale example fails here.
//!
//! The commands run from a scratch copy of the repository root (symlinks to its entries), so
//! `example/` is written there and `../shared/data/...` resolves as it does beside the real
//! checkout. A command that sends a file under `../shared/` when the data set is absent is
//! skipped with a message; without a `curl` binary the whole test is skipped.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use depthprior::server::{ServerConfig, StateBuilder};
use serde_json::Value;

use crate::server::{spawn_server, stop_server};

fn manifest() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The commands of every ```` ```sh ```` block, in order: comment and blank lines dropped,
/// lines ending in `\` joined with the next.
pub(crate) fn sh_commands(md: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut in_sh = false;
    let mut cur = String::new();
    for line in md.lines() {
        let t = line.trim();
        if !in_sh {
            in_sh = t == "```sh";
            continue;
        }
        if t.starts_with("```") {
            in_sh = false;
            assert!(cur.is_empty(), "README: a ```sh block ends inside `{cur}`");
            continue;
        }
        if cur.is_empty() && (t.is_empty() || t.starts_with('#')) {
            continue;
        }
        match t.strip_suffix('\\') {
            Some(head) => {
                cur.push_str(head.trim_end());
                cur.push(' ');
            }
            None => {
                cur.push_str(t);
                out.push(std::mem::take(&mut cur));
            }
        }
    }
    out
}

/// The value after `flag` among whitespace-separated `tokens`.
fn flag<'a>(tokens: &[&'a str], flag: &str) -> Option<&'a str> {
    tokens
        .iter()
        .position(|t| *t == flag)
        .and_then(|i| tokens.get(i + 1).copied())
}

/// A README `serve` command: its models and its address.
struct Serve {
    models: Vec<PathBuf>,
    addr: String,
}

const BIN_PREFIX: &str = "cargo run --release -- ";

fn parse_serve(cmd: &str) -> Option<Serve> {
    let rest = cmd.strip_prefix(BIN_PREFIX)?;
    let tokens: Vec<&str> = rest.split_whitespace().collect();
    if tokens.first() != Some(&"serve") {
        return None;
    }
    let models = flag(&tokens, "--models")
        .unwrap_or("models")
        .split(',')
        .map(|m| manifest().join(m))
        .collect();
    let addr = flag(&tokens, "--addr")
        .unwrap_or("127.0.0.1:8080")
        .to_string();
    Some(Serve { models, addr })
}

/// Run `cmd` (through `sh -c`, in `dir`) for at most `bound`; `(exit code, stdout, stderr)`.
fn run_bounded(mut cmd: Command, bound: Duration) -> (Option<i32>, Vec<u8>, String) {
    let mut child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    let mut stdout = child.stdout.take().expect("piped");
    let mut stderr = child.stderr.take().expect("piped");
    let out = std::thread::spawn(move || {
        let mut v = Vec::new();
        std::io::Read::read_to_end(&mut stdout, &mut v).ok();
        v
    });
    let err = std::thread::spawn(move || {
        let mut v = Vec::new();
        std::io::Read::read_to_end(&mut stderr, &mut v).ok();
        v
    });
    let t = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if t.elapsed() > bound {
            let _ = child.kill();
            let _ = child.wait();
            panic!("hang: the command ran longer than {bound:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let out = out.join().expect("reader");
    let err = String::from_utf8_lossy(&err.join().expect("reader")).into_owned();
    (status.code(), out, err)
}

/// A scratch repository root: a symlink to each entry of the real one (but `example/`, which
/// the README's commands make), and `../shared` pointing at the real `../shared` if present.
fn scratch_root(tmp: &Path) -> PathBuf {
    let repo = tmp.join("repo");
    std::fs::create_dir(&repo).unwrap();
    for e in std::fs::read_dir(manifest()).unwrap() {
        let e = e.unwrap();
        if e.file_name() == "example" {
            continue;
        }
        std::os::unix::fs::symlink(e.path(), repo.join(e.file_name())).unwrap();
    }
    let shared = manifest().join("../shared");
    if shared.exists() {
        std::os::unix::fs::symlink(shared.canonicalize().unwrap(), tmp.join("shared")).unwrap();
    }
    repo
}

/// `-F name=value` fields of a curl command (whitespace-split; values without spaces).
fn form_fields<'a>(tokens: &[&'a str]) -> BTreeMap<&'a str, &'a str> {
    tokens
        .windows(2)
        .filter(|w| w[0] == "-F")
        .filter_map(|w| w[1].trim_matches('\'').split_once('='))
        .collect()
}

/// The form fields the API documents: the parameters and the parts of both detection routes,
/// from the generated OpenAPI document. The DeepStack routes ignore unknown fields (as
/// DeepStack does), so a misspelt field there would otherwise go unnoticed.
fn documented_fields() -> Vec<String> {
    let doc: Value = serde_json::from_str(&depthprior::server::openapi_string()).unwrap();
    let schemas = &doc["components"]["schemas"];
    ["ParamsDto", "DetectMultipart", "DeepStackMultipart"]
        .iter()
        .flat_map(|k| {
            schemas[k]["properties"]
                .as_object()
                .unwrap_or_else(|| panic!("OpenAPI: no {k}"))
                .keys()
                .cloned()
                .collect::<Vec<_>>()
        })
        .collect()
}

/// Check one JSON answer against the command that asked for it.
fn check_json(cmd: &str, fields: &BTreeMap<&str, &str>, body: &[u8]) {
    let v: Value = serde_json::from_slice(body).unwrap_or_else(|e| {
        panic!(
            "`{cmd}`: the answer is not JSON ({e}): {}",
            String::from_utf8_lossy(body)
        )
    });
    assert_eq!(v["success"], true, "`{cmd}`: {v}");
    // Our route lists `detections` with `score`; the DeepStack routes `predictions` with
    // `confidence`. Every README example is meant to show detections.
    let (list, key) = if v["detections"].is_array() {
        (&v["detections"], "score")
    } else {
        (&v["predictions"], "confidence")
    };
    let list = list
        .as_array()
        .unwrap_or_else(|| panic!("`{cmd}`: no detections list: {v}"));
    assert!(!list.is_empty(), "`{cmd}`: the example finds nothing: {v}");
    for name in ["min_score", "min_confidence"] {
        if let Some(t) = fields.get(name) {
            let t: f64 = t.parse().unwrap();
            for d in list {
                let s = d[key].as_f64().unwrap();
                assert!(
                    s >= t,
                    "`{cmd}`: {key} {s} below the {name} {t} it asked for"
                );
            }
        }
    }
    if let Some(n) = fields.get("max_detections") {
        let n: usize = n.parse().unwrap();
        assert!(list.len() <= n, "`{cmd}`: {} detections > {n}", list.len());
    }
}

#[test]
fn readme_curl_examples_work_against_a_live_server() {
    if Command::new("curl").arg("--version").output().is_err() {
        eprintln!("SKIP: no `curl` on PATH; the README's curl examples were not run");
        return;
    }
    let md = std::fs::read_to_string(manifest().join("README.md")).unwrap();
    let cmds = sh_commands(&md);
    // The test command `.ci/run` runs (it must be the README's).
    let ci = std::fs::read_to_string(manifest().join(".ci/run")).unwrap();
    let test_cmd = ci
        .lines()
        .find(|l| l.trim_start().starts_with("cargo test"))
        .expect(".ci/run runs cargo test")
        .trim()
        .to_string();
    assert!(
        cmds.contains(&test_cmd),
        "README: the test command `{test_cmd}` of .ci/run is gone"
    );
    let serves: Vec<Serve> = cmds.iter().filter_map(|c| parse_serve(c)).collect();
    assert!(!serves.is_empty(), "README: no `serve` command");
    let curls: Vec<&String> = cmds.iter().filter(|c| c.starts_with("curl ")).collect();
    assert!(curls.len() >= 3, "README: {} curl commands", curls.len());

    let tmp = tempfile::tempdir().unwrap();
    let repo = scratch_root(tmp.path());
    let data_present = manifest().join("../shared/data/mosd-learn").exists();

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let servers: Vec<_> = rt.block_on(async {
        let mut v = Vec::new();
        for s in &serves {
            let cfg = ServerConfig {
                models: s.models.clone(),
                workers: 2,
                max_inflight: 2,
                // Real detection in a test build on a loaded machine: no deadline trouble.
                request_timeout: Duration::from_secs(300),
                max_request_timeout: Duration::from_secs(600),
                queue_wait: Duration::from_secs(300),
                ..ServerConfig::default()
            };
            let state = StateBuilder::new(cfg)
                .build()
                .unwrap_or_else(|e| panic!("serve --models {:?}: {e}", s.models));
            let (addr, stop, h) = spawn_server(state).await;
            v.push((s.addr.clone(), addr, stop, h));
        }
        v
    });

    let known = documented_fields();
    let bin = env!("CARGO_BIN_EXE_depthprior");
    let (mut ran, mut skipped) = (0, Vec::new());
    for cmd in &cmds {
        if parse_serve(cmd).is_some() || *cmd == test_cmd {
            continue;
        }
        if let Some(rest) = cmd.strip_prefix(BIN_PREFIX) {
            if rest.contains("../shared/") && !data_present {
                eprintln!("SKIP: `{cmd}` (../shared/data/mosd-learn is absent)");
                continue;
            }
            // The files the curl commands send: `synth` (and `detect`) with the built binary.
            assert!(!rest.contains(['\'', '"', '$']), "`{cmd}`: quoting");
            let mut c = Command::new(bin);
            c.args(rest.split_whitespace()).current_dir(&repo);
            let (code, out, err) = run_bounded(c, Duration::from_secs(600));
            assert_eq!(code, Some(0), "`{cmd}` failed: {err}");
            if rest.starts_with("detect ") {
                let v: Value = serde_json::from_slice(&out).expect("detect prints JSON");
                assert!(v["detections"].is_array(), "`{cmd}`: {v}");
            }
            continue;
        }
        if !cmd.starts_with("curl ") {
            skipped.push(cmd.clone());
            continue;
        }
        let tokens: Vec<&str> = cmd.split_whitespace().collect();
        // Files it sends that live in the data set beside the checkout.
        let needs_data = tokens
            .iter()
            .filter_map(|t| t.split_once("=@").map(|(_, p)| p))
            .any(|p| p.starts_with("../shared/"));
        if needs_data && !data_present {
            eprintln!("SKIP: `{cmd}` (../shared/data/mosd-learn is absent)");
            continue;
        }
        // Point it at the matching in-process server.
        let mut rewritten = cmd.clone();
        let mut hits = 0;
        for (readme_addr, addr, _, _) in &servers {
            if rewritten.contains(readme_addr.as_str()) {
                rewritten = rewritten.replace(readme_addr.as_str(), &addr.to_string());
                hits += 1;
            }
        }
        assert_eq!(
            hits,
            1,
            "`{cmd}` targets no README server (serving: {:?})",
            servers.iter().map(|s| &s.0).collect::<Vec<_>>()
        );
        let out_file = flag(&tokens, "-o")
            .or_else(|| flag(&tokens, "--output"))
            .map(|p| repo.join(p));
        if let Some(f) = &out_file {
            let _ = std::fs::remove_file(f);
        }
        let fields = form_fields(&tokens);
        for f in fields.keys() {
            assert!(
                known.iter().any(|k| k == f),
                "`{cmd}`: `{f}` is not a documented field ({known:?})"
            );
        }
        let mut c = Command::new("sh");
        c.arg("-c").arg(&rewritten).current_dir(&repo);
        let (code, stdout, err) = run_bounded(c, Duration::from_secs(600));
        assert_eq!(code, Some(0), "`{cmd}`: curl failed: {err}");
        match &out_file {
            Some(f) => {
                let bytes = std::fs::read(f).unwrap_or_else(|e| panic!("`{cmd}`: {e}"));
                assert!(
                    bytes.starts_with(b"\x89PNG\r\n\x1a\n"),
                    "`{cmd}`: {} is not a PNG: {}",
                    f.display(),
                    String::from_utf8_lossy(&bytes[..bytes.len().min(300)])
                );
            }
            // A reload answers with the models now loaded.
            None if cmd.contains("/v1/models/reload") => {
                let v: Value = serde_json::from_slice(&stdout)
                    .unwrap_or_else(|e| panic!("`{cmd}`: not JSON ({e})"));
                assert!(v["models"].is_array(), "`{cmd}`: {v}");
            }
            None => check_json(cmd, &fields, &stdout),
        }
        ran += 1;
    }
    eprintln!(
        "README: {ran} curl commands answered; not run here: {:?}",
        skipped
    );
    assert!(ran >= 3, "only {ran} README curl commands ran");
    rt.block_on(async {
        for (_, _, stop, h) in servers {
            stop_server(stop, h).await;
        }
    });
}

#[test]
fn sh_commands_join_continuations_and_drop_comments() {
    let md = "text\n```sh\n# comment\ncurl -s \\\n     -F a=1 \\\n     http://x\n\ncargo test\n```\n```json\n{}\n```\n";
    assert_eq!(
        sh_commands(md),
        vec![
            "curl -s -F a=1 http://x".to_string(),
            "cargo test".to_string()
        ]
    );
}
