//! `paddock teams add|list|remove`: a league's teams and the client config
//! each one is handed (`league::teams`).

use anyhow::Result;
use clap::{Args, Subcommand};
use league::teams;
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum TeamsCommand {
    /// Creates a team: a random password in TEAMS/credentials.txt and the
    /// team's Zenoh client config, TEAMS/NAME.json5, to hand to it.
    Add(AddArgs),
    /// Lists the teams.
    List(DirArgs),
    /// Removes a team: its credentials and its client config.
    Remove(RemoveArgs),
}

#[derive(Args)]
pub struct DirArgs {
    /// The teams folder (the league server reads its credentials.txt).
    #[arg(long, default_value = "teams")]
    dir: PathBuf,
}

#[derive(Args)]
pub struct AddArgs {
    /// The team's name (its Zenoh user; letters, digits, '_', '-', '.').
    name: String,
    /// The league server's endpoint as the team reaches it, e.g.
    /// quic/league.example.org:7447 (the league's transport; tls/ works
    /// in lockstep but is unsound upstream: docs/teams.md).
    #[arg(long)]
    server: String,
    /// The CA certificate (PEM) that signed the server's TLS certificate;
    /// goes inline into the team's config. Needed for a quic/ or tls/ server.
    #[arg(long)]
    ca: Option<PathBuf>,
    /// What the team may do (repeatable): racer (the default: drives its
    /// own car), spectator, recorder (samples for the league's trainer),
    /// follower (the trainer's weights).
    #[arg(long, value_parser = crate::common::choice::<league::access::Role>())]
    role: Vec<league::access::Role>,
    /// Mutual TLS (a server run with --tls-client-ca): the team's
    /// certificate (PEM, signed by that CA), inline in its file.
    #[arg(long, requires = "key")]
    cert: Option<PathBuf>,
    /// The team certificate's private key (PEM).
    #[arg(long, requires = "cert")]
    key: Option<PathBuf>,
    #[command(flatten)]
    dir: DirArgs,
}

#[derive(Args)]
pub struct RemoveArgs {
    name: String,
    #[command(flatten)]
    dir: DirArgs,
}

pub fn teams(c: TeamsCommand) -> Result<()> {
    match c {
        TeamsCommand::Add(a) => {
            let path = teams::add(
                &a.dir.dir,
                &teams::NewTeam {
                    name: &a.name,
                    server: &a.server,
                    ca: a.ca.as_deref(),
                    roles: &a.role,
                    client: a.cert.as_deref().zip(a.key.as_deref()),
                },
            )?;
            println!(
                "team {}: hand it {} (mode 0600: it holds the team's password)",
                a.name,
                path.display()
            );
        }
        TeamsCommand::List(d) => {
            for (t, roles) in teams::roster(&d.dir)? {
                let r: Vec<String> = roles.iter().map(|r| r.to_string()).collect();
                println!("{t}\t{}", r.join(","));
            }
        }
        TeamsCommand::Remove(a) => {
            teams::remove(&a.dir.dir, &a.name)?;
            println!("team {} removed", a.name);
        }
    }
    Ok(())
}
