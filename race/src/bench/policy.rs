//! `paddock bench policy`: per-tick compute of a policy (preprocess, prior,
//! network, CBF) on simulated scans, one thread, batch 1; and the CBF alone,
//! closed form and clarabel, on the same scans.

use crate::config::RaceConfig;
use crate::log::RaceLog;
use crate::sim::Sim;
use agents::cbf::{Cbf, CbfConfig, CbfSolver};
use agents::ftg::Ftg;
use agents::{Kind, PolicyParams};
use anyhow::Result;
use serde::Serialize;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;
use wire::json::PolicyReport;
use wire::stats::percentile;
use wire::{LaserScan, Odometry};

#[derive(Debug, Serialize)]
pub struct CbfChanged {
    pub closed_form: u64,
    pub clarabel: u64,
}

#[derive(Debug, Serialize)]
pub struct PolicyBench {
    pub kind: Kind,
    pub cbf: bool,
    /// From the scan to the command (what the agent's answer waits for).
    pub us_p50: f64,
    pub us_p99: f64,
    /// The policy's work once the command is out (the NP's next context).
    pub after_send_us_p50: f64,
    /// Both: the compute a tick costs.
    pub tick_us_p50: f64,
    pub ticks: usize,
    pub threads: usize,
    /// The weights file, `none` (FTG) or `fresh init`.
    pub weights: String,
    pub cbf_closed_form_us_p50: f64,
    pub cbf_clarabel_us_p50: f64,
    pub cbf_changed: CbfChanged,
    pub policy: PolicyReport,
}

/// Scans and odometry of one FTG car driving `track` for `ticks` ticks.
pub fn simulated_observations(track: &str, ticks: usize) -> Result<Vec<(LaserScan, Odometry)>> {
    let cfg = RaceConfig {
        track: track.into(),
        laps: 1000,
        time_limit: 1e9,
        cars: vec![crate::config::CarConfig::new(
            "car1",
            crate::config::Driver::Ftg,
        )],
        ..RaceConfig::default()
    };
    let mut sim = Sim::new(&cfg, Arc::new(arena::resolve_track(track)?), RaceLog::off())?;
    let mut ftg = Ftg::new(Default::default());
    let mut obs = Vec::with_capacity(ticks);
    for _ in 0..ticks {
        let o = sim.observe(0)?;
        let odom = Odometry::decode(&o.odom)?;
        let drive = ftg.compute(&o.scan.ranges).drive();
        obs.push((o.scan, odom));
        sim.step(&[crate::messages::command(drive)])?;
    }
    Ok(obs)
}

/// The closed-form or clarabel CBF alone on FTG's steering for these
/// scans: its median µs and how often it changed the steering.
pub fn cbf_alone(obs: &[(LaserScan, Odometry)], solver: CbfSolver) -> (f64, u64) {
    let mut cbf = Cbf::new(CbfConfig {
        solver,
        ..Default::default()
    });
    let mut ftg = Ftg::new(Default::default());
    let mut t = Vec::with_capacity(obs.len());
    for (scan, odom) in obs {
        let raw = ftg.compute(&scan.ranges).steer;
        let t0 = Instant::now();
        let f = cbf.filter(
            &scan.ranges,
            scan.angle_min,
            scan.angle_increment,
            odom.linear[0],
            raw,
        );
        t.push(t0.elapsed().as_secs_f64() * 1e6);
        std::hint::black_box(f);
    }
    (percentile(&mut t, 0.5), cbf.changed)
}

/// Times `kind` with `params` (without weights, a freshly initialised
/// model of the published size) over `ticks` simulated ticks of `track`.
pub fn run(kind: Kind, mut params: PolicyParams, ticks: usize, track: &str) -> Result<PolicyBench> {
    bounds::Fields::new("").int("ticks", ticks, 1, 10_000_000)?;
    let obs = simulated_observations(track, ticks)?;
    let mut fresh: Option<PathBuf> = None;
    let label = match (&params.weights, kind.model()) {
        (Some(w), _) => w.display().to_string(),
        (None, None) => "none".into(),
        (None, Some(m)) => {
            let model = agents::models::Model::new(agents::models::ModelConfig::new(m))?;
            let p = std::env::temp_dir()
                .join(format!("paddock-bench-{}.safetensors", std::process::id()));
            model.save(&p)?;
            params.weights = Some(p.clone());
            fresh = Some(p);
            "fresh init".into()
        }
    };
    let built = agents::build_policy(kind, &params);
    if let Some(p) = fresh {
        std::fs::remove_file(p).ok();
    }
    let mut policy = built?;
    let mut times = Vec::with_capacity(obs.len());
    let (mut after, mut whole) = (Vec::with_capacity(obs.len()), Vec::with_capacity(obs.len()));
    for (scan, odom) in &obs {
        let o = agents::Observation {
            scan,
            odom: Some(odom),
        };
        let t0 = Instant::now();
        let d = agents::decide(policy.as_mut(), &o);
        let t1 = Instant::now();
        std::hint::black_box(d);
        policy.after_send();
        let t2 = Instant::now();
        times.push((t1 - t0).as_secs_f64() * 1e6);
        after.push((t2 - t1).as_secs_f64() * 1e6);
        whole.push((t2 - t0).as_secs_f64() * 1e6);
    }
    let (cf_us, cf_changed) = cbf_alone(&obs, CbfSolver::ClosedForm);
    let (cl_us, cl_changed) = cbf_alone(&obs, CbfSolver::Clarabel);
    Ok(PolicyBench {
        kind,
        cbf: params.cbf_config()?.is_some(),
        us_p50: percentile(&mut times, 0.5),
        us_p99: percentile(&mut times, 0.99),
        after_send_us_p50: percentile(&mut after, 0.5),
        tick_us_p50: percentile(&mut whole, 0.5),
        ticks: obs.len(),
        threads: 1,
        weights: label,
        cbf_closed_form_us_p50: cf_us,
        cbf_clarabel_us_p50: cl_us,
        cbf_changed: CbfChanged {
            closed_form: cf_changed,
            clarabel: cl_changed,
        },
        policy: policy.report(),
    })
}
