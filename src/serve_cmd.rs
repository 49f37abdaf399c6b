//! `paddock serve LEAGUE.toml`: a league server for teams on other hosts
//! (`league::serve`).

use crate::common::{exe, run_dir};
use anyhow::Result;
use clap::Args;
use league::serve::{ServeOptions, TlsFiles};
use std::path::PathBuf;
use tournament::runner::RunOptions;
use tournament::TournamentConfig;

#[derive(Args)]
pub struct ServeArgs {
    /// The league: a tournament config whose entrants may be
    /// `agent = "remote"` with `team = "NAME"`.
    league: PathBuf,
    /// Where remote teams connect (repeatable): quic/0.0.0.0:7447 (the
    /// default), tls/0.0.0.0:7447 (TCP; zenoh's tls/ link is unsound in
    /// real time, eclipse-zenoh/zenoh#2557: docs/teams.md), tcp/ on a
    /// trusted network only.
    #[arg(long, default_value = "quic/0.0.0.0:7447")]
    listen: Vec<String>,
    /// The teams folder (`paddock teams add --dir`).
    #[arg(long, default_value = "teams")]
    teams: PathBuf,
    /// The router's TLS certificate (PEM), for quic/ and tls/ listeners.
    #[arg(long)]
    tls_cert: Option<PathBuf>,
    /// Its private key (PEM).
    #[arg(long)]
    tls_key: Option<PathBuf>,
    /// Mutual TLS: clients must show a certificate this CA (PEM) signed.
    #[arg(long)]
    tls_client_ca: Option<PathBuf>,
    /// The league's report folder (default runs/<timestamp>-league).
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long)]
    quiet: bool,
    /// Each race's arena in this process on the router's own session, one
    /// hop from each team: the default since 2026-12-19 (the flag is kept
    /// for the command lines that name it).
    #[arg(long, conflicts_with = "arena_process")]
    arena_in_router: bool,
    /// Each race's arena a process of its own, a client of the router: two
    /// hops from each team (the league's way until 2026-12-19).
    #[arg(long)]
    arena_process: bool,
}

pub fn serve(a: ServeArgs) -> Result<()> {
    let c = TournamentConfig::load(&a.league)?;
    let tls = match (a.tls_cert, a.tls_key) {
        (Some(cert), Some(key)) => Some(TlsFiles {
            cert,
            key,
            client_ca: a.tls_client_ca,
        }),
        (None, None) => None,
        _ => return Err(bounds::Invalid::config("--tls-cert and --tls-key go together").into()),
    };
    let out = a.out.unwrap_or_else(|| run_dir("-league"));
    // Ctrl-C or SIGTERM: the race running stops (its results written), no
    // other starts, and the report covers what ran.
    let stop = crate::common::stop_flag()?;
    let o = ServeOptions {
        league: a.league.clone(),
        teams: a.teams,
        listen: a.listen,
        tls,
        run: RunOptions {
            exe: exe()?,
            out: out.clone(),
            jobs: 1,
            quiet: a.quiet,
            before_race: None,
            zenoh_config: None,
            abort: Some(stop.clone()),
            key_suffix: None,
            agents_in_process: false,
            pin: false,
            router: None,
        },
        link_lease_ms: None,
        worker_races: Vec::new(),
        arena_in_router: !a.arena_process,
    };
    let text = std::fs::read_to_string(&a.league)?;
    let summary = league::serve::serve(&c, &text, &o)?;
    tournament::report::print_standings(&summary);
    println!("report: {}", out.join("index.html").display());
    if stop.load(std::sync::atomic::Ordering::Relaxed) {
        let (all, failed) = (summary.races.len(), summary.failed.len());
        let unstarted = summary
            .failed
            .iter()
            .filter(|f| f.reason == "aborted before it started")
            .count();
        anyhow::bail!(
            "stopped (SIGINT or SIGTERM): of {all} races {} finished, {} stopped (or failed) while running, {unstarted} not started; the report covers them",
            all - failed,
            failed - unstarted,
        );
    }
    Ok(())
}
