//! `paddock reproduce [--out DIR] [--quick]`: the paper end to end on
//! built-in defaults.
//!
//! 1. FTG drives the built-in training tracks (`paddock collect`);
//! 2. AttNP, PI-AttNP and Res-MLP train on that data (`paddock train`,
//!    2000 steps, batch 100, Adam 1e-3), two at a time;
//! 3. a tournament on tracks none of them trained on: time trials of FTG,
//!    PI-AttNP, PI-AttNP+CBF, AttNP and Res-MLP (5 laps each, as the paper)
//!    on `icra2025`, the paper's own evaluation track, and on
//!    `paddock_grand` (or the `--tracks` given), the paper's published
//!    weights too when `../shared` has them, and a head-to-head field of the
//!    five on `paddock_grand` (or `--h2h-tracks`);
//!    `icra2025` is raced from (0, 0, 0), where the paper's simulator
//!    starts, and once more under f1tenth_gym's collision rule with its
//!    LiDAR and noise (the paper's simulator), a racing table of its own
//!    (those races in `out/gym/races/`);
//! 4. the report, with the paper's tables beside ours, and a sentence for
//!    each figure more than 2x from the paper's saying what differs.
//!
//! The PI-AttNP trains with the `ftg` control prior, the one the published
//! training code feeds its decoder (see docs/learned.md). `--quick` runs
//! the same pipeline with fewer steps and laps.

use crate::config::{Entrant, EntrantAgent, Format, HeadToHead, TimeTrial, TournamentConfig};
use crate::runner::{run_schedules, Queued, RunOptions};
use crate::schedule::{schedule, Scheduled};
use crate::summary::{ComputeRow, PaperTables, Provenance, RacingRow, Summary, TrainingRow};
use agents::models::{ControlPrior, ModelKind};
use anyhow::{Context, Result};
use race::collect::{collect, CollectConfig};
use std::path::{Path, PathBuf};
use std::time::Instant;
use trainer::offline::{Summary as TrainSummary, TrainConfig};

/// The built-in training tracks (2.2 m wide).
pub const TRAIN_TRACKS: [&str; 3] = ["paddock_ring", "paddock_esses", "paddock_hairpins"];
/// The generated narrow training tracks (`paddock track generate --seed S
/// --length 90 --width 0.9..1.6`), written to `out/tracks/`: without them
/// no training track is narrower than 2.2 m and the learned controllers
/// crash on icra2025 (0.9 to 1.2 m). Never an evaluation track.
pub const NARROW_SEEDS: [u64; 4] = [1, 2, 3, 4];
pub const NARROW_LENGTH: f64 = 90.0;
pub const NARROW_WIDTH: arena::generate::Width = arena::generate::Width { min: 0.9, max: 1.6 };
/// The time-trial tracks: the paper's evaluation track first.
pub const TEST_TRACKS: [&str; 2] = ["icra2025", "paddock_grand"];
/// The head-to-head tracks: five cars abreast need more than icra2025's 0.9 m.
pub const H2H_TRACKS: [&str; 1] = ["paddock_grand"];
/// The collision rule of the evaluation races: a car that touches a wall is
/// put back on the centerline at rest and drives on. With `stop` (at rest
/// where it touched, as f1tenth_gym), two of our controllers never lap
/// icra2025: one is pinned at a hairpin, one turns round and drives the
/// wrong way (docs/tournament.md, "The paper's track").
pub const COLLISION: arena::CollisionPolicy = arena::CollisionPolicy::Respawn;
/// The paper's evaluation track and where its simulator starts the car
/// there (f1tenth_gym_ros's `sim.yaml`: x = 0, y = 0, yaw = 0).
pub const PAPER_TRACK: &str = "icra2025";
pub const PAPER_START: [f64; 3] = [0.0, 0.0, 0.0];
/// The paper's simulator's LiDAR noise (f1tenth_gym's default std, m).
pub const PAPER_NOISE: f64 = 0.01;
/// The evaluation races' logs: scans at 5 Hz (the driven lines and the
/// collisions come from odometry and events), so that the whole run stays
/// under 500 MB; the collected training data keeps every scan.
const LOG: race::config::LogConfig = race::config::LogConfig {
    scan_hz: 5.0,
    odom_hz: 25.0,
    full: false,
};

#[derive(Debug, Clone)]
pub struct ReproduceOptions {
    /// The `paddock` binary (races).
    pub exe: PathBuf,
    pub out: PathBuf,
    /// The same pipeline, smaller: 200 training steps, 1-lap races.
    pub quick: bool,
    pub jobs: usize,
    pub quiet: bool,
    /// Time-trial tracks (built-in names or map files).
    pub tracks: Vec<String>,
    /// Head-to-head tracks.
    pub h2h_tracks: Vec<String>,
    pub collision: arena::CollisionPolicy,
    /// The built-in agents run as threads of each race's process (the
    /// default; the same races as agent processes give, several times
    /// faster: docs/tournament.md).
    pub agents_in_process: bool,
}

impl ReproduceOptions {
    /// The defaults: [`TEST_TRACKS`], [`H2H_TRACKS`], [`COLLISION`].
    pub fn new(exe: PathBuf, out: PathBuf, quick: bool, jobs: usize, quiet: bool) -> Self {
        Self {
            exe,
            out,
            quick,
            jobs,
            quiet,
            tracks: TEST_TRACKS.map(String::from).to_vec(),
            h2h_tracks: H2H_TRACKS.map(String::from).to_vec(),
            collision: COLLISION,
            agents_in_process: true,
        }
    }
}

/// The pipeline's sizes.
struct Plan {
    /// The training tracks: built-in ones, and the seeds of narrow ones.
    wide: &'static [&'static str],
    narrow: &'static [u64],
    collect_laps: u32,
    steps: usize,
    tt_laps: u32,
    h2h_laps: u32,
    rounds: usize,
}

impl Plan {
    fn new(quick: bool) -> Self {
        if quick {
            // Fewer training tracks: the whole run within 100 MB.
            Self {
                wide: &TRAIN_TRACKS[1..2],
                narrow: &NARROW_SEEDS[..2],
                collect_laps: 1,
                steps: 200,
                tt_laps: 1,
                h2h_laps: 1,
                rounds: 1,
            }
        } else {
            Self {
                wide: &TRAIN_TRACKS,
                narrow: &NARROW_SEEDS,
                collect_laps: 2,
                steps: 2000,
                tt_laps: 5,
                h2h_laps: 2,
                rounds: 5,
            }
        }
    }
}

/// The models, each with the control prior it trains with.
const MODELS: [(ModelKind, ControlPrior); 3] = [
    (ModelKind::Pinp, ControlPrior::Ftg),
    (ModelKind::Attnp, ControlPrior::MaxGapAngle),
    (ModelKind::Resmlp, ControlPrior::MaxGapAngle),
];

/// The published weights, when `../shared/reference/weights` is beside us.
fn published_weights() -> Option<PathBuf> {
    let candidates = [
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/reference/weights"),
        PathBuf::from("../shared/reference/weights"),
    ];
    candidates
        .into_iter()
        .find(|p| p.join("pinp_model_weights.pth").exists())
        .and_then(|p| p.canonicalize().ok())
}

/// The `+CBF` filter of reproduce's `PI-AttNP+CBF`: the footprint filter;
/// the paper's races as `PI-AttNP+CBF (paper)` (docs/learned.md says why).
pub const CBF: &str = "footprint";

fn params(pairs: &[(&str, &Path)], cbf: Option<&str>) -> toml::Table {
    let mut t: toml::Table = pairs
        .iter()
        .map(|(k, p)| (k.to_string(), toml::Value::String(p.display().to_string())))
        .collect();
    if let Some(filter) = cbf {
        t.insert("cbf".into(), toml::Value::String(filter.into()));
    }
    t
}

/// Writes the narrow training tracks of `seeds` to `dir`; their folders.
fn narrow_tracks(dir: &Path, seeds: &[u64]) -> Result<Vec<String>> {
    seeds
        .iter()
        .map(|&seed| {
            let name = format!("narrow{seed}");
            let (track, _) = arena::generate::generate(&name, seed, NARROW_LENGTH, NARROW_WIDTH)
                .map_err(anyhow::Error::msg)?;
            let folder = dir.join(&name);
            arena::generate::write_track(&track, &folder)
                .with_context(|| format!("{}: cannot write", folder.display()))?;
            Ok(folder.display().to_string())
        })
        .collect()
}

/// Trains the three models, as many at a time as `jobs` (up to 3).
fn train_models(out: &Path, data: &Path, steps: usize, jobs: usize) -> Result<Vec<TrainSummary>> {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    let configs: Vec<TrainConfig> = MODELS
        .iter()
        .map(|&(m, prior)| TrainConfig {
            steps,
            control_prior: prior,
            ..TrainConfig::new(
                m,
                vec![data.to_path_buf()],
                out.join("models").join(m.name()),
            )
        })
        .collect();
    let mut done = Vec::new();
    for chunk in configs.chunks(jobs.clamp(1, 3)) {
        let results: Vec<Result<TrainSummary>> = std::thread::scope(|sc| {
            let hs: Vec<_> = chunk
                .iter()
                .map(|c| {
                    sc.spawn(move || trainer::offline::run(c, &indicatif::ProgressBar::hidden()))
                })
                .collect();
            hs.into_iter()
                .map(|h| {
                    h.join()
                        .unwrap_or_else(|_| Err(anyhow::anyhow!("training panicked")))
                })
                .collect()
        });
        for (c, r) in chunk.iter().zip(results) {
            done.push(r.with_context(|| format!("training {}", c.model))?);
        }
    }
    Ok(done)
}

/// The five controllers of the paper (the count returned), the paper's
/// own filter on ours, then the published weights.
fn entrants(out: &Path) -> (Vec<Entrant>, usize) {
    let w = |m: &str| out.join("models").join(m).join("weights.safetensors");
    let trained = |name: &str, agent, m: &str, cbf: Option<&str>| Entrant {
        training: Some(out.join("models").join(m)),
        ..Entrant::new(name, agent, params(&[("weights", &w(m))], cbf))
    };
    let mut es = vec![
        Entrant::new("FTG", EntrantAgent::Ftg, Default::default()),
        trained("PI-AttNP", EntrantAgent::Pinp, "pinp", None),
        trained("PI-AttNP+CBF", EntrantAgent::Pinp, "pinp", Some(CBF)),
        trained("AttNP", EntrantAgent::Attnp, "attnp", None),
        trained("Res-MLP", EntrantAgent::Resmlp, "resmlp", None),
    ];
    let paper = es.len();
    es.push(trained(
        PAPER_CBF,
        EntrantAgent::Pinp,
        "pinp",
        Some("paper"),
    ));
    if let Some(pw) = published_weights() {
        let prior = pw.join("np_prior_weights.pth");
        let pinp = pw.join("pinp_model_weights.pth");
        es.extend([
            Entrant::new(
                "PI-AttNP+CBF (published)",
                EntrantAgent::Pinp,
                params(
                    &[("weights", &pinp), ("prior_weights", &prior)],
                    Some("paper"),
                ),
            ),
            Entrant::new(
                "AttNP (published)",
                EntrantAgent::Attnp,
                params(&[("weights", &pw.join("attnp_model_weights.pth"))], None),
            ),
            Entrant::new(
                "Res-MLP (published)",
                EntrantAgent::Resmlp,
                params(&[("weights", &pw.join("mlp_model_weights.pth"))], None),
            ),
        ]);
    }
    (es, paper)
}

/// Time trials of every entrant, then a head-to-head field of the paper's
/// five; the summary of both.
fn race_all(
    o: &ReproduceOptions,
    plan: &Plan,
    say: &dyn Fn(&str),
) -> Result<(Summary, Option<Summary>)> {
    let (entrants, paper_entrants) = entrants(&o.out);
    let cfg = TournamentConfig {
        mode: None,
        deadline_ms: None,
        workers: None,
        name: if o.quick {
            "reproduce-quick"
        } else {
            "reproduce"
        }
        .into(),
        seed: 0,
        tracks: o.tracks.clone(),
        entrants,
        time_trial: Some(TimeTrial { laps: plan.tt_laps }),
        head_to_head: None,
        time_limit: 200.0 * plan.tt_laps as f64,
        noise_std: None,
        lidar_model: None,
        start_timeout_s: 30.0,
        collision: o.collision,
        log: LOG,
        // The paper's track from its simulator's start pose, exactly.
        starts: o
            .tracks
            .iter()
            .filter(|t| t.as_str() == PAPER_TRACK)
            .map(|t| (t.clone(), PAPER_START))
            .collect(),
    };
    cfg.validate()?;
    if cfg.entrants.len() > paper_entrants {
        say("the paper's published weights are here: they race too");
    }
    say(&format!(
        "time trials: {} entrants, {} laps of {}",
        cfg.entrants.len(),
        plan.tt_laps,
        o.tracks.join(", ")
    ));
    // Races land in out/races/, where the report reads the logs.
    let run = RunOptions {
        exe: o.exe.clone(),
        out: o.out.clone(),
        jobs: o.jobs,
        quiet: o.quiet,
        before_race: None,
        zenoh_config: None,
        abort: None,
        key_suffix: None,
        agents_in_process: o.agents_in_process,
        pin: false,
        router: None,
    };
    // The paper's track raced as the paper's simulator races it: under
    // f1tenth_gym's collision rule, with its LiDAR and noise, a table of its own.
    let gym = if o.collision != arena::CollisionPolicy::Gym
        && o.tracks.iter().any(|t| t == PAPER_TRACK)
    {
        let g = TournamentConfig {
            name: format!("{}-gym", cfg.name),
            tracks: vec![PAPER_TRACK.to_string()],
            collision: arena::CollisionPolicy::Gym,
            lidar_model: Some(arena::LidarModel::Gym),
            noise_std: Some(PAPER_NOISE),
            // The paper's five and the paper's filter: its table's rows.
            entrants: cfg.entrants[..=paper_entrants].to_vec(),
            // A car f1tenth_gym's rule pins against a wall makes no lap:
            // 60 s a lap is half as much again as the paper's 40 s.
            time_limit: 60.0 * plan.tt_laps as f64,
            // Scans at 1 Hz: its table is read from the results, and pinned
            // cars log to the time limit (the whole run stays in budget).
            log: race::config::LogConfig {
                scan_hz: 1.0,
                ..LOG
            },
            ..cfg.clone()
        };
        g.validate()?;
        say(&format!(
            "time trials under f1tenth_gym's rule: {} entrants, {} laps of {PAPER_TRACK}",
            g.entrants.len(),
            plan.tt_laps
        ));
        // Its races land in out/gym/races/ (their names are the main
        // time trials' own).
        let gym_run = RunOptions {
            exe: o.exe.clone(),
            out: o.out.join("gym"),
            jobs: o.jobs,
            quiet: o.quiet,
            before_race: None,
            zenoh_config: None,
            abort: None,
            key_suffix: None,
            agents_in_process: o.agents_in_process,
            pin: false,
            router: None,
        };
        Some((g, gym_run))
    } else {
        None
    };
    let h2h = TournamentConfig {
        mode: None,
        deadline_ms: None,
        workers: None,
        tracks: o.h2h_tracks.clone(),
        entrants: cfg.entrants[..paper_entrants].to_vec(),
        time_trial: None,
        head_to_head: Some(HeadToHead {
            laps: plan.h2h_laps,
            format: Format::Field,
            rounds: plan.rounds,
        }),
        time_limit: 200.0 * plan.h2h_laps as f64,
        starts: cfg
            .starts
            .iter()
            .filter(|(t, _)| o.h2h_tracks.contains(t))
            .map(|(t, s)| (t.clone(), *s))
            .collect(),
        ..cfg.clone()
    };
    say(&format!(
        "head-to-head: a field of {paper_entrants}, {} round(s) of {} lap(s) on {}",
        plan.rounds,
        plan.h2h_laps,
        o.h2h_tracks.join(", ")
    ));
    if !o.h2h_tracks.is_empty() {
        h2h.validate()?;
    }
    // Every race from one queue, the longest first, so that no slot idles
    // between one table's races and the next while a long race runs alone.
    let tt_races = schedule(&cfg);
    let h2h_races = if o.h2h_tracks.is_empty() {
        Vec::new()
    } else {
        schedule(&h2h)
    };
    let gym_races = gym.as_ref().map(|(g, _)| schedule(g)).unwrap_or_default();
    let mut queued = vec![
        Queued {
            config: &cfg,
            races: &tt_races,
            run: &run,
        },
        Queued {
            config: &h2h,
            races: &h2h_races,
            run: &run,
        },
    ];
    if let Some((g, gym_run)) = &gym {
        queued.push(Queued {
            config: g,
            races: &gym_races,
            run: gym_run,
        });
    }
    let order = longest_first(&queued);
    let mut rows = run_schedules(&queued, &order, o.jobs);
    let gym_rows = if gym.is_some() {
        rows.pop().unwrap_or_default()
    } else {
        Vec::new()
    };
    let gym = gym
        .as_ref()
        .map(|(g, _)| crate::summary::summarise(g, &gym_races, &gym_rows));
    let h2h_rows = rows.pop().unwrap_or_default();
    let mut rows = rows.pop().unwrap_or_default();
    rows.extend(h2h_rows);
    let mut races = tt_races;
    races.extend(h2h_races);
    let mut tracks = cfg.tracks.clone();
    tracks.extend(
        h2h.tracks
            .iter()
            .filter(|t| !cfg.tracks.contains(t))
            .cloned(),
    );
    let full = TournamentConfig {
        mode: None,
        deadline_ms: None,
        workers: None,
        head_to_head: h2h.head_to_head.clone(),
        tracks,
        ..cfg
    };
    Ok((crate::summary::summarise(&full, &races, &rows), gym))
}

/// The queue's order: every race by its work, the longest first (sim
/// metres, lap length times laps, times its processes: cars and arena).
fn longest_first(queued: &[Queued]) -> Vec<(usize, usize)> {
    let mut lengths = std::collections::BTreeMap::new();
    let mut work = |s: &Scheduled| {
        let len = *lengths.entry(s.track.clone()).or_insert_with(|| {
            arena::resolve_track(&s.track)
                .map(|t| t.centerline.length())
                .unwrap_or(100.0)
        });
        len * s.laps as f64 * (s.grid.len() + 1) as f64
    };
    let mut order: Vec<(f64, usize, usize)> = queued
        .iter()
        .enumerate()
        .flat_map(|(t, q)| q.races.iter().enumerate().map(move |(i, s)| (t, i, s)))
        .map(|(t, i, s)| (work(s), t, i))
        .collect();
    order.sort_by(|a, b| b.0.total_cmp(&a.0));
    order.into_iter().map(|(_, t, i)| (t, i)).collect()
}

pub fn run(o: &ReproduceOptions) -> Result<Summary> {
    let started = Instant::now();
    std::fs::create_dir_all(&o.out)
        .with_context(|| format!("{}: cannot create", o.out.display()))?;
    let o = &ReproduceOptions {
        out: o.out.canonicalize()?,
        ..o.clone()
    };
    let plan = Plan::new(o.quick);
    let say = |m: &str| {
        if !o.quiet {
            eprintln!("[{:>6.1} s] {m}", started.elapsed().as_secs_f64());
        }
    };
    let mut tracks: Vec<String> = plan.wide.iter().map(|s| s.to_string()).collect();
    tracks.extend(narrow_tracks(&o.out.join("tracks"), plan.narrow)?);
    say(&format!("collecting FTG data on {}", train_tracks(&plan)));
    let data = o.out.join("data");
    let collected = collect(
        &CollectConfig {
            tracks,
            laps: plan.collect_laps,
            out: data.clone(),
            cars: 1,
            seed: 0,
            time_limit: 600.0,
        },
        true,
    )?;
    say(&format!(
        "training PI-AttNP, AttNP and Res-MLP, {} steps each",
        plan.steps
    ));
    let trained = train_models(&o.out, &data, plan.steps, o.jobs)?;
    if !o.quiet {
        trainer::offline::print_summary(&trained);
    }
    let (mut summary, gym) = race_all(o, &plan, &say)?;
    summary.paper = Some(paper_tables(
        &summary,
        gym.as_ref(),
        &trained,
        &o.tracks,
        o.collision,
    )?);
    summary.training = trained;
    summary.collected = collected;
    summary.provenance = Provenance::here(
        &describe(o, &plan),
        0,
        started.elapsed().as_secs_f64(),
        o.jobs,
    );
    crate::report::write(&summary, &o.out)?;
    say(&format!("done in {:.0} s", started.elapsed().as_secs_f64()));
    Ok(summary)
}

/// The training tracks, as the report names them.
fn train_tracks(p: &Plan) -> String {
    let narrow: Vec<String> = p.narrow.iter().map(|s| format!("narrow{s}")).collect();
    format!(
        "{}, {} (generated: {NARROW_LENGTH} m, {}..{} m wide, in tracks/)",
        p.wide.join(", "),
        narrow.join(", "),
        NARROW_WIDTH.min,
        NARROW_WIDTH.max
    )
}

fn describe(o: &ReproduceOptions, p: &Plan) -> String {
    format!(
        "paddock reproduce{}\ncollect: {} laps on {}\ntrain: {} steps, batch 100, Adam 1e-3, seed 0; PI-AttNP control prior ftg\nPI-AttNP+CBF: the {CBF} filter; {PAPER_CBF}: the paper's\ntime trials: {} laps of {} (collision: {}; {PAPER_TRACK} from (0, 0, 0), and under f1tenth_gym's rule and LiDAR unless that is the rule)\nhead-to-head: field, {} round(s), {} lap(s) on {}\n",
        if o.quick { " --quick" } else { "" },
        p.collect_laps,
        train_tracks(p),
        p.steps,
        p.tt_laps,
        o.tracks.join(", "),
        o.collision,
        p.rounds,
        p.h2h_laps,
        o.h2h_tracks.join(", ")
    )
}

/// The label of the racing table under f1tenth_gym's rule.
pub const GYM_TABLE: &str = "icra2025 (gym rule and LiDAR, noise 0.01 m)";

/// One racing row of ours beside the paper's.
fn racing_row(s: &Summary, name: &str, track: &str, label: &str) -> Option<RacingRow> {
    let &(_, ttf, collisions, rate) = PAPER_RACING.iter().find(|p| p.0 == name)?;
    let m = s
        .entrant(name)
        .and_then(|e| e.time_trial_per_track.get(track).cloned())
        .unwrap_or_default();
    Some(RacingRow {
        name: name.into(),
        track: label.into(),
        paper_ttf: ttf,
        paper_collisions: collisions,
        paper_steer_rate: rate,
        ours_lap: m.lap_time_mean_s,
        ours_collisions: m.collisions_per_run,
        ours_steer_rate: m.steer_rate_abs_of_mean_rad_s,
        ours_steer_rate_abs: m.steer_rate_mean_of_abs_rad_s,
        ours_completion: m.completion_rate,
    })
}

/// A sentence for each racing row where ours and the paper's collisions or
/// lap time differ by more than 2x: what differs, as far as it is known.
fn racing_notes(rows: &[RacingRow], rule: arena::CollisionPolicy) -> Vec<String> {
    let far = |a: f64, b: f64| {
        let (lo, hi) = (a.min(b), a.max(b));
        hi > 0.0 && (lo <= 0.0 || hi / lo > 2.0)
    };
    let mut notes = Vec::new();
    // The paper's figures are of its track: only there is a difference
    // worth a sentence.
    for r in rows
        .iter()
        .filter(|r| r.track == PAPER_TRACK || r.track == GYM_TABLE)
    {
        let gym = r.track == GYM_TABLE || rule == arena::CollisionPolicy::Gym;
        let how = if gym {
            "under f1tenth_gym's own rule (time to collision on its ray-marched scan, then speed, yaw, yaw rate and slip set to 0), from (0, 0, 0) as the paper's simulator starts"
                .to_string()
        } else {
            format!("under Paddock's {rule} rule (footprint against walls) from (0, 0, 0), where the paper's simulator counts f1tenth_gym's time-to-collision events and stops the car")
        };
        let collisions = r.ours_collisions;
        if collisions.is_finite() && far(collisions, r.paper_collisions) {
            notes.push(format!(
                "{} on {}: {collisions:.1} collisions per run against the paper's {:.1}, {how}; both count a contact once however long it lasts, the paper's over its five recorded laps.",
                r.name, r.track, r.paper_collisions
            ));
        }
        let lap = r.ours_lap;
        if lap.is_finite() && far(lap, r.paper_ttf) {
            notes.push(format!(
                "{} on {}: {lap:.1} s a lap against the paper's {:.1} s TTF (its mean lap time), {how}.",
                r.name, r.track, r.paper_ttf
            ));
        } else if !lap.is_finite() {
            notes.push(format!(
                "{} on {}: no lap completed (the paper: {:.1} s), {how}.",
                r.name, r.track, r.paper_ttf
            ));
        }
    }
    notes
}

/// Where f1tenth_gym's own run of the paper's FTG from (0, 0, 0) on
/// icra2025 stays pinned (`../shared/maps/README.md`).
pub const GYM_FTG_PINNED: [f64; 2] = [24.2, 8.3];

/// What FTG did on icra2025 under f1tenth_gym's rule, beside what
/// f1tenth_gym's own run did.
fn gym_ftg_note(g: &Summary) -> Option<String> {
    let rows: Vec<_> = g
        .rows
        .iter()
        .filter(|r| r.entrant == "FTG" && r.track == PAPER_TRACK)
        .collect();
    let first = rows.first()?;
    let laps: u32 = rows.iter().map(|r| r.laps_completed).sum();
    let collisions: u32 = rows.iter().map(|r| r.collisions).sum();
    let stay = rows
        .iter()
        .filter_map(|r| r.longest_stay)
        .max_by(|a, b| a.seconds.total_cmp(&b.seconds));
    let [px, py] = GYM_FTG_PINNED;
    let stay = match stay {
        Some(s) => format!(
            "its longest stop: {:.1} s within 0.25 m of ({:.2}, {:.2}) from {:.1} s, {:.2} m from where f1tenth_gym's run stays",
            s.seconds,
            s.x,
            s.y,
            s.from_s,
            (s.x - px).hypot(s.y - py)
        ),
        None => "where it stopped is not in its results".into(),
    };
    Some(format!(
        "FTG on {}, a {}-lap time trial: {laps} laps, {collisions} collisions; {stay}. f1tenth_gym's own run of the paper's FTG from (0, 0, 0) (../shared/maps/README.md): pinned against the wall near ({px}, {py}), hundreds of collisions, no lap in 900 s.",
        GYM_TABLE, first.laps
    ))
}

/// The paper's three tables with our figures beside them.
fn paper_tables(
    summary: &Summary,
    gym: Option<&Summary>,
    trained: &[TrainSummary],
    tracks: &[String],
    rule: arena::CollisionPolicy,
) -> Result<PaperTables> {
    let tt = |n: &str| {
        summary
            .entrant(n)
            .map(|e| e.time_trial.clone())
            .unwrap_or_default()
    };
    let obs = race::bench::policy::simulated_observations(
        race::config::RaceConfig::default().track.as_str(),
        2000,
    )?;
    let (cbf_us, _) = race::bench::policy::cbf_alone(&obs, agents::cbf::CbfSolver::ClosedForm);
    let mut compute: Vec<ComputeRow> = [("PI-AttNP", 3.414), ("AttNP", 3.219), ("Res-MLP", 3.107)]
        .iter()
        .map(|&(n, ms)| ComputeRow {
            name: n.into(),
            paper_ms: ms,
            ours_us_p50: tt(n).compute_us_p50,
            ours_us_p99: tt(n).compute_us_p99,
        })
        .collect();
    compute.push(ComputeRow {
        name: "CBF (closed form)".into(),
        paper_ms: 0.096,
        ours_us_p50: Some(cbf_us),
        ours_us_p99: None,
    });
    let training = [
        ("PI-AttNP", ModelKind::Pinp, 0.00032, -2.6600),
        ("AttNP", ModelKind::Attnp, 0.02005, -1.06039),
        ("Res-MLP", ModelKind::Resmlp, 0.01719, -2.15674),
    ]
    .iter()
    .map(|&(n, k, mae, nll)| {
        let s = trained.iter().find(|s| s.model == k.name());
        TrainingRow {
            name: n.into(),
            paper_mae: mae,
            paper_nll: nll,
            ours_mae: s.map(|s| s.lowest_train_mae),
            ours_nll: s.map(|s| s.lowest_train_nll),
            ours_val_mae: s.map(|s| s.final_val_mae),
        }
    })
    .collect();
    // The paper's table beside ours on each time-trial track, then on its
    // own track under its simulator's rule.
    let mut racing: Vec<RacingRow> = tracks
        .iter()
        .flat_map(|t| {
            PAPER_RACING
                .iter()
                .filter_map(move |p| racing_row(summary, p.0, t, t))
        })
        .collect();
    if let Some(g) = gym {
        racing.extend(
            PAPER_RACING
                .iter()
                .filter_map(|p| racing_row(g, p.0, PAPER_TRACK, GYM_TABLE)),
        );
    }
    let mut notes = racing_notes(&racing, rule);
    notes.extend(gym.and_then(gym_ftg_note));
    Ok(PaperTables {
        compute,
        training,
        racing,
        notes,
    })
}

/// The paper's own filter on the reproduce-trained PI-AttNP.
pub const PAPER_CBF: &str = "PI-AttNP+CBF (paper)";

/// The paper's racing table: controller, TTF (s), collisions per run,
/// |mean dδ/dt| (rad/s).
pub const PAPER_RACING: [(&str, f64, f64, f64); 6] = [
    ("FTG", 40.3, 0.4, 0.010288),
    ("PI-AttNP", 40.4, 0.4, 0.004262),
    ("PI-AttNP+CBF", 40.6, 0.2, 0.009561),
    (PAPER_CBF, 40.6, 0.2, 0.009561),
    ("AttNP", 40.1, 0.8, 0.005566),
    ("Res-MLP", 39.5, 1.2, 0.016821),
];
