//! A league's teams (`paddock teams add|list|remove`): each team is a Zenoh
//! user of the organiser's router, with a random password.
//!
//! In the teams folder:
//! - `credentials.txt`: the router's `transport/auth/usrpwd/dictionary_file`,
//!   Zenoh's own format, one `user:password` line per team (mode 0600);
//! - `<team>.json5`: the one file to hand to a team, a Zenoh client config
//!   (JSON, which is JSON5): mode client, the server's endpoint, the user
//!   and password, and with `--ca` the CA certificate inline
//!   (`transport/link/tls/root_ca_certificate_base64`), so a team needs
//!   nothing else (mode 0600);
//! - `roles.json`: each team's roles ([`Roles`]; a team not in it races).
//!
//! Every change writes a temporary file and renames it over the old one: a
//! crash leaves the old file or the new one, never half of either.

use crate::access::Role;
use anyhow::{Context, Result};
use base64::Engine;
use bounds::Invalid;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The router's credentials file, one team a line.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Credentials {
    /// Team (Zenoh user) → password.
    pub users: BTreeMap<String, String>,
}

pub const CREDENTIALS: &str = "credentials.txt";

impl Credentials {
    pub fn path(dir: &Path) -> PathBuf {
        dir.join(CREDENTIALS)
    }

    /// The folder's credentials (none when the file is not there yet).
    pub fn load(dir: &Path) -> Result<Self> {
        let path = Self::path(dir);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Self::default()),
            Err(e) => return Err(e).with_context(|| format!("{}: cannot read", path.display())),
        };
        let mut users = BTreeMap::new();
        for (n, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let (user, password) = line.split_once(':').ok_or_else(|| {
                Invalid::config(format!("line {}: expected user:password", n + 1)).in_file(&path)
            })?;
            if users
                .insert(user.to_string(), password.to_string())
                .is_some()
            {
                return Err(
                    Invalid::config(format!("line {}: team {user} twice", n + 1))
                        .in_file(&path)
                        .into(),
                );
            }
        }
        Ok(Self { users })
    }

    pub fn save(&self, dir: &Path) -> Result<()> {
        let text: String = self
            .users
            .iter()
            .map(|(u, p)| format!("{u}:{p}\n"))
            .collect();
        write_private(&Self::path(dir), text.as_bytes())
    }
}

/// Each team's roles (`roles.json`), for the router's access rules.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Roles {
    pub teams: BTreeMap<String, Vec<Role>>,
}

pub const ROLES: &str = "roles.json";

impl Roles {
    pub fn path(dir: &Path) -> PathBuf {
        dir.join(ROLES)
    }
    /// The folder's roles (none when the file is not there).
    pub fn load(dir: &Path) -> Result<Self> {
        let path = Self::path(dir);
        match std::fs::read_to_string(&path) {
            Ok(t) => serde_json::from_str(&t)
                .map_err(|e| Invalid::config(e.to_string()).in_file(&path).into()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Self::default()),
            Err(e) => Err(e).with_context(|| format!("{}: cannot read", path.display())),
        }
    }
    pub fn save(&self, dir: &Path) -> Result<()> {
        write_private(&Self::path(dir), &serde_json::to_vec_pretty(self)?)
    }
    /// A team's roles: racer unless `roles.json` says otherwise.
    pub fn of(&self, team: &str) -> Vec<Role> {
        self.teams
            .get(team)
            .cloned()
            .unwrap_or_else(|| vec![Role::Racer])
    }
}

/// Every team of the folder with its roles.
pub fn roster(dir: &Path) -> Result<BTreeMap<String, Vec<Role>>> {
    let roles = Roles::load(dir)?;
    Ok(Credentials::load(dir)?
        .users
        .into_keys()
        .map(|t| {
            let r = roles.of(&t);
            (t, r)
        })
        .collect())
}

/// What a team's client config says (Zenoh's config keys).
#[derive(Debug, Clone, Serialize)]
pub struct ClientConfig {
    pub mode: &'static str,
    pub connect: Connect,
    pub scouting: Scouting,
    pub transport: Transport,
}

#[derive(Debug, Clone, Serialize)]
pub struct Connect {
    pub endpoints: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Scouting {
    pub multicast: Enabled,
}

#[derive(Debug, Clone, Serialize)]
pub struct Enabled {
    pub enabled: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct Transport {
    pub auth: Auth,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub link: Option<Link>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Auth {
    pub usrpwd: UsrPwd,
}

#[derive(Debug, Clone, Serialize)]
pub struct UsrPwd {
    pub user: String,
    pub password: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct Link {
    pub tls: Tls,
}

#[derive(Debug, Clone, Serialize)]
pub struct Tls {
    pub root_ca_certificate_base64: String,
    /// Mutual TLS: the team's own certificate and key (a server run with
    /// `--tls-client-ca` wants them).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub connect_certificate_base64: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub connect_private_key_base64: Option<String>,
    /// Zenoh presents the client certificate only with this set.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub enable_mtls: Option<bool>,
}

impl ClientConfig {
    /// A client of `server` as `user`, scouting off, with the CA (base64 of
    /// its PEM) for a TLS server.
    pub fn new(server: &str, user: &str, password: &str, ca_base64: Option<String>) -> Self {
        Self {
            mode: "client",
            connect: Connect {
                endpoints: vec![server.to_string()],
            },
            scouting: Scouting {
                multicast: Enabled { enabled: false },
            },
            transport: Transport {
                auth: Auth {
                    usrpwd: UsrPwd {
                        user: user.to_string(),
                        password: password.to_string(),
                    },
                },
                link: ca_base64.map(|c| Link {
                    tls: Tls {
                        root_ca_certificate_base64: c,
                        connect_certificate_base64: None,
                        connect_private_key_base64: None,
                        enable_mtls: None,
                    },
                }),
            },
        }
    }

    /// Writes it readable by its owner only.
    pub fn save(&self, path: &Path) -> Result<()> {
        write_private(path, &serde_json::to_vec_pretty(self)?)
    }
}

/// A random 128-bit password, in hex.
pub fn new_password() -> String {
    format!("{:032x}", rand::random::<u128>())
}

/// `paddock teams add`'s inputs.
pub struct NewTeam<'a> {
    pub name: &'a str,
    /// The organiser's router, as teams reach it (`tls/host:7447`).
    pub server: &'a str,
    /// The CA certificate (PEM) that signed the router's, for TLS.
    pub ca: Option<&'a Path>,
    /// What it may do (none: racer).
    pub roles: &'a [Role],
    /// Mutual TLS: the team's certificate and key (PEM), inline in its file.
    pub client: Option<(&'a Path, &'a Path)>,
}

/// Checks `--server`: `tcp/HOST:PORT` or `tls/HOST:PORT` (`quic/` too).
fn check_server(server: &str) -> Result<(), Invalid> {
    check_endpoint("--server", server)
}

/// Checks an endpoint flag's value: `tcp/HOST:PORT`, `tls/HOST:PORT` or
/// `quic/HOST:PORT`.
pub(crate) fn check_endpoint(flag: &str, server: &str) -> Result<(), Invalid> {
    let bad = || {
        Invalid::config(format!(
            "{flag} {server:?}: expected tls/HOST:PORT (or tcp/, quic/)"
        ))
    };
    let (proto, addr) = server.split_once('/').ok_or_else(bad)?;
    let (host, port) = addr.rsplit_once(':').ok_or_else(bad)?;
    let ok =
        matches!(proto, "tcp" | "tls" | "quic") && !host.is_empty() && port.parse::<u16>().is_ok();
    if ok {
        Ok(())
    } else {
        Err(bad())
    }
}

/// Adds a team: a random password in the credentials file, and its client
/// config at `<dir>/<name>.json5`, whose path it returns.
pub fn add(dir: &Path, team: &NewTeam) -> Result<PathBuf> {
    if !wire::keys::valid_name(team.name) {
        return Err(Invalid::config(format!(
            "team {:?}: not a name a key can hold (letters, digits, '_', '-', '.')",
            team.name
        ))
        .into());
    }
    check_server(team.server)?;
    if (team.server.starts_with("tls/") || team.server.starts_with("quic/")) && team.ca.is_none() {
        return Err(Invalid::config(format!(
            "--server {}: a TLS server needs --ca CA.pem (the certificate that signed the router's)",
            team.server
        ))
        .into());
    }
    let ca = team
        .ca
        .map(|p| pem_base64("--ca", p, "CERTIFICATE"))
        .transpose()?;
    let client = match team.client {
        Some(_) if ca.is_none() => {
            return Err(Invalid::config("--cert and --key need --ca (a TLS server)").into())
        }
        Some((cert, key)) => Some((
            pem_base64("--cert", cert, "CERTIFICATE")?,
            pem_base64("--key", key, "PRIVATE KEY")?,
        )),
        None => None,
    };
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let mut creds = Credentials::load(dir)?;
    if creds.users.contains_key(team.name) {
        return Err(Invalid::config(format!(
            "team {} is already in {} (paddock teams remove {} first)",
            team.name,
            Credentials::path(dir).display(),
            team.name
        ))
        .into());
    }
    let password = new_password();
    let mut config = ClientConfig::new(team.server, team.name, &password, ca);
    if let (Some((cert, key)), Some(link)) = (client, config.transport.link.as_mut()) {
        link.tls.connect_certificate_base64 = Some(cert);
        link.tls.connect_private_key_base64 = Some(key);
        link.tls.enable_mtls = Some(true);
    }
    let path = dir.join(format!("{}.json5", team.name));
    config.save(&path)?;
    creds.users.insert(team.name.to_string(), password);
    creds.save(dir)?;
    let mut roles = Roles::load(dir)?;
    if !team.roles.is_empty() {
        let mut r = team.roles.to_vec();
        r.sort();
        r.dedup();
        roles.teams.insert(team.name.to_string(), r);
    } else {
        roles.teams.remove(team.name);
    }
    roles.save(dir)?;
    Ok(path)
}

/// A PEM file's bytes in base64 (Zenoh's `*_base64` keys), checked to hold
/// a `what` block ("CERTIFICATE", "PRIVATE KEY": any `-----BEGIN ...what`).
fn pem_base64(flag: &str, p: &Path, what: &str) -> Result<String, Invalid> {
    let pem = std::fs::read(p)
        .map_err(|e| Invalid::config(format!("{flag} {}: cannot read: {e}", p.display())))?;
    let text = String::from_utf8_lossy(&pem);
    let ok = text
        .lines()
        .any(|l| l.starts_with("-----BEGIN ") && l.contains(what));
    if !ok {
        return Err(Invalid::config(format!(
            "{flag} {}: not a PEM {}",
            p.display(),
            what.to_lowercase()
        )));
    }
    Ok(base64::engine::general_purpose::STANDARD.encode(pem))
}

/// Removes a team: its line and its client config.
pub fn remove(dir: &Path, name: &str) -> Result<()> {
    let mut creds = Credentials::load(dir)?;
    if creds.users.remove(name).is_none() {
        return Err(Invalid::config(format!(
            "team {name} is not in {}",
            Credentials::path(dir).display()
        ))
        .into());
    }
    creds.save(dir)?;
    let mut roles = Roles::load(dir)?;
    if roles.teams.remove(name).is_some() {
        roles.save(dir)?;
    }
    let config = dir.join(format!("{name}.json5"));
    match std::fs::remove_file(&config) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            Err(e).with_context(|| format!("{}: cannot remove", config.display()))
        }
        _ => Ok(()),
    }
}

/// The teams of a folder, by name.
pub fn list(dir: &Path) -> Result<Vec<String>> {
    Ok(roster(dir)?.into_keys().collect())
}

/// Writes `bytes` to `path` readable by its owner only (0600), through a
/// temporary file renamed over it.
pub(crate) fn write_private(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    let tmp = path.with_extension("tmp");
    let mut o = std::fs::OpenOptions::new();
    o.write(true).create(true).truncate(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        o.mode(0o600);
    }
    let mut f = o
        .open(&tmp)
        .with_context(|| format!("{}: cannot create", tmp.display()))?;
    f.write_all(bytes)
        .and_then(|_| f.sync_all())
        .with_context(|| format!("{}: cannot write", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("{}: cannot write", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn credentials_round_trip_and_a_bad_line_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = Credentials::default();
        c.users.insert("red".into(), "abc".into());
        c.users.insert("blue".into(), "def".into());
        c.save(dir.path()).unwrap();
        assert_eq!(Credentials::load(dir.path()).unwrap(), c);
        std::fs::write(Credentials::path(dir.path()), "red:abc\nnocolon\n").unwrap();
        let e = Credentials::load(dir.path()).unwrap_err().to_string();
        assert!(e.contains("credentials.txt") && e.contains("line 2"), "{e}");
    }

    #[test]
    fn servers_are_checked() {
        for ok in [
            "tls/example.org:7447",
            "tcp/127.0.0.1:7447",
            "quic/[::1]:7447",
        ] {
            assert!(check_server(ok).is_ok(), "{ok}");
        }
        for bad in [
            "example.org:7447",
            "udp/h:1",
            "tls/:1",
            "tls/h:port",
            "tls/h",
        ] {
            assert!(check_server(bad).is_err(), "{bad}");
        }
    }
}
