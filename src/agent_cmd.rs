//! `paddock agent KIND`: one agent process (see `agents::launch`).

use crate::common::{choice, stop_flag, ZenohArgs};
use agents::launch::{run_agent, AgentOptions, FollowOptions, RecordOptions};
use agents::preprocess::Preprocess;
use agents::{Kind, PolicyParams};
use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;
use std::time::Duration;
use wire::session::Endpoints;

/// The policy's flags; `--params` JSON holds the same and FTG's own fields.
#[derive(Args, Clone, Default)]
pub struct PolicyArgs {
    /// Weights: our .safetensors, or a published .pth.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// The learned control prior's weights (PI-AttNP with `learned` prior).
    #[arg(long)]
    pub prior_weights: Option<PathBuf>,
    /// Filter the steering through the CBF-QP.
    #[arg(long)]
    pub cbf: bool,
    /// CBF parameters as JSON (the CbfConfig fields: d_safe, alpha, solver, sectors, ...).
    #[arg(long)]
    pub cbf_params: Option<String>,
    /// Sample z from the latent prior each tick instead of its mean.
    #[arg(long)]
    pub sample_z: bool,
    /// Policy parameters as JSON (ftg: the FtgConfig fields; any kind may
    /// also set weights, prior_weights, cbf, cbf_params, sample_z).
    #[arg(long)]
    pub params: Option<String>,
}

impl PolicyArgs {
    /// `--params`, then the flags on top.
    pub fn params(&self) -> Result<PolicyParams> {
        let mut p = match &self.params {
            Some(s) => PolicyParams::from_json(s)?,
            None => PolicyParams::default(),
        };
        if self.weights.is_some() {
            p.weights = self.weights.clone();
        }
        if self.prior_weights.is_some() {
            p.prior_weights = self.prior_weights.clone();
        }
        if self.cbf && p.cbf.is_off() {
            p.cbf = agents::build::CbfSwitch::On;
        }
        p.sample_z |= self.sample_z;
        if let Some(s) = &self.cbf_params {
            p.cbf_params = Some(serde_json::from_str(s).context("--cbf-params")?);
        }
        Ok(p)
    }
}

/// Recording and weight following: the agent's link to a trainer.
#[derive(Args, Clone)]
pub struct LearnArgs {
    /// Publish every tick's sample on paddock/samples/<host>/<race>/<car>
    /// for a `paddock trainer`.
    #[arg(long)]
    pub record: bool,
    /// Samples per published batch.
    #[arg(long, default_value_t = 50)]
    pub record_batch: usize,
    /// Unacknowledged samples kept for resending after a link drops.
    #[arg(long, default_value_t = 100_000)]
    pub record_buffer: usize,
    /// The preprocessing of the recorded bins (reference or paper; the
    /// trainer's --preprocess must match).
    #[arg(long, default_value = "paper", value_parser = choice::<Preprocess>())]
    pub record_preprocess: Preprocess,
    /// Seconds the end of a run waits for the trainer to acknowledge the
    /// last samples.
    #[arg(long, default_value_t = 30.0)]
    pub record_flush_timeout: f64,
    /// Follow the trainer's weights of this name: fetch the latest at start
    /// (with --weights, start on those) and swap in each announced update.
    #[arg(long)]
    pub follow_weights: Option<String>,
    /// Seconds to wait at start for the first followed weights.
    #[arg(long, default_value_t = 120.0)]
    pub follow_wait: f64,
    /// Zenoh endpoints of the wider network (a router, a trainer) that
    /// recording and weight following use, on a session of their own;
    /// default: the agent's --connect endpoints, else tcp/127.0.0.1:7447
    /// (a trainer on this machine).
    #[arg(long)]
    pub join: Vec<String>,
    /// This host's name in the stream keys (default: $PADDOCK_HOST or the
    /// system host name).
    #[arg(long)]
    pub host: Option<String>,
}

#[derive(Args)]
pub struct AgentArgs {
    /// The policy: ftg, pinp, attnp or resmlp.
    #[arg(value_parser = choice::<Kind>())]
    pub kind: Kind,
    /// The race to drive in (not with --follow-league).
    #[arg(long, required_unless_present = "follow_league")]
    pub race: Option<String>,
    /// The car to drive (default with --team: the team's).
    #[arg(long, required_unless_present = "team")]
    pub car: Option<String>,
    /// A league team: its car is named after it.
    #[arg(long)]
    pub team: Option<String>,
    /// The team's Zenoh client config from the league's organiser
    /// (`paddock teams add`): the server, user, password and CA. The same
    /// as --zenoh-config.
    #[arg(long, value_name = "TEAM.json5")]
    pub credentials: Option<PathBuf>,
    /// Join every race the team is in, as the league server announces them
    /// (paddock/league/next), one after another until the league ends.
    #[arg(long, requires = "team")]
    pub follow_league: bool,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    #[command(flatten)]
    pub policy: PolicyArgs,
    #[command(flatten)]
    pub learn: LearnArgs,
}

impl AgentArgs {
    fn options(&self) -> Result<AgentOptions> {
        let l = &self.learn;
        let secs = |s: f64| Duration::from_secs_f64(s.max(0.0));
        Ok(AgentOptions {
            kind: self.kind,
            params: self.policy.params()?,
            race: self.race.clone().unwrap_or_default(),
            car: self
                .car
                .clone()
                .or_else(|| self.team.clone())
                .unwrap_or_default(),
            endpoints: Endpoints::from(&self.zenoh),
            record: l.record.then(|| RecordOptions {
                host: l.host.clone().unwrap_or_else(wire::session::host_name),
                batch: l.record_batch,
                buffer: l.record_buffer,
                preprocess: l.record_preprocess,
                flush_timeout: secs(l.record_flush_timeout),
            }),
            follow: l.follow_weights.as_ref().map(|name| FollowOptions {
                name: name.clone(),
                wait: secs(l.follow_wait),
            }),
            join: l.join.clone(),
            idle_timeout: Duration::from_secs(120),
        })
    }
}

pub fn agent(a: AgentArgs) -> Result<()> {
    // One compute thread: an agent shares its host with the arena and others.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    if let Some(p) = &a.credentials {
        wire::session::load_config(p)
            .map_err(|e| bounds::Invalid::config(format!("--credentials: {e:#}")))?;
        std::env::set_var(wire::session::CONFIG_ENV, p);
    }
    if a.follow_league {
        let team = a.team.clone().unwrap_or_default();
        let mut o = a.options()?;
        o.race = "league".into();
        o.validate()?;
        return agents::launch::follow_league(&team, &o, stop_flag()?, |race, r| match r {
            Ok(stats) => println!("{}", serde_json::json!({"race": race, "stats": stats})),
            Err(e) => eprintln!("race {race}: {e:#}"),
        });
    }
    let stats = run_agent(&a.options()?, stop_flag()?)?;
    println!("{}", serde_json::to_string(&stats)?);
    Ok(())
}
