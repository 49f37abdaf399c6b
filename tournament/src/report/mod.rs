//! The tournament report, from a [`Summary`] alone (and the race logs under
//! `out/races/`): `results.json` (every number the tables show),
//! `results.md`, and `index.html`, self-contained (inline SVG, no scripts,
//! no network).

pub mod plots;
pub mod tables;

use crate::schedule::Event;
use crate::summary::Summary;
use anyhow::Result;
use plots::{hbars_svg, laps_svg, lines_svg, track_svg};
use std::fmt::Write as _;
use std::path::Path;
use tables::{escape, Table};

pub use tables::print_standings;

/// A titled SVG.
struct Plot {
    title: String,
    svg: String,
}

fn short_track(t: &str) -> String {
    Path::new(t)
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or(t)
        .to_string()
}

/// Lap time, collisions, steering rate and compute per entrant.
fn bar_plots(s: &Summary) -> Result<Vec<Plot>> {
    let names: Vec<String> = s.entrants.iter().map(|e| e.name.clone()).collect();
    let col = |f: &dyn Fn(&crate::summary::EntrantSummary) -> f64| -> Vec<f64> {
        s.entrants.iter().map(f).collect()
    };
    let plot = |title: &str, svg: String| Plot {
        title: title.into(),
        svg,
    };
    // Every time-trial lap of each entrant, one plot per track (tracks'
    // lap times differ by far more than entrants' do).
    let mut plots = Vec::new();
    for t in &s.tracks {
        let laps: Vec<Vec<f64>> = s
            .entrants
            .iter()
            .map(|e| {
                s.rows
                    .iter()
                    .filter(|r| r.event == Event::TimeTrial && &r.track == t && r.entrant == e.name)
                    .flat_map(|r| r.lap_times.iter().copied())
                    .collect()
            })
            .collect();
        if laps.iter().all(|l| l.is_empty()) && s.races_of(Event::TimeTrial, t).next().is_none() {
            continue;
        }
        plots.push(plot(
            &format!("Lap times: {} (time trials)", short_track(t)),
            laps_svg(
                &format!(
                    "every time-trial lap on {}; bar: mean ± std",
                    short_track(t)
                ),
                &names,
                &laps,
            )?,
        ));
    }
    plots.extend([
        plot(
            "Collisions per run",
            hbars_svg(
                "collisions per run",
                "collisions",
                &names,
                &[("all runs", col(&|e| e.overall.collisions_per_run), None)],
            )?,
        ),
        plot(
            "Steering rate: abs(mean dδ/dt), the paper's figure",
            hbars_svg(
                "abs(mean dδ/dt) over all runs (the paper's table)",
                "rad/s",
                &names,
                &[(
                    "abs(mean dδ/dt)",
                    col(&|e| e.overall.steer_rate_abs_of_mean_rad_s),
                    None,
                )],
            )?,
        ),
        plot(
            "Steering rate: mean abs(dδ/dt)",
            hbars_svg(
                "mean abs(dδ/dt) over all runs (how much it steers)",
                "rad/s",
                &names,
                &[(
                    "mean abs(dδ/dt)",
                    col(&|e| e.overall.steer_rate_mean_of_abs_rad_s),
                    None,
                )],
            )?,
        ),
        plot(
            "Compute per tick",
            hbars_svg(
                "policy compute per tick",
                "µs",
                &names,
                &[
                    (
                        "p50",
                        col(&|e| e.overall.compute_us_p50.unwrap_or(f64::NAN)),
                        None,
                    ),
                    (
                        "p99",
                        col(&|e| e.overall.compute_us_p99.unwrap_or(f64::NAN)),
                        None,
                    ),
                ],
            )?,
        ),
    ]);
    Ok(plots)
}

/// Each track with every entrant's driven line in its first time trial.
fn driven_plots(s: &Summary, out: &Path) -> Vec<Plot> {
    let mut plots = Vec::new();
    for t in &s.tracks {
        let mut lines = Vec::new();
        for (ei, en) in s.entrants.iter().enumerate() {
            let Some(race) = s.races_of(Event::TimeTrial, t).find(|r| r.grid == [ei]) else {
                continue;
            };
            let p = out.join("races").join(&race.name).join("race.mcap");
            // A race that failed before it logged anything (one a stopped
            // league never started) has no line to draw, and says why
            // in the report's failed races.
            if !p.exists() && s.failed.iter().any(|f| f.race == race.name) {
                continue;
            }
            match race::log::driven_line(&p, &en.car, 10) {
                Ok((line, hits)) => lines.push((en.name.clone(), line, hits)),
                Err(e) => tracing::warn!("driven line of {}: {e:#}", en.name),
            }
        }
        if lines.is_empty() {
            continue;
        }
        match track_svg(t, &lines) {
            Ok(svg) => plots.push(Plot {
                title: format!("Driven lines: {t}"),
                svg,
            }),
            Err(e) => tracing::warn!("track plot of {t}: {e:#}"),
        }
    }
    plots
}

/// Lap by lap in the head-to-head races (mean per lap).
fn head_to_head_plot(s: &Summary) -> Result<Option<Plot>> {
    let races = s
        .races
        .iter()
        .filter(|r| r.event == Event::HeadToHead)
        .count();
    if races == 0 {
        return Ok(None);
    }
    let mut series = Vec::new();
    for e in &s.entrants {
        let mut per_lap: Vec<Vec<f64>> = Vec::new();
        let rows = s
            .rows
            .iter()
            .filter(|r| r.entrant == e.name && r.event == Event::HeadToHead);
        for r in rows {
            for (k, &t) in r.lap_times.iter().enumerate() {
                if per_lap.len() <= k {
                    per_lap.push(Vec::new());
                }
                per_lap[k].push(t);
            }
        }
        let pts = per_lap
            .iter()
            .enumerate()
            .map(|(k, v)| (k as f64 + 1.0, wire::stats::mean(v)))
            .collect();
        series.push((e.name.clone(), pts));
    }
    let title = format!("lap times in {races} head-to-head races (mean per lap)");
    Ok(Some(Plot {
        title: "Head-to-head lap times".into(),
        svg: lines_svg(&title, "lap", "s", &series)?,
    }))
}

/// The training curves of every entrant with a training run (offline or
/// online: `metrics.csv` is read by column).
fn training_plot(s: &Summary) -> Result<Option<Plot>> {
    let (mut mae, mut nll) = (Vec::new(), Vec::new());
    for e in &s.entrants {
        let Some(path) = &e.training else { continue };
        let rows = match trainer::metrics::read(path) {
            Ok(rows) => rows,
            Err(err) => {
                tracing::warn!("training curves of {}: {err:#}", e.name);
                continue;
            }
        };
        let train = || {
            rows.iter()
                .filter(|r| r.split == trainer::metrics::Split::Train)
        };
        let curve = |f: fn(&trainer::metrics::MetricsRow) -> f64| trainer::plot::Curve {
            label: e.name.clone(),
            points: train().map(|r| (r.step as f64, f(r))).collect(),
        };
        mae.push(curve(|r| r.mae));
        nll.push(curve(|r| r.nll));
    }
    if mae.is_empty() {
        return Ok(None);
    }
    Ok(Some(Plot {
        title: "Training curves".into(),
        svg: trainer::plot::curves_svg("training", &mae, &nll)?,
    }))
}

/// The DNF rows, one line each.
fn dnf_lines(s: &Summary) -> Vec<String> {
    s.rows
        .iter()
        .filter(|r| r.dnf)
        .map(|r| {
            format!(
                "- {} in {}: {}",
                r.entrant,
                r.race,
                r.dnf_reason.as_deref().unwrap_or("")
            )
        })
        .collect()
}

fn markdown(s: &Summary, tables: &[Table], dnf: &[String]) -> String {
    let mut md = format!("# Tournament {}\n\n", s.name);
    for (i, t) in tables.iter().enumerate() {
        let beside = if i == 0 { "" } else { " (paper beside ours)" };
        let _ = write!(md, "## {}{beside}\n\n{}\n", t.title, tables::markdown(t));
    }
    let _ = write!(
        md,
        "## Runs\n\n{} races. DNF rows: {}\n\n{}\n",
        s.races.len(),
        dnf.len(),
        dnf.join("\n")
    );
    if !s.failed.is_empty() {
        let _ = writeln!(
            md,
            "\n**{} race(s) failed** (not the cars' driving):\n",
            s.failed.len()
        );
        for f in &s.failed {
            let _ = writeln!(md, "- {}: {}", f.race, f.reason);
        }
    }
    let _ = write!(
        md,
        "\n## Provenance\n\n```json\n{}\n```\n",
        serde_json::to_string_pretty(&s.provenance).unwrap_or_default()
    );
    md
}

const STYLE: &str = "body{font-family:sans-serif;margin:2em;max-width:1200px}\
table{border-collapse:collapse;margin:1em 0;font-size:13px}\
th,td{border:1px solid #bbb;padding:3px 7px;text-align:right}th{background:#eee}\
td:nth-child(2){text-align:left}div.table{overflow-x:auto;max-width:100%}\
figure{margin:1em 0}svg{max-width:100%;height:auto}\
pre{background:#f6f6f6;padding:1em;overflow:auto;font-size:12px}";

fn html(s: &Summary, tables: &[Table], plots: &[Plot], dnf: &[String]) -> String {
    let mut h = String::new();
    let _ = write!(
        h,
        "<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>Paddock tournament {0}</title>\
<style>{STYLE}</style></head><body>\
<h1>Paddock tournament <span id=\"name\">{0}</span></h1><p>{1} entrants, {2} races on {3}.</p>",
        escape(&s.name),
        s.entrants.len(),
        s.races.len(),
        escape(&s.tracks.join(", ")),
    );
    for (i, t) in tables.iter().enumerate() {
        let beside = if i == 0 { "" } else { " (paper beside ours)" };
        let _ = write!(
            h,
            "<h2>{}{beside}</h2>{}",
            escape(&t.title),
            tables::html(t)
        );
    }
    h.push_str("<h2>Plots</h2>");
    for p in plots {
        let _ = write!(
            h,
            "<figure class=\"plot\"><figcaption>{}</figcaption>{}</figure>",
            escape(&p.title),
            p.svg
        );
    }
    // Each race's replay in the browser (docs/view.md).
    let replays: Vec<String> = s
        .races
        .iter()
        .map(|r| format!("paddock view races/{}/race.mcap", r.name))
        .collect();
    let _ = write!(
        h,
        "<h2>Replays</h2><p>From this folder, each race in the browser:</p><pre>{}</pre>",
        escape(&replays.join("\n"))
    );
    let _ = write!(
        h,
        "<h2>DNF</h2><p>{} rows</p><pre>{}</pre><h2>Provenance</h2><pre>{}</pre></body></html>",
        dnf.len(),
        escape(&dnf.join("\n")),
        escape(&serde_json::to_string_pretty(&s.provenance).unwrap_or_default())
    );
    h
}

/// Writes results.json, results.md and index.html to `out`.
pub fn write(s: &Summary, out: &Path) -> Result<()> {
    wire::json::write_file(&out.join("results.json"), s)?;
    let mut tables = vec![tables::standings(s)];
    if let Some(p) = &s.paper {
        tables.extend(tables::paper(p));
    }
    let mut plots = bar_plots(s)?;
    plots.extend(driven_plots(s, out));
    plots.extend(head_to_head_plot(s)?);
    plots.extend(training_plot(s)?);
    let dnf = dnf_lines(s);
    std::fs::write(out.join("results.md"), markdown(s, &tables, &dnf))?;
    std::fs::write(out.join("index.html"), html(s, &tables, &plots, &dnf))?;
    Ok(())
}
