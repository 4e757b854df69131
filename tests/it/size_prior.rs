//! A caller's own size prior, per class and per call: in the facade (`DetectParams::
//! size_priors`) and through the server's `size_prior` parameter, with its checks.

use std::path::PathBuf;

use axum::http::StatusCode;
use depthprior::detect::{detect, DetectParams, SearchMode};
use depthprior::model::Registry;
use depthprior::prior::{SizeDimension, SizePrior};
use depthprior::raster::{Frame, Gray};
use depthprior::server::{ServerConfig, StateBuilder};
use depthprior::synth::{generate, SynthConfig};

use super::server::{call, mp_request, multipart, test_config};

fn fixture_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/models")
}

/// The README's example frame (`synth --seed 13`) and the fixture model that fires on it.
fn frame_and_registry() -> (Frame, Registry) {
    let cfg = SynthConfig {
        seed: 13,
        ..SynthConfig::default()
    };
    let s = &generate(&cfg, 1)[0];
    let frame = Frame::new(Gray::from_rgb(&s.rgb), Some(s.depth.clone()), cfg.camera).unwrap();
    let reg = Registry::load_paths(&[fixture_dir()]).unwrap();
    (frame, reg)
}

fn windows() -> DetectParams {
    DetectParams {
        search: SearchMode::Windows,
        ..DetectParams::default()
    }
}

#[test]
fn the_models_own_prior_given_back_changes_nothing_and_a_wrong_one_removes_its_windows() {
    let (frame, reg) = frame_and_registry();
    let class = reg.models[0].class.clone();
    let own = reg.models[0]
        .size_prior
        .expect("the fixture has a size prior");
    let base = detect(&reg, &[], &frame, &windows()).unwrap().detections;
    assert!(!base.is_empty());
    let same = detect(
        &reg,
        &[],
        &frame,
        &DetectParams {
            size_priors: [(class.clone(), own)].into(),
            ..windows()
        },
    )
    .unwrap()
    .detections;
    assert_eq!(base, same);
    // A 5 m object: every window with depth lies many σ away and is never scored; only
    // windows without usable depth (neutral prior) could remain.
    let huge = SizePrior {
        dimension: SizeDimension::Height,
        mu_m: 5.0,
        sigma_m: 0.2,
    };
    let out = detect(
        &reg,
        &[],
        &frame,
        &DetectParams {
            size_priors: [(class.clone(), huge)].into(),
            ..windows()
        },
    )
    .unwrap()
    .detections;
    assert!(out.len() < base.len(), "{} vs {}", out.len(), base.len());
    for d in &out {
        assert!(d.depth_valid_fraction < 0.1, "{d:?} kept with depth");
    }
    // A prior for a class no model detects is ignored by the facade (the server refuses it).
    let other = detect(
        &reg,
        &[],
        &frame,
        &DetectParams {
            size_priors: [("no-such-class".to_string(), huge)].into(),
            ..windows()
        },
    )
    .unwrap()
    .detections;
    assert_eq!(base, other);
}

#[tokio::test]
async fn the_server_takes_size_prior_as_json_or_form_text_and_names_bad_fields() {
    let state = StateBuilder::new(ServerConfig {
        models: vec![fixture_dir()],
        max_pixels: 400_000,
        max_body_bytes: 4 << 20,
        ..test_config()
    })
    .build()
    .unwrap();
    state.warm_up().await.unwrap();
    let class = state.registry().models[0].class.clone();
    let cfg = SynthConfig {
        seed: 13,
        ..SynthConfig::default()
    };
    let s = &generate(&cfg, 1)[0];
    let mut rgb = Vec::new();
    image::DynamicImage::ImageRgb8(s.rgb.clone())
        .write_to(&mut std::io::Cursor::new(&mut rgb), image::ImageFormat::Png)
        .unwrap();
    let mm = image::ImageBuffer::from_fn(s.depth.width as u32, s.depth.height as u32, |x, y| {
        let z = s.depth.data[y as usize * s.depth.width + x as usize];
        image::Luma([(z * 1000.0).round().clamp(0.0, 65535.0) as u16])
    });
    let mut depth = Vec::new();
    image::DynamicImage::ImageLuma16(mm)
        .write_to(
            &mut std::io::Cursor::new(&mut depth),
            image::ImageFormat::Png,
        )
        .unwrap();
    let send = |prior: Option<String>| {
        let mut parts: Vec<(&str, Option<&str>, Vec<u8>)> = vec![
            ("image", Some("rgb.png"), rgb.clone()),
            ("depth", Some("depth.png"), depth.clone()),
            ("search", None, b"windows".to_vec()),
        ];
        if let Some(p) = prior {
            parts.push(("size_prior", None, p.into_bytes()));
        }
        let refs: Vec<(&str, Option<&str>, &[u8])> = parts
            .iter()
            .map(|(k, f, v)| (*k, *f, v.as_slice()))
            .collect();
        mp_request("/v1/detect", multipart(&refs))
    };
    let n = |v: &serde_json::Value| v["detections"].as_array().unwrap().len();
    let base = call(&state, send(None)).await;
    assert_eq!(base.status, StatusCode::OK);
    let base_n = n(&base.json());
    assert!(base_n > 0);
    let huge = call(
        &state,
        send(Some(format!(
            "{{\"{class}\": {{\"min_m\": 4.8, \"max_m\": 5.2}}}}"
        ))),
    )
    .await;
    assert_eq!(
        huge.status,
        StatusCode::OK,
        "{}",
        String::from_utf8_lossy(&huge.body)
    );
    assert!(n(&huge.json()) < base_n);
    for (text, field) in [
        (
            format!("{{\"{class}\": {{\"mean_m\": 0.1}}}}"),
            format!("size_prior.{class}"),
        ),
        (
            format!("{{\"{class}\": {{\"mean_m\": 0.1, \"sd_m\": -1}}}}"),
            format!("size_prior.{class}.sd_m"),
        ),
        (
            format!("{{\"{class}\": {{\"min_m\": 0.3, \"max_m\": 0.2}}}}"),
            format!("size_prior.{class}.max_m"),
        ),
        (
            format!("{{\"{class}\": {{\"mean_m\": 1e9, \"sd_m\": 1}}}}"),
            format!("size_prior.{class}.mean_m"),
        ),
        // Issue 27's bad input: a size prior of 0 and one of 100 m.
        (
            format!("{{\"{class}\": {{\"mean_m\": 0, \"sd_m\": 0.02}}}}"),
            format!("size_prior.{class}.mean_m"),
        ),
        (
            format!("{{\"{class}\": {{\"min_m\": 0.1, \"max_m\": 100}}}}"),
            format!("size_prior.{class}.max_m"),
        ),
        (
            "{\"no-such-class\": {\"mean_m\": 0.1, \"sd_m\": 0.02}}".to_string(),
            "size_prior.no-such-class".to_string(),
        ),
        ("not json".to_string(), "size_prior".to_string()),
    ] {
        let r = call(&state, send(Some(text.clone()))).await;
        let body = String::from_utf8_lossy(&r.body).to_string();
        assert!(r.status.is_client_error(), "{text}: {} {body}", r.status);
        assert!(body.contains(&field), "{text}: {body}");
    }
}
