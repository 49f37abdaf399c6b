//! `paddock bench realtime --races R --cars C`: R real-time races at once,
//! each an arena (a thread of this process with its own Zenoh session
//! listening on loopback) and C FTG agent processes, for `--seconds` of
//! race time at the race's rate (100 Hz). A tick is **late** when it
//! starts more than [`crate::arena::LATE`] (1 ms) after its due time
//! `start + k / rate`; the round trip is from a scan's publish to the
//! arrival of the command echoing its stamp. The largest R x C whose late
//! share stays under 1 % is the machine's real-time capacity.

use crate::arena::{self, ArenaOptions};
use crate::config::{CarConfig, Driver, Mode, RaceConfig};
use crate::local::Children;
use anyhow::{Context, Result};
use serde::Serialize;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use wire::session::{loopback_endpoint, Endpoints};

#[derive(Debug, Clone)]
pub struct RealtimeOptions {
    /// The `paddock` binary (the agents).
    pub exe: PathBuf,
    pub races: usize,
    pub cars: usize,
    /// Race seconds each race runs.
    pub seconds: f64,
    pub track: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct RealtimeBench {
    pub races: usize,
    pub cars: usize,
    pub rate_hz: f64,
    /// Ticks of all races, and those late.
    pub ticks: u64,
    pub late_ticks: u64,
    /// late_ticks / ticks.
    pub late_share: f64,
    /// The median of the races' round-trip medians, and the largest of
    /// their 99th percentiles.
    pub round_trip_us_p50: f64,
    pub round_trip_us_p99: f64,
    /// Ticks a race actually ran per wall second (the median race).
    pub ticks_per_second: f64,
    /// Each race's ticks and late ticks.
    pub per_race: Vec<(u64, u64)>,
}

pub fn run(o: &RealtimeOptions) -> Result<RealtimeBench> {
    let f = bounds::Fields::new("");
    f.int("races", o.races, 1, 64)?;
    f.int("cars", o.cars, 1, crate::config::MAX_CARS)?;
    f.positive("seconds", o.seconds, 3600.0)?;
    let mut children = Children::new();
    let mut arenas = Vec::new();
    for r in 0..o.races {
        let endpoint = loopback_endpoint()?;
        let cfg = RaceConfig {
            name: format!("benchrt{}-{r}", std::process::id()),
            track: o.track.clone(),
            laps: 1000,
            time_limit: o.seconds,
            mode: Mode::Realtime,
            cars: (1..=o.cars)
                .map(|i| CarConfig::new(format!("car{i}"), Driver::External))
                .collect(),
            ..RaceConfig::default()
        };
        let prepared = arena::Prepared::new(&cfg)?;
        for c in &cfg.cars {
            let mut cmd = Command::new(&o.exe);
            crate::local::die_with_parent(&mut cmd);
            cmd.args(["agent", "ftg", "--race", &cfg.name, "--car", &c.name])
                .args(["--connect", &endpoint]);
            children.push(
                &format!("{}/{}", cfg.name, c.name),
                cmd.stdout(Stdio::null()).stderr(Stdio::null()).spawn()?,
            );
        }
        let out = super::scratch(&format!("realtime-{r}"));
        let opts = ArenaOptions {
            endpoints: Endpoints::new(vec![endpoint], vec![]),
            out: out.clone(),
            progress: false,
            stop: Default::default(),
            log: false,
            startup_check: None,
            session: None,
        };
        arenas.push(std::thread::spawn(move || {
            let results = arena::run(&prepared, &opts);
            let _ = std::fs::remove_dir_all(&out);
            results
        }));
    }
    let mut per_race = Vec::new();
    let (mut p50s, mut p99, mut tps) = (Vec::new(), 0.0f64, Vec::new());
    for (r, a) in arenas.into_iter().enumerate() {
        let results = a
            .join()
            .map_err(|_| anyhow::anyhow!("race {r}'s arena panicked"))?
            .with_context(|| format!("race {r}"))?;
        let t = results.timing.unwrap_or_default();
        per_race.push((t.ticks, t.late_ticks.unwrap_or(0)));
        if t.round_trip_us_p50.is_finite() {
            p50s.push(t.round_trip_us_p50);
            p99 = p99.max(t.round_trip_us_p99);
        }
        tps.push(t.ticks_per_second);
    }
    drop(children);
    let ticks: u64 = per_race.iter().map(|r| r.0).sum();
    let late: u64 = per_race.iter().map(|r| r.1).sum();
    Ok(RealtimeBench {
        races: o.races,
        cars: o.cars,
        rate_hz: RaceConfig::default().rate_hz,
        ticks,
        late_ticks: late,
        late_share: late as f64 / ticks.max(1) as f64,
        round_trip_us_p50: wire::stats::percentile(&mut p50s, 0.5),
        round_trip_us_p99: p99,
        ticks_per_second: wire::stats::percentile(&mut tps, 0.5),
        per_race,
    })
}
