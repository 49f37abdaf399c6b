//! `paddock reproduce [--out DIR] [--quick]`: the paper end to end on
//! built-in defaults.
//!
//! 1. FTG drives the built-in training tracks (`paddock collect`);
//! 2. AttNP, PI-AttNP and Res-MLP train on that data (`paddock train`,
//!    2000 steps, batch 100, Adam 1e-3), two at a time;
//! 3. a tournament on `paddock_grand`, which none of them trained on: time
//!    trials of FTG, PI-AttNP, PI-AttNP+CBF, AttNP and Res-MLP (5 laps each),
//!    the paper's published weights too when `../shared` has them, and a
//!    head-to-head field of the five;
//! 4. the report, with the paper's tables beside ours.
//!
//! The PI-AttNP trains with the `ftg` control prior, the one the published
//! training code feeds its decoder (see docs/learned.md). `--quick` runs
//! the same pipeline with fewer steps and laps.

use crate::collect::{self, CollectArgs};
use crate::tournament::{Entrant, Format, HeadToHead, TimeTrial, TournamentConfig};
use crate::train_cmd::{self, Summary, TrainArgs};
use anyhow::{Context, Result};
use clap::Args;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

pub const TRAIN_TRACKS: [&str; 3] = ["paddock_ring", "paddock_esses", "paddock_hairpins"];
pub const TEST_TRACK: &str = "paddock_grand";

#[derive(Args)]
pub struct ReproduceArgs {
    /// Output folder (default runs/<timestamp>-reproduce).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The same pipeline, smaller: 200 training steps, 1-lap races.
    #[arg(long)]
    pub quick: bool,
    /// Races at once (default: the cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    #[arg(long)]
    pub quiet: bool,
}

/// The published weights, when `../shared/reference/weights` is beside us.
fn published_weights() -> Option<PathBuf> {
    let candidates = [
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/reference/weights"),
        PathBuf::from("../shared/reference/weights"),
    ];
    candidates
        .into_iter()
        .find(|p| p.join("pinp_model_weights.pth").exists())
        .and_then(|p| p.canonicalize().ok())
}

fn params(pairs: &[(&str, toml::Value)]) -> toml::Table {
    pairs
        .iter()
        .map(|(k, v)| (k.to_string(), v.clone()))
        .collect()
}

fn path_value(p: &Path) -> toml::Value {
    toml::Value::String(p.display().to_string())
}

pub fn run(a: ReproduceArgs) -> Result<()> {
    let started = std::time::Instant::now();
    let out = a.out.clone().unwrap_or_else(|| {
        let mut d = crate::sim::default_run_dir();
        d.set_file_name(format!(
            "{}-reproduce",
            d.file_name().and_then(|s| s.to_str()).unwrap_or("run")
        ));
        d
    });
    std::fs::create_dir_all(&out).with_context(|| format!("{}: cannot create", out.display()))?;
    let out = out.canonicalize()?;
    let (laps_collect, steps, tt_laps, h2h_laps, rounds) = if a.quick {
        (1, 200, 1, 1, 1)
    } else {
        (2, 2000, 5, 2, 5)
    };
    let say = |m: &str| {
        if !a.quiet {
            eprintln!("[{:>6.1} s] {m}", started.elapsed().as_secs_f64());
        }
    };
    // 1. Data.
    say(&format!(
        "collecting FTG data on {}",
        TRAIN_TRACKS.join(", ")
    ));
    let data = out.join("data");
    let collected = collect::run(CollectArgs {
        tracks: TRAIN_TRACKS.iter().map(|s| s.to_string()).collect(),
        laps: laps_collect,
        out: data.clone(),
        cars: 1,
        seed: 0,
        time_limit: 600.0,
        quiet: true,
    })?;
    // 2. Training, two models at a time (each trains on one thread).
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    let models = [
        ("pinp", agents::models::ControlPrior::Ftg),
        ("attnp", agents::models::ControlPrior::MaxGapAngle),
        ("resmlp", agents::models::ControlPrior::MaxGapAngle),
    ];
    say(&format!(
        "training PI-AttNP, AttNP and Res-MLP, {steps} steps each"
    ));
    let jobs = a.jobs.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let train_args: Vec<TrainArgs> = models
        .iter()
        .map(|(m, prior)| TrainArgs {
            model: m.parse().expect("known kind"),
            data: vec![data.clone()],
            steps,
            batch: 100,
            lr: 1e-3,
            out: out.join("models").join(m),
            seed: 0,
            val_split: 0.1,
            eval_every: 50,
            preprocess: agents::preprocess::Preprocess::Paper,
            control_prior: *prior,
            prior_weights: None,
            init: None,
            scan_topic: "/scan".into(),
            odom_topic: "/ego_racecar/odom".into(),
            drive_topic: "/drive".into(),
            quiet: true,
        })
        .collect();
    let mut summaries: Vec<Option<Summary>> = vec![None; train_args.len()];
    for chunk in (0..train_args.len())
        .collect::<Vec<_>>()
        .chunks(jobs.clamp(1, 3))
    {
        let results: Vec<(usize, Result<Summary>)> = std::thread::scope(|sc| {
            let hs: Vec<_> = chunk
                .iter()
                .map(|&i| {
                    let ta = &train_args[i];
                    (i, sc.spawn(move || train_cmd::run(ta)))
                })
                .collect();
            hs.into_iter()
                .map(|(i, h)| {
                    (
                        i,
                        h.join()
                            .unwrap_or_else(|_| Err(anyhow::anyhow!("training panicked"))),
                    )
                })
                .collect()
        });
        for (i, r) in results {
            summaries[i] = Some(r.with_context(|| format!("training {}", models[i].0))?);
        }
    }
    let summaries: Vec<Summary> = summaries.into_iter().flatten().collect();
    if !a.quiet {
        train_cmd::print_summary(&summaries);
    }
    // 3. The tournament.
    let w = |m: &str| path_value(&out.join("models").join(m).join("weights.safetensors"));
    let entrant = |name: &str, agent: &str, p: toml::Table, trained: Option<&str>| Entrant {
        name: name.into(),
        agent: agent.into(),
        params: p,
        command: vec![],
        training: trained.map(|m| out.join("models").join(m)),
    };
    let cbf = ("cbf", toml::Value::Boolean(true));
    let mut entrants = vec![
        entrant("FTG", "ftg", Default::default(), None),
        entrant(
            "PI-AttNP",
            "pinp",
            params(&[("weights", w("pinp"))]),
            Some("pinp"),
        ),
        entrant(
            "PI-AttNP+CBF",
            "pinp",
            params(&[("weights", w("pinp")), cbf.clone()]),
            Some("pinp"),
        ),
        entrant(
            "AttNP",
            "attnp",
            params(&[("weights", w("attnp"))]),
            Some("attnp"),
        ),
        entrant(
            "Res-MLP",
            "resmlp",
            params(&[("weights", w("resmlp"))]),
            Some("resmlp"),
        ),
    ];
    let paper_entrants = entrants.len();
    if let Some(pw) = published_weights() {
        say("the paper's published weights are here: they race too");
        let pub_w = |f: &str| ("weights", path_value(&pw.join(f)));
        entrants.extend([
            entrant(
                "PI-AttNP+CBF (published)",
                "pinp",
                params(&[
                    pub_w("pinp_model_weights.pth"),
                    (
                        "prior_weights",
                        path_value(&pw.join("np_prior_weights.pth")),
                    ),
                    cbf,
                ]),
                None,
            ),
            entrant(
                "AttNP (published)",
                "attnp",
                params(&[pub_w("attnp_model_weights.pth")]),
                None,
            ),
            entrant(
                "Res-MLP (published)",
                "resmlp",
                params(&[pub_w("mlp_model_weights.pth")]),
                None,
            ),
        ]);
    }
    let cfg = TournamentConfig {
        name: if a.quick {
            "reproduce-quick".into()
        } else {
            "reproduce".into()
        },
        seed: 0,
        tracks: vec![TEST_TRACK.into()],
        entrants,
        time_trial: Some(TimeTrial { laps: tt_laps }),
        head_to_head: None,
        time_limit: 200.0 * tt_laps as f64,
        noise_std: None,
        start_timeout_s: 30.0,
    };
    cfg.validate()?;
    say(&format!(
        "time trials: {} entrants, {tt_laps} laps of {TEST_TRACK}",
        cfg.entrants.len()
    ));
    let tour_dir = out.clone(); // races land in out/races/, where the report reads the logs
    let (mut races, mut rows) = crate::tournament::run_races(&cfg, &tour_dir, jobs, a.quiet)?;
    // The head-to-head field: the paper's five entrants.
    let h2h = TournamentConfig {
        entrants: cfg.entrants[..paper_entrants].to_vec(),
        time_trial: None,
        head_to_head: Some(HeadToHead {
            laps: h2h_laps,
            format: Format::Field,
            rounds,
        }),
        time_limit: 200.0 * h2h_laps as f64,
        ..cfg.clone()
    };
    say(&format!(
        "head-to-head: a field of {paper_entrants}, {rounds} round(s) of {h2h_laps} lap(s)"
    ));
    let (r2, rows2) = crate::tournament::run_races(&h2h, &tour_dir, jobs, a.quiet)?;
    races.extend(r2);
    rows.extend(rows2);
    let full = TournamentConfig {
        head_to_head: h2h.head_to_head.clone(),
        ..cfg.clone()
    };
    let mut summary = crate::tournament::summarise(&full, &races, &rows);
    // 4. The paper beside ours.
    let cbf_us = cbf_compute_us()?;
    summary["paper"] = paper_tables(&summary, &summaries, cbf_us);
    summary["training"] = serde_json::to_value(&summaries)?;
    summary["collected"] = serde_json::to_value(&collected)?;
    let config_text = format!(
        "paddock reproduce{}\ncollect: {} laps on {}\ntrain: {steps} steps, batch 100, Adam 1e-3, seed 0; PI-AttNP control prior ftg\ntime trials: {tt_laps} laps of {TEST_TRACK}\nhead-to-head: field, {rounds} round(s), {h2h_laps} lap(s)\n",
        if a.quick { " --quick" } else { "" },
        laps_collect,
        TRAIN_TRACKS.join(", ")
    );
    summary["provenance"] =
        crate::report::provenance(&config_text, 0, started.elapsed().as_secs_f64(), jobs);
    crate::report::write(&full, &summary, &out)?;
    crate::report::print_standings(&summary);
    say(&format!("done in {:.0} s", started.elapsed().as_secs_f64()));
    println!("report: {}", out.join("index.html").display());
    Ok(())
}

/// The closed-form CBF's compute per tick (µs, p50) on simulated scans.
fn cbf_compute_us() -> Result<f64> {
    let obs = crate::bench::simulated_observations(crate::builtin::DEFAULT_TRACK, 2000)?;
    let mut cbf = agents::cbf::Cbf::new(Default::default());
    let mut t: Vec<f64> = obs
        .iter()
        .map(|(s, o)| {
            let t0 = std::time::Instant::now();
            std::hint::black_box(cbf.filter(
                &s.ranges,
                s.angle_min,
                s.angle_increment,
                o.linear[0],
                0.1,
            ));
            t0.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    t.sort_by(f64::total_cmp);
    Ok(t[t.len() / 2])
}

fn entrant<'a>(summary: &'a Value, name: &str) -> &'a Value {
    summary["entrants"]
        .as_array()
        .and_then(|es| es.iter().find(|e| e["name"] == name))
        .unwrap_or(&Value::Null)
}

/// The paper's three tables with our figures beside them.
fn paper_tables(summary: &Value, trained: &[Summary], cbf_us: f64) -> Value {
    let m = |name: &str, k: &str| entrant(summary, name)["time_trial"][k].clone();
    let compute = [("PI-AttNP", 3.414), ("AttNP", 3.219), ("Res-MLP", 3.107)]
        .iter()
        .map(|(n, ms)| json!({"name": n, "paper_ms": ms, "ours_us_p50": m(n, "compute_us_p50"), "ours_us_p99": m(n, "compute_us_p99")}))
        .chain(std::iter::once(json!({"name": "CBF (closed form)", "paper_ms": 0.096, "ours_us_p50": cbf_us, "ours_us_p99": null})))
        .collect::<Vec<_>>();
    let find = |k: &str| trained.iter().find(|s| s.model == k);
    let training = [
        ("PI-AttNP", "pinp", 0.00032, -2.6600),
        ("AttNP", "attnp", 0.02005, -1.06039),
        ("Res-MLP", "resmlp", 0.01719, -2.15674),
    ]
    .iter()
    .map(|(n, k, mae, nll)| {
        let s = find(k);
        json!({
            "name": n, "paper_mae": mae, "paper_nll": nll,
            "ours_mae": s.map(|s| s.lowest_train_mae), "ours_nll": s.map(|s| s.lowest_train_nll),
            "ours_val_mae": s.map(|s| s.final_val_mae),
        })
    })
    .collect::<Vec<_>>();
    let racing = [
        ("FTG", 40.3, 0.4, 0.010288),
        ("PI-AttNP", 40.4, 0.4, 0.004262),
        ("PI-AttNP+CBF", 40.6, 0.2, 0.009561),
        ("AttNP", 40.1, 0.8, 0.005566),
        ("Res-MLP", 39.5, 1.2, 0.016821),
    ]
    .iter()
    .map(|(n, ttf, col, rate)| {
        json!({
            "name": n, "paper_ttf": ttf, "paper_collisions": col, "paper_steer_rate": rate,
            "ours_lap": m(n, "lap_time_mean_s"), "ours_collisions": m(n, "collisions_per_run"),
            "ours_steer_rate": m(n, "steer_rate_abs_of_mean_rad_s"), "ours_steer_rate_abs": m(n, "steer_rate_mean_of_abs_rad_s"),
            "ours_completion": m(n, "completion_rate"),
        })
    })
    .collect::<Vec<_>>();
    json!({"compute": compute, "training": training, "racing": racing})
}
