//! `paddock tournament CONFIG.toml`: time trials and head-to-head races of
//! several entrants on several tracks, each race a real `paddock race`
//! process (arena and agent processes over Zenoh), up to `--jobs` at once;
//! then the metrics and the report (`report.rs`).
//!
//! An entrant that crashes, never joins or whose race fails gets DNF rows;
//! the tournament goes on.

use crate::race_config::{CarConfig, RaceConfig};
use anyhow::{bail, Context, Result};
use clap::Args;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[derive(Args, Clone)]
pub struct TournamentArgs {
    pub config: PathBuf,
    /// Report folder (default runs/<timestamp>-tournament).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Races run at once (default: the cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    #[arg(long)]
    pub quiet: bool,
}

/// A competitor.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Entrant {
    /// Display name (any text); its car is named after it.
    pub name: String,
    /// `ftg`, `pinp`, `attnp`, `resmlp`, or `command` (a program in any
    /// language that joins the race as an external agent).
    pub agent: String,
    /// Agent parameters, as a race config's car `params` (weights, cbf, ...).
    #[serde(default)]
    pub params: toml::Table,
    /// For `command`: the program and its arguments; `{race}`, `{car}` and
    /// `{endpoint}` are replaced for each race.
    #[serde(default)]
    pub command: Vec<String>,
    /// A training run's `metrics.csv` (or its folder) for the report's curves.
    #[serde(default)]
    pub training: Option<PathBuf>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TimeTrial {
    pub laps: u32,
}

impl Default for TimeTrial {
    fn default() -> Self {
        Self { laps: 5 }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Format {
    /// Every pair of entrants, each pair from both grid orders.
    RoundRobin,
    /// All entrants in one race, the grid rotated each round.
    Field,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HeadToHead {
    pub laps: u32,
    pub format: Format,
    /// Field: races per track (grid rotated by one each); 0 = one per entrant.
    pub rounds: usize,
}

impl Default for HeadToHead {
    fn default() -> Self {
        Self {
            laps: 3,
            format: Format::RoundRobin,
            rounds: 0,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TournamentConfig {
    #[serde(default = "default_name")]
    pub name: String,
    #[serde(default)]
    pub seed: u64,
    pub tracks: Vec<String>,
    pub entrants: Vec<Entrant>,
    #[serde(default)]
    pub time_trial: Option<TimeTrial>,
    #[serde(default)]
    pub head_to_head: Option<HeadToHead>,
    /// Sim seconds per race before it is called.
    #[serde(default = "default_time_limit")]
    pub time_limit: f64,
    /// LiDAR noise std (m) for every race (default: the arena's).
    #[serde(default)]
    pub noise_std: Option<f64>,
    /// Seconds a race waits for its agents to join.
    #[serde(default = "default_start_timeout")]
    pub start_timeout_s: f64,
}

fn default_name() -> String {
    "tournament".into()
}
fn default_time_limit() -> f64 {
    600.0
}
fn default_start_timeout() -> f64 {
    20.0
}

/// A car name from a display name: [A-Za-z0-9_.-] only.
pub fn car_name(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "_.-".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() {
        "car".into()
    } else {
        s
    }
}

impl TournamentConfig {
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        let c: Self = toml::from_str(&text)
            .with_context(|| format!("{}: invalid tournament config", path.display()))?;
        c.validate()
            .with_context(|| format!("{}", path.display()))?;
        Ok(c)
    }

    pub fn validate(&self) -> Result<()> {
        if self.entrants.is_empty() || self.tracks.is_empty() {
            bail!("a tournament needs at least one entrant and one track");
        }
        if self.time_trial.is_none() && self.head_to_head.is_none() {
            bail!("no events: add [time_trial] and/or [head_to_head]");
        }
        let mut names = std::collections::HashSet::new();
        for e in &self.entrants {
            if !names.insert(car_name(&e.name)) {
                bail!(
                    "entrants: {:?} is used twice (car names must differ)",
                    e.name
                );
            }
            match e.agent.as_str() {
                "command" if e.command.is_empty() => {
                    bail!(
                        "entrants: {}: agent = \"command\" needs command = [...]",
                        e.name
                    )
                }
                "command" => {}
                a if crate::agent_cmd::KINDS.contains(&a) => {
                    if a != "ftg" && !e.params.contains_key("weights") {
                        bail!("entrants: {}: a {a} entrant needs params.weights", e.name);
                    }
                }
                a => bail!(
                    "entrants: {}: unknown agent {a:?} (expected {} or command)",
                    e.name,
                    crate::agent_cmd::KINDS.join(", ")
                ),
            }
        }
        Ok(())
    }
}

/// One scheduled race.
#[derive(Debug, Clone, Serialize)]
pub struct Scheduled {
    pub name: String,
    pub event: &'static str,
    pub track: String,
    pub laps: u32,
    /// Entrant indices in grid order.
    pub grid: Vec<usize>,
}

pub fn schedule(c: &TournamentConfig) -> Vec<Scheduled> {
    let mut out = Vec::new();
    let n = c.entrants.len();
    for (ti, track) in c.tracks.iter().enumerate() {
        if let Some(tt) = &c.time_trial {
            for e in 0..n {
                out.push(Scheduled {
                    name: format!("tt-t{ti}-e{e}"),
                    event: "time_trial",
                    track: track.clone(),
                    laps: tt.laps,
                    grid: vec![e],
                });
            }
        }
        if let Some(h) = &c.head_to_head {
            if n < 2 {
                continue;
            }
            match h.format {
                Format::RoundRobin => {
                    for a in 0..n {
                        for b in a + 1..n {
                            for (k, grid) in [vec![a, b], vec![b, a]].into_iter().enumerate() {
                                out.push(Scheduled {
                                    name: format!("h2h-t{ti}-e{a}v{b}-g{k}"),
                                    event: "head_to_head",
                                    track: track.clone(),
                                    laps: h.laps,
                                    grid,
                                });
                            }
                        }
                    }
                }
                Format::Field => {
                    let rounds = if h.rounds == 0 { n } else { h.rounds };
                    for r in 0..rounds {
                        out.push(Scheduled {
                            name: format!("h2h-t{ti}-field-r{r}"),
                            event: "head_to_head",
                            track: track.clone(),
                            laps: h.laps,
                            grid: (0..n).map(|k| (k + r) % n).collect(),
                        });
                    }
                }
            }
        }
    }
    out
}

/// Runs one race as `paddock race` (plus any command entrants); returns its
/// results.json, or why it failed.
fn run_race(c: &TournamentConfig, s: &Scheduled, dir: &Path) -> Result<Value> {
    std::fs::create_dir_all(dir)?;
    let mut rc = RaceConfig {
        name: car_name(&format!("{}-{}", c.name, s.name)),
        track: s.track.clone(),
        laps: s.laps,
        time_limit: c.time_limit,
        seed: c.seed,
        start_timeout_s: c.start_timeout_s,
        cars: s
            .grid
            .iter()
            .map(|&e| {
                let en = &c.entrants[e];
                CarConfig {
                    name: car_name(&en.name),
                    agent: if en.agent == "command" {
                        "external".into()
                    } else {
                        en.agent.clone()
                    },
                    params: en.params.clone(),
                    vehicle: Default::default(),
                }
            })
            .collect(),
        ..RaceConfig::default()
    };
    if let Some(n) = c.noise_std {
        rc.lidar.noise_std = n;
    }
    rc.validate()?;
    let cfg_path = dir.join("race.toml");
    std::fs::write(&cfg_path, toml::to_string(&rc)?)?;
    let port = crate::race_cmd::free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let exe = std::env::current_exe()?;
    let log = std::fs::File::create(dir.join("race.log"))?;
    let mut race = Command::new(&exe)
        .args([
            "race",
            cfg_path.to_str().unwrap_or_default(),
            "--quiet",
            "--port",
        ])
        .arg(port.to_string())
        .arg("--out")
        .arg(dir)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .context("starting paddock race")?;
    let mut externals = Vec::new();
    for &e in &s.grid {
        let en = &c.entrants[e];
        if en.agent != "command" {
            continue;
        }
        let sub = |a: &str| {
            a.replace("{race}", &rc.name)
                .replace("{car}", &car_name(&en.name))
                .replace("{endpoint}", &endpoint)
        };
        let args: Vec<String> = en.command.iter().map(|a| sub(a)).collect();
        let elog = std::fs::File::create(dir.join(format!("{}.log", car_name(&en.name))))?;
        match Command::new(&args[0])
            .args(&args[1..])
            .stdout(Stdio::null())
            .stderr(elog)
            .spawn()
        {
            Ok(ch) => externals.push(ch),
            Err(e) => tracing::warn!("{}: cannot start {:?}: {e}", en.name, args[0]),
        }
    }
    let limit = Duration::from_secs_f64(c.time_limit * 4.0 + c.start_timeout_s + 120.0);
    let start = Instant::now();
    let status = loop {
        if let Some(st) = race.try_wait()? {
            break st;
        }
        if start.elapsed() > limit {
            let _ = race.kill();
            bail!("the race did not end within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    for mut ch in externals {
        let _ = ch.kill();
        let _ = ch.wait();
    }
    if !status.success() {
        let log = std::fs::read_to_string(dir.join("race.log")).unwrap_or_default();
        let last = log
            .lines()
            .rev()
            .find(|l| !l.trim().is_empty())
            .unwrap_or("");
        bail!("paddock race failed: {last}");
    }
    let text = std::fs::read_to_string(dir.join("results.json"))?;
    Ok(serde_json::from_str(&text)?)
}

/// One entrant's row of one race.
#[derive(Debug, Clone, Serialize, Deserialize, Default)]
pub struct Row {
    pub race: String,
    pub event: String,
    pub track: String,
    pub entrant: String,
    pub grid: usize,
    pub laps: u32,
    pub laps_completed: u32,
    pub lap_times: Vec<f64>,
    pub finished: bool,
    pub dnf: bool,
    pub dnf_reason: Option<String>,
    pub position: usize,
    pub collisions: u32,
    pub car_contacts: u32,
    pub overtakes: u32,
    pub abs_mean_steer_rate: f64,
    pub mean_abs_steer_rate: f64,
    pub missed_deadlines: u64,
    pub cbf_changed: Option<u64>,
    pub compute_us_p50: Option<f64>,
    pub compute_us_p99: Option<f64>,
}

fn rows_of(c: &TournamentConfig, s: &Scheduled, res: &Result<Value>) -> Vec<Row> {
    s.grid
        .iter()
        .enumerate()
        .map(|(g, &e)| {
            let en = &c.entrants[e];
            let mut row = Row {
                race: s.name.clone(),
                event: s.event.into(),
                track: s.track.clone(),
                entrant: en.name.clone(),
                grid: g + 1,
                laps: s.laps,
                position: s.grid.len(),
                dnf: true,
                ..Default::default()
            };
            match res {
                Err(e) => row.dnf_reason = Some(format!("{e:#}")),
                Ok(v) => {
                    let car = v["cars"]
                        .as_array()
                        .and_then(|cs| cs.iter().find(|x| x["car"] == car_name(&en.name).as_str()));
                    let Some(x) = car else {
                        row.dnf_reason = Some("not in the results".into());
                        return row;
                    };
                    let f = |k: &str| x[k].as_f64().unwrap_or(0.0);
                    row.laps_completed = x["laps_completed"].as_u64().unwrap_or(0) as u32;
                    row.lap_times =
                        serde_json::from_value(x["lap_times"].clone()).unwrap_or_default();
                    row.finished = x["finished"].as_bool().unwrap_or(false);
                    row.dnf = !row.finished;
                    if row.dnf {
                        row.dnf_reason = Some(
                            if row.laps_completed == 0
                                && x["progress_m"].as_f64().unwrap_or(0.0) < 1.0
                            {
                                "never drove (crashed or never joined)".into()
                            } else {
                                "did not finish".into()
                            },
                        );
                    }
                    row.position = x["position"].as_u64().unwrap_or(s.grid.len() as u64) as usize;
                    row.collisions = f("collisions") as u32;
                    row.car_contacts = f("car_contacts") as u32;
                    row.overtakes = f("overtakes") as u32;
                    row.abs_mean_steer_rate = f("abs_mean_steer_rate");
                    row.mean_abs_steer_rate = f("mean_abs_steer_rate");
                    row.missed_deadlines = f("missed_deadlines") as u64;
                    let st = &x["agent_stats"];
                    row.compute_us_p50 = st["policy_us_p50"].as_f64();
                    row.compute_us_p99 = st["policy_us_p99"].as_f64();
                    row.cbf_changed = st["policy"]["cbf_changed"].as_u64();
                }
            }
            row
        })
        .collect()
}

/// Runs the tournament; returns every row (races in schedule order).
pub fn run_races(
    c: &TournamentConfig,
    out: &Path,
    jobs: usize,
    quiet: bool,
) -> Result<(Vec<Scheduled>, Vec<Row>)> {
    let races = schedule(c);
    let bar = crate::progress::bar(races.len() as u64, quiet, "races");
    let next = Arc::new(Mutex::new(0usize));
    let running: Arc<Mutex<BTreeMap<usize, String>>> = Arc::default();
    let results: Arc<Mutex<Vec<Option<Vec<Row>>>>> = Arc::new(Mutex::new(vec![None; races.len()]));
    std::thread::scope(|sc| {
        for _ in 0..jobs.max(1) {
            sc.spawn(|| loop {
                let i = {
                    let mut n = next.lock().unwrap_or_else(|e| e.into_inner());
                    let i = *n;
                    *n += 1;
                    i
                };
                let Some(s) = races.get(i) else { break };
                running
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .insert(i, s.name.clone());
                let names =
                    |r: &BTreeMap<usize, String>| r.values().cloned().collect::<Vec<_>>().join(" ");
                bar.set_message(names(&running.lock().unwrap_or_else(|e| e.into_inner())));
                let res = run_race(c, s, &out.join("races").join(&s.name));
                if let Err(e) = &res {
                    bar.println(format!("{}: {e:#}", s.name));
                }
                results.lock().unwrap_or_else(|e| e.into_inner())[i] = Some(rows_of(c, s, &res));
                let mut r = running.lock().unwrap_or_else(|e| e.into_inner());
                r.remove(&i);
                bar.set_message(names(&r));
                bar.inc(1);
            });
        }
    });
    bar.finish_and_clear();
    let rows = Arc::try_unwrap(results)
        .map_err(|_| anyhow::anyhow!("workers still hold the results"))?
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .into_iter()
        .flatten()
        .flatten()
        .collect();
    Ok((races, rows))
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

fn std_dev(v: &[f64]) -> f64 {
    if v.len() < 2 {
        return 0.0;
    }
    let m = mean(v);
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
}

/// An entrant's metrics over a set of rows.
pub fn metrics(rows: &[&Row]) -> Value {
    let laps: Vec<f64> = rows
        .iter()
        .flat_map(|r| r.lap_times.iter().copied())
        .collect();
    let runs = rows.len().max(1) as f64;
    let scheduled: u32 = rows.iter().map(|r| r.laps).sum();
    let done: u32 = rows.iter().map(|r| r.laps_completed.min(r.laps)).sum();
    let p50: Vec<f64> = rows.iter().filter_map(|r| r.compute_us_p50).collect();
    let p99: Vec<f64> = rows.iter().filter_map(|r| r.compute_us_p99).collect();
    let cbf: Vec<u64> = rows.iter().filter_map(|r| r.cbf_changed).collect();
    json!({
        "runs": rows.len(),
        "lap_time_mean_s": mean(&laps),
        "lap_time_std_s": std_dev(&laps),
        "lap_time_best_s": laps.iter().copied().fold(f64::NAN, f64::min),
        "laps": laps.len(),
        "collisions_per_run": rows.iter().map(|r| r.collisions as f64).sum::<f64>() / runs,
        "steer_rate_abs_of_mean_rad_s": mean(&rows.iter().map(|r| r.abs_mean_steer_rate).collect::<Vec<_>>()),
        "steer_rate_mean_of_abs_rad_s": mean(&rows.iter().map(|r| r.mean_abs_steer_rate).collect::<Vec<_>>()),
        "completion_rate": if scheduled == 0 { 0.0 } else { done as f64 / scheduled as f64 },
        "dnf": rows.iter().filter(|r| r.dnf).count(),
        "missed_deadlines": rows.iter().map(|r| r.missed_deadlines).sum::<u64>(),
        "cbf_changed": if cbf.is_empty() { Value::Null } else { json!(cbf.iter().sum::<u64>()) },
        "compute_us_p50": if p50.is_empty() { Value::Null } else { json!(mean(&p50)) },
        "compute_us_p99": if p99.is_empty() { Value::Null } else { json!(p99.iter().copied().fold(0.0, f64::max)) },
    })
}

/// Elo ratings from the head-to-head races, in schedule order: every pair
/// of entrants in a race is one game (the better finishing position wins;
/// DNF finishes behind every finisher). K = 32, start 1500.
pub fn elo(entrants: &[Entrant], races: &[Scheduled], rows: &[Row]) -> BTreeMap<String, f64> {
    let mut r: BTreeMap<String, f64> = entrants.iter().map(|e| (e.name.clone(), 1500.0)).collect();
    for s in races.iter().filter(|s| s.event == "head_to_head") {
        let rr: Vec<&Row> = rows.iter().filter(|x| x.race == s.name).collect();
        let before = r.clone();
        for a in &rr {
            for b in &rr {
                if a.entrant == b.entrant {
                    continue;
                }
                let key = |x: &Row| (x.dnf, x.position);
                let score = match key(a).cmp(&key(b)) {
                    std::cmp::Ordering::Less => 1.0,
                    std::cmp::Ordering::Equal => 0.5,
                    std::cmp::Ordering::Greater => 0.0,
                };
                let (ra, rb) = (before[&a.entrant], before[&b.entrant]);
                let expected = 1.0 / (1.0 + 10f64.powf((rb - ra) / 400.0));
                *r.get_mut(&a.entrant).expect("entrant") += 32.0 * (score - expected) / 2.0;
            }
        }
    }
    r
}

/// Everything the report shows, as results.json holds it.
pub fn summarise(c: &TournamentConfig, races: &[Scheduled], rows: &[Row]) -> Value {
    let ratings = elo(&c.entrants, races, rows);
    let mut entrants = Vec::new();
    for e in &c.entrants {
        let mine: Vec<&Row> = rows.iter().filter(|r| r.entrant == e.name).collect();
        let tt: Vec<&Row> = mine
            .iter()
            .copied()
            .filter(|r| r.event == "time_trial")
            .collect();
        let h2h: Vec<&Row> = mine
            .iter()
            .copied()
            .filter(|r| r.event == "head_to_head")
            .collect();
        let per_track: BTreeMap<String, Value> = c
            .tracks
            .iter()
            .map(|t| {
                let rs: Vec<&Row> = tt.iter().copied().filter(|r| &r.track == t).collect();
                (t.clone(), metrics(&rs))
            })
            .collect();
        let positions: Vec<f64> = h2h.iter().map(|r| r.position as f64).collect();
        entrants.push(json!({
            "name": e.name,
            "agent": e.agent,
            "params": e.params,
            "time_trial": metrics(&tt),
            "time_trial_per_track": per_track,
            "head_to_head": {
                "races": h2h.len(),
                "wins": h2h.iter().filter(|r| r.position == 1 && !r.dnf).count(),
                "mean_position": mean(&positions),
                "overtakes": h2h.iter().map(|r| r.overtakes).sum::<u32>(),
                "car_contacts": h2h.iter().map(|r| r.car_contacts).sum::<u32>(),
                "metrics": metrics(&h2h),
                "elo": ratings[&e.name],
            },
            "overall": metrics(&mine),
        }));
    }
    // Standings: completion first, then time-trial lap time, then Elo.
    let mut order: Vec<usize> = (0..entrants.len()).collect();
    let key = |i: usize| {
        let e = &entrants[i];
        let comp = e["overall"]["completion_rate"].as_f64().unwrap_or(0.0);
        let lap = e["time_trial"]["lap_time_mean_s"]
            .as_f64()
            .unwrap_or(f64::INFINITY);
        let lap = if lap.is_nan() { f64::INFINITY } else { lap };
        (
            -comp,
            lap,
            -e["head_to_head"]["elo"].as_f64().unwrap_or(0.0),
        )
    };
    order.sort_by(|&a, &b| {
        let (ka, kb) = (key(a), key(b));
        ka.0.total_cmp(&kb.0)
            .then(ka.1.total_cmp(&kb.1))
            .then(ka.2.total_cmp(&kb.2))
    });
    let standings: Vec<Value> = order
        .iter()
        .enumerate()
        .map(|(rank, &i)| json!({"rank": rank + 1, "name": entrants[i]["name"]}))
        .collect();
    json!({
        "name": c.name,
        "tracks": c.tracks,
        "standings": standings,
        "entrants": entrants,
        "races": races,
        "rows": rows,
    })
}

pub fn run(a: TournamentArgs) -> Result<()> {
    let c = TournamentConfig::load(&a.config)?;
    let out = a.out.clone().unwrap_or_else(|| {
        let mut d = crate::sim::default_run_dir();
        d.set_file_name(format!(
            "{}-tournament",
            d.file_name().and_then(|s| s.to_str()).unwrap_or("run")
        ));
        d
    });
    let jobs = a.jobs.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let text = std::fs::read_to_string(&a.config)?;
    let summary = run_tournament(&c, &text, &out, jobs, a.quiet, None)?;
    crate::report::print_standings(&summary);
    println!("report: {}", out.join("index.html").display());
    Ok(())
}

/// Runs a tournament and writes its report to `out`; `paper` adds the
/// paper's tables beside ours.
pub fn run_tournament(
    c: &TournamentConfig,
    config_text: &str,
    out: &Path,
    jobs: usize,
    quiet: bool,
    paper: Option<Value>,
) -> Result<Value> {
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create", out.display()))?;
    let started = Instant::now();
    let (races, rows) = run_races(c, out, jobs, quiet)?;
    let mut summary = summarise(c, &races, &rows);
    summary["provenance"] =
        crate::report::provenance(config_text, c.seed, started.elapsed().as_secs_f64(), jobs);
    if let Some(p) = paper {
        summary["paper"] = p;
    }
    crate::report::write(c, &summary, out)?;
    Ok(summary)
}
