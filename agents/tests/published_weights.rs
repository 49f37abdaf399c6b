//! Parity with the paper's published PyTorch models: the published weights
//! (`../shared/reference/weights/*.pth`) loaded into our candle models give
//! the outputs recorded in `../shared/reference/reference_model_parity.json`.

use agents::models::predict::{predict, Case};
use agents::models::{Model, ModelKind};

fn max_diff(a: &[f32], b: &serde_json::Value) -> f64 {
    let b: Vec<f64> = serde_json::from_value(b.clone()).unwrap();
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(&b)
        .map(|(x, y)| (*x as f64 - y).abs())
        .fold(0.0, f64::max)
}

fn check(kind: ModelKind, key: &str, weights: &str) {
    let Some(dir) = testkit::shared("reference/reference_model_parity.json")
        .map(|f| f.parent().unwrap().to_path_buf())
    else {
        return;
    };
    let cases: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("reference_model_parity.json")).unwrap(),
    )
    .unwrap();
    let model = Model::load(&dir.join("weights").join(weights), Some(kind)).unwrap();
    let prior = Model::load(
        &dir.join("weights/np_prior_weights.pth"),
        Some(ModelKind::Prior),
    )
    .unwrap();
    let mut worst: f64 = 0.0;
    let all = cases[key].as_array().unwrap();
    assert!(!all.is_empty(), "{key}: no cases in the fixture");
    let mut compared = 0;
    for (i, c) in all.iter().enumerate() {
        let case: Case = serde_json::from_value(c.clone()).unwrap();
        let p = predict(&model, None, &case).unwrap();
        let mut d = Vec::new();
        if kind.is_np() {
            d.push(("y_mu", max_diff(p.y_mu.as_ref().unwrap(), &c["y_mu"])));
            d.push((
                "y_sigma",
                max_diff(p.y_sigma.as_ref().unwrap(), &c["y_sigma"]),
            ));
            d.push(("z_mu", max_diff(p.z_mu.as_ref().unwrap(), &c["z_mu"])));
            d.push((
                "z_sigma",
                max_diff(p.z_sigma.as_ref().unwrap(), &c["z_sigma"]),
            ));
        } else {
            d.push(("mu", max_diff(p.mu.as_ref().unwrap(), &c["mu"])));
            d.push(("std", max_diff(p.std.as_ref().unwrap(), &c["std"])));
        }
        if kind == ModelKind::Pinp {
            // The same case through the learned prior instead of pred_control.
            let via_prior = Case {
                pred_control: None,
                ..case.clone()
            };
            let q = predict(&model, Some(&prior), &via_prior).unwrap();
            d.push((
                "prior_output",
                max_diff(q.prior_output.as_ref().unwrap(), &c["prior_output"]),
            ));
            d.push((
                "y_mu via prior",
                max_diff(q.y_mu.as_ref().unwrap(), &c["y_mu"]),
            ));
        }
        assert_eq!(
            d.len(),
            match kind {
                ModelKind::Pinp => 6,
                ModelKind::Attnp => 4,
                _ => 2,
            },
            "{key} case {i}: outputs compared"
        );
        for (name, v) in d {
            assert!(v < 1e-5, "{key} case {i}: {name} differs by {v:e}");
            worst = worst.max(v);
        }
        compared += 1;
    }
    assert_eq!(compared, all.len());
    println!(
        "{key}: worst |diff| {worst:.2e} over {} cases",
        cases[key].as_array().unwrap().len()
    );
}

#[test]
fn published_pinp_matches() {
    check(ModelKind::Pinp, "pinp", "pinp_model_weights.pth");
}

#[test]
fn published_attnp_matches() {
    check(ModelKind::Attnp, "attnp", "attnp_model_weights.pth");
}

#[test]
fn published_resmlp_matches() {
    check(ModelKind::Resmlp, "resmlp", "mlp_model_weights.pth");
}

#[test]
fn safetensors_round_trip_keeps_the_outputs() {
    let Some(dir) = testkit::shared("reference/reference_model_parity.json")
        .map(|f| f.parent().unwrap().to_path_buf())
    else {
        return;
    };
    let m = Model::load(
        &dir.join("weights/pinp_model_weights.pth"),
        Some(ModelKind::Pinp),
    )
    .unwrap();
    let tmp = std::env::temp_dir().join(format!("paddock-rt-{}.safetensors", std::process::id()));
    m.save(&tmp).unwrap();
    let back = Model::load(&tmp, None).unwrap();
    std::fs::remove_file(&tmp).ok();
    assert_eq!(back.config, m.config);
    let case = Case {
        context_x: Some(vec![0.5; 258]),
        context_y: Some(vec![0.1]),
        target_x: Some(vec![vec![0.5; 258], vec![0.4; 258]]),
        pred_control: Some(vec![0.1, 0.2]),
        ..Default::default()
    };
    let a = predict(&m, None, &case).unwrap();
    let b = predict(&back, None, &case).unwrap();
    assert_eq!(a.y_mu, b.y_mu);
    assert_eq!(a.y_sigma, b.y_sigma);
    // The wrong kind is refused with a message naming both.
    let e = Model::load(
        &dir.join("weights/mlp_model_weights.pth"),
        Some(ModelKind::Pinp),
    )
    .err()
    .unwrap();
    assert!(format!("{e:#}").contains("missing"), "{e:#}");
}

/// The agents' batch-1 plans give the published outputs too.
#[test]
fn fast_plans_match_the_published_outputs() {
    use agents::models::fast::{FastNp, FastPrior, FastResMlp};
    use agents::models::Net;
    let Some(dir) = testkit::shared("reference/reference_model_parity.json")
        .map(|f| f.parent().unwrap().to_path_buf())
    else {
        return;
    };
    let cases: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("reference_model_parity.json")).unwrap(),
    )
    .unwrap();
    let f = |v: &serde_json::Value| -> Vec<f32> { serde_json::from_value(v.clone()).unwrap() };
    let mut worst: f64 = 0.0;
    let mut compared = 0usize;
    let mut diff = |a: f32, b: f32, what: &str| {
        let d = (a as f64 - b as f64).abs();
        assert!(d < 1e-5, "{what}: {a} vs {b}");
        worst = worst.max(d);
        compared += 1;
    };
    let mut expected = 0usize;
    let mut prepared_worst: f64 = 0.0;
    let prior = Model::load(
        &dir.join("weights/np_prior_weights.pth"),
        Some(ModelKind::Prior),
    )
    .unwrap();
    let Net::Prior(p) = &prior.net else {
        unreachable!()
    };
    let mut fast_prior = FastPrior::from(p).unwrap();
    for (kind, key, file) in [
        (ModelKind::Pinp, "pinp", "pinp_model_weights.pth"),
        (ModelKind::Attnp, "attnp", "attnp_model_weights.pth"),
    ] {
        let m = Model::load(&dir.join("weights").join(file), Some(kind)).unwrap();
        let Net::Np(np) = &m.net else { unreachable!() };
        let mut plan = FastNp::from(np).unwrap();
        let all = cases[key].as_array().unwrap();
        assert!(!all.is_empty(), "{key}: no cases in the fixture");
        for c in all {
            let (cx, cy) = (f(&c["context_x"]), f(&c["context_y"])[0]);
            let tx: Vec<Vec<f32>> = serde_json::from_value(c["target_x"].clone()).unwrap();
            let pc = f(&c["pred_control"]);
            let (y_mu, y_sigma, z_mu) = (f(&c["y_mu"]), f(&c["y_sigma"]), f(&c["z_mu"]));
            let lat = plan.prior(&cx, cy, true);
            assert_eq!((lat.mu.len(), z_mu.len()), (128, 128), "{key}: z_mu length");
            for (a, b) in lat.mu.iter().zip(&z_mu) {
                diff(*a, *b, "z_mu");
            }
            expected += 128 + 4 + usize::from(kind == ModelKind::Pinp);
            for t in 0..2 {
                let (mu, sigma) = plan.decode(cy, &tx[t], pc[t], None);
                diff(mu, y_mu[t], &format!("{key} y_mu[{t}]"));
                diff(sigma, y_sigma[t], &format!("{key} y_sigma[{t}]"));
            }
            // The agents' path: the context prepared once, then each target:
            // the same outputs as the whole decode to 1e-6.
            plan.prepare(&cx, cy, true);
            for t in 0..2 {
                let (mu, sigma) = plan.decode(cy, &tx[t], pc[t], None);
                let (pmu, psigma) = plan.decode_prepared(&tx[t], pc[t], None);
                for (a, b, what) in [(pmu, mu, "y_mu"), (psigma, sigma, "y_sigma")] {
                    let d = (a as f64 - b as f64).abs();
                    assert!(d < 1e-6, "{key} prepared {what}[{t}]: {a} vs {b}");
                    prepared_worst = prepared_worst.max(d);
                }
            }
            if kind == ModelKind::Pinp {
                let pi: Vec<f32> = f(&c["prior_input"]);
                let g = fast_prior.predict(&[pi[0], pi[1], pi[2], pi[3]]);
                diff(g, f(&c["prior_output"])[0], "prior_output");
            }
        }
    }
    let m = Model::load(
        &dir.join("weights/mlp_model_weights.pth"),
        Some(ModelKind::Resmlp),
    )
    .unwrap();
    let Net::ResMlp(r) = &m.net else {
        unreachable!()
    };
    let mut plan = FastResMlp::from(r).unwrap();
    let all = cases["resmlp"].as_array().unwrap();
    assert!(!all.is_empty(), "resmlp: no cases in the fixture");
    for c in all {
        let (mu, std) = plan.predict(&f(&c["x"]));
        diff(mu, f(&c["mu"])[0], "resmlp mu");
        diff(std, f(&c["std"])[0], "resmlp std");
        expected += 2;
    }
    assert_eq!(compared, expected, "every output compared");
    println!("fast plans: worst |diff| {worst:.2e} over {compared} outputs; prepared against whole decode: {prepared_worst:.2e}");
}
