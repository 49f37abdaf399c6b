//! The tournament report: `results.json` (every number the tables show),
//! `results.md`, and `index.html`, self-contained (inline SVG from
//! plotters, no network).

use crate::tournament::{car_name, TournamentConfig};
use anyhow::{Context, Result};
use plotters::prelude::*;
use serde_json::{json, Value};
use std::fmt::Write as _;
use std::path::Path;

use trainer::plot::COLORS;

/// A bar series: name, one value per group, optional error bars.
type Bars<'a> = (&'a str, Vec<f64>, Option<Vec<f64>>);
/// Points in the plane (m, or step and value).
type Points = Vec<(f64, f64)>;
/// An entrant's driven line and its collision points.
type Driven = (String, Points, Points);
/// A titled table: title, header, rows.
type Table = (String, Vec<&'static str>, Vec<Vec<String>>);

fn perr<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("plot: {e:?}")
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

/// Grouped bars: one group per label, one bar per series, optional error bars.
fn bars_svg(title: &str, y_label: &str, labels: &[String], series: &[Bars]) -> Result<String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (720, 320)).into_drawing_area();
        root.fill(&WHITE).map_err(perr)?;
        let top = series
            .iter()
            .flat_map(|(_, v, e)| {
                v.iter()
                    .enumerate()
                    .map(move |(i, x)| x + e.as_ref().map(|e| e[i]).unwrap_or(0.0))
            })
            .filter(|x| x.is_finite())
            .fold(0.0f64, f64::max);
        let top = if top > 0.0 { top * 1.15 } else { 1.0 };
        let n = labels.len().max(1);
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..n as f64, 0f64..top)
            .map_err(perr)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .y_desc(y_label)
            .draw()
            .map_err(perr)?;
        // Group names along the top of the plot area, one per group.
        chart
            .draw_series(labels.iter().enumerate().map(|(i, l)| {
                Text::new(
                    l.clone(),
                    (i as f64 + 0.1, top * 0.985),
                    ("sans-serif", 11).into_font().color(&BLACK),
                )
            }))
            .map_err(perr)?;
        let k = series.len().max(1) as f64;
        let w = 0.8 / k;
        for (si, (name, vals, errs)) in series.iter().enumerate() {
            let color = COLORS[si % COLORS.len()];
            let x0 = |i: usize| i as f64 + 0.1 + si as f64 * w;
            chart
                .draw_series(vals.iter().enumerate().filter(|(_, v)| v.is_finite()).map(
                    |(i, &v)| Rectangle::new([(x0(i), 0.0), (x0(i) + w * 0.9, v)], color.filled()),
                ))
                .map_err(perr)?
                .label(*name)
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 10, y + 5)], color.filled())
                });
            if let Some(errs) = errs {
                chart
                    .draw_series(
                        vals.iter()
                            .zip(errs)
                            .enumerate()
                            .filter(|(_, (v, e))| v.is_finite() && e.is_finite())
                            .map(|(i, (&v, &e))| {
                                let xc = x0(i) + w * 0.45;
                                PathElement::new(
                                    vec![(xc, (v - e).max(0.0)), (xc, v + e)],
                                    BLACK.stroke_width(2),
                                )
                            }),
                    )
                    .map_err(perr)?;
            }
        }
        if series.len() > 1 {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(perr)?;
        }
        root.present().map_err(perr)?;
    }
    Ok(svg)
}

/// Lines of (x, y) points, one per series.
fn lines_svg(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[(String, Vec<(f64, f64)>)],
) -> Result<String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (720, 320)).into_drawing_area();
        root.fill(&WHITE).map_err(perr)?;
        let pts = series
            .iter()
            .flat_map(|(_, p)| p.iter())
            .filter(|p| p.1.is_finite());
        let (mut x1, mut y0, mut y1) = (1.0f64, f64::INFINITY, f64::NEG_INFINITY);
        for &(x, y) in pts {
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if !y0.is_finite() {
            (y0, y1) = (0.0, 1.0);
        }
        let pad = ((y1 - y0) * 0.1).max(0.5);
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(0.5f64..x1 + 0.5, y0 - pad..y1 + pad)
            .map_err(perr)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .draw()
            .map_err(perr)?;
        for (i, (name, p)) in series.iter().enumerate() {
            let color = COLORS[i % COLORS.len()];
            chart
                .draw_series(LineSeries::new(p.clone(), color.stroke_width(2)))
                .map_err(perr)?
                .label(name.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 14, y)], color.stroke_width(2))
                });
            chart
                .draw_series(
                    p.iter()
                        .map(|&(x, y)| Circle::new((x, y), 3, color.filled())),
                )
                .map_err(perr)?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(perr)?;
        root.present().map_err(perr)?;
    }
    Ok(svg)
}

/// A car's driven line and its collision points, from a race log.
fn driven_line(mcap_path: &Path, car: &str) -> Result<(Points, Points)> {
    let bytes = std::fs::read(mcap_path).with_context(|| format!("{}", mcap_path.display()))?;
    let stream = mcap::MessageStream::new_with_options(
        &bytes,
        enumset::enum_set!(mcap::read::Options::IgnoreEndMagic),
    )?;
    let odom_topic = format!("/{car}/odom");
    let (mut line, mut hits) = (Vec::new(), Vec::new());
    for (k, m) in stream.enumerate() {
        let Ok(m) = m else { break };
        if m.channel.topic == odom_topic && k % 10 == 0 {
            if let Ok(o) = wire::Odometry::decode(&m.data) {
                line.push((o.position[0], o.position[1]));
            }
        } else if m.channel.topic == "/events" {
            if let Ok(v) = serde_json::from_slice::<Value>(&m.data) {
                if v["event"] == "collision" && v["car"] == car {
                    hits.push((num(&v["x"]), num(&v["y"])));
                }
            }
        }
    }
    Ok((line, hits))
}

/// The track (centerline edges) with each entrant's driven line.
fn track_svg(track: &str, lines: &[Driven]) -> Result<String> {
    let t = crate::builtin::resolve_track(track)?;
    let cl = &t.centerline.points;
    let n = cl.len();
    let edge = |side: f64| -> Vec<(f64, f64)> {
        (0..=n)
            .map(|k| {
                let (i, j) = (k % n, (k + 1) % n);
                let (dx, dy) = (cl[j].x - cl[i].x, cl[j].y - cl[i].y);
                let l = (dx * dx + dy * dy).sqrt().max(1e-9);
                let (nx, ny) = (-dy / l, dx / l);
                let w = if side > 0.0 {
                    cl[i].w_left
                } else {
                    -cl[i].w_right
                };
                (cl[i].x + nx * w, cl[i].y + ny * w)
            })
            .collect()
    };
    let (left, right) = (edge(1.0), edge(-1.0));
    let all = left.iter().chain(&right);
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(x, y) in all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    let (w, h) = (x1 - x0 + 2.0, y1 - y0 + 2.0);
    let px = 640.0;
    let py = (px * h / w).clamp(200.0, 900.0);
    let mut svg = String::new();
    {
        let root =
            SVGBackend::with_string(&mut svg, (px as u32, py as u32 + 40)).into_drawing_area();
        root.fill(&WHITE).map_err(perr)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(format!("driven lines on {}", t.name), ("sans-serif", 18))
            .margin(10)
            .build_cartesian_2d(x0 - 1.0..x1 + 1.0, y0 - 1.0..y1 + 1.0)
            .map_err(perr)?;
        for e in [left, right] {
            chart
                .draw_series(LineSeries::new(e, BLACK.stroke_width(1)))
                .map_err(perr)?;
        }
        for (i, (name, line, hits)) in lines.iter().enumerate() {
            let color = COLORS[i % COLORS.len()];
            chart
                .draw_series(LineSeries::new(line.clone(), color.stroke_width(1)))
                .map_err(perr)?
                .label(format!("{name} ({} collisions)", hits.len()))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 14, y)], color.stroke_width(2))
                });
            chart
                .draw_series(hits.iter().map(|&p| Cross::new(p, 6, RED.stroke_width(2))))
                .map_err(perr)?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(perr)?;
        root.present().map_err(perr)?;
    }
    Ok(svg)
}

/// (step, mae, nll) rows of a training run's metrics.csv (training split).
fn training_curve(path: &Path) -> Option<Vec<(f64, f64, f64)>> {
    let p = if path.is_dir() {
        path.join("metrics.csv")
    } else {
        path.to_path_buf()
    };
    let text = std::fs::read_to_string(p).ok()?;
    Some(
        text.lines()
            .skip(1)
            .filter_map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                (f.len() == 5 && f[1] == "train").then(|| {
                    (
                        f[0].parse().unwrap_or(f64::NAN),
                        f[3].parse().unwrap_or(f64::NAN),
                        f[4].parse().unwrap_or(f64::NAN),
                    )
                })
            })
            .collect(),
    )
}

fn fmt(v: &Value, digits: usize) -> String {
    match v.as_f64() {
        Some(x) if x.is_finite() => format!("{x:.digits$}"),
        _ => "-".into(),
    }
}

/// The standings table rows: (header, rows).
fn standings_table(summary: &Value) -> (Vec<&'static str>, Vec<Vec<String>>) {
    let header = vec![
        "rank",
        "entrant",
        "agent",
        "time-trial lap s (mean ± std)",
        "collisions/run (all races)",
        "abs(mean dδ/dt) rad/s (paper's)",
        "mean abs(dδ/dt) rad/s",
        "completion",
        "DNF",
        "missed deadlines",
        "CBF changes",
        "compute µs p50 / p99",
        "h2h wins",
        "mean pos",
        "overtakes",
        "car contacts",
        "Elo",
    ];
    let entrants = summary["entrants"].as_array().cloned().unwrap_or_default();
    let rows = summary["standings"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|s| {
            let e = entrants.iter().find(|e| e["name"] == s["name"])?;
            let tt = &e["time_trial"];
            let o = &e["overall"];
            let h = &e["head_to_head"];
            Some(vec![
                s["rank"].to_string(),
                e["name"].as_str().unwrap_or("?").to_string(),
                e["agent"].as_str().unwrap_or("?").to_string(),
                format!(
                    "{} ± {}",
                    fmt(&tt["lap_time_mean_s"], 2),
                    fmt(&tt["lap_time_std_s"], 2)
                ),
                fmt(&o["collisions_per_run"], 2),
                fmt(&o["steer_rate_abs_of_mean_rad_s"], 6),
                fmt(&o["steer_rate_mean_of_abs_rad_s"], 4),
                format!("{}%", fmt(&json!(num(&o["completion_rate"]) * 100.0), 0)),
                o["dnf"].to_string(),
                o["missed_deadlines"].to_string(),
                if o["cbf_changed"].is_null() {
                    "-".into()
                } else {
                    o["cbf_changed"].to_string()
                },
                format!(
                    "{} / {}",
                    fmt(&o["compute_us_p50"], 1),
                    fmt(&o["compute_us_p99"], 1)
                ),
                h["wins"].to_string(),
                fmt(&h["mean_position"], 2),
                h["overtakes"].to_string(),
                h["car_contacts"].to_string(),
                fmt(&h["elo"], 0),
            ])
        })
        .collect();
    (header, rows)
}

fn md_table(header: &[&str], rows: &[Vec<String>]) -> String {
    let mut s = format!(
        "| {} |\n|{}\n",
        header.join(" | "),
        "---|".repeat(header.len())
    );
    for r in rows {
        let _ = writeln!(s, "| {} |", r.join(" | "));
    }
    s
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn html_table(header: &[&str], rows: &[Vec<String>]) -> String {
    let mut s = String::from("<table><thead><tr>");
    for h in header {
        let _ = write!(s, "<th>{}</th>", html_escape(h));
    }
    s.push_str("</tr></thead><tbody>");
    for r in rows {
        s.push_str("<tr>");
        for c in r {
            let _ = write!(s, "<td>{}</td>", html_escape(c));
        }
        s.push_str("</tr>");
    }
    s.push_str("</tbody></table>");
    s
}

/// A table from JSON rows: (header, key, digits) per column; digits None
/// for text.
fn json_table(title: &str, rows: &[Value], cols: &[(&'static str, &str, Option<usize>)]) -> Table {
    (
        title.to_string(),
        cols.iter().map(|c| c.0).collect(),
        rows.iter()
            .map(|r| {
                cols.iter()
                    .map(|&(_, k, d)| match d {
                        Some(d) => fmt(&r[k], d),
                        None => r[k].as_str().unwrap_or("").to_string(),
                    })
                    .collect()
            })
            .collect(),
    )
}

/// The paper's tables beside ours, when the summary carries them.
fn paper_tables(summary: &Value) -> Vec<Table> {
    let Some(p) = summary.get("paper") else {
        return Vec::new();
    };
    let rows = |k: &str| p[k].as_array().cloned().unwrap_or_default();
    vec![
        json_table(
            "Control-loop compute time",
            &rows("compute"),
            &[
                ("controller", "name", None),
                ("paper (ms)", "paper_ms", Some(3)),
                ("ours p50 (µs)", "ours_us_p50", Some(1)),
                ("ours p99 (µs)", "ours_us_p99", Some(1)),
            ],
        ),
        json_table(
            "Lowest training MAE and NLL",
            &rows("training"),
            &[
                ("model", "name", None),
                ("paper MAE", "paper_mae", Some(5)),
                ("ours MAE", "ours_mae", Some(5)),
                ("paper NLL", "paper_nll", Some(5)),
                ("ours NLL", "ours_nll", Some(5)),
                ("ours held-out MAE", "ours_val_mae", Some(5)),
            ],
        ),
        json_table(
            "Racing on an unseen track",
            &rows("racing"),
            &[
                ("controller", "name", None),
                ("paper TTF s", "paper_ttf", Some(1)),
                ("ours lap s", "ours_lap", Some(2)),
                ("paper collisions", "paper_collisions", Some(1)),
                ("ours collisions/run", "ours_collisions", Some(2)),
                ("paper abs(mean dδ/dt)", "paper_steer_rate", Some(6)),
                ("ours abs(mean dδ/dt)", "ours_steer_rate", Some(6)),
                ("ours mean abs(dδ/dt)", "ours_steer_rate_abs", Some(4)),
            ],
        ),
    ]
}

pub fn print_standings(summary: &Value) {
    let (h, rows) = standings_table(summary);
    let keep = [0usize, 1, 3, 4, 5, 7, 12, 16];
    let h: Vec<&str> = keep.iter().map(|&i| h[i]).collect();
    println!("{}", h.join(" | "));
    for r in rows {
        println!(
            "{}",
            keep.iter()
                .map(|&i| r[i].as_str())
                .collect::<Vec<_>>()
                .join(" | ")
        );
    }
}

/// Where and how the run was made.
pub fn provenance(config: &str, seed: u64, seconds: f64, jobs: usize) -> Value {
    let commit = std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
    let cpu = std::fs::read_to_string("/proc/cpuinfo").ok().and_then(|t| {
        t.lines()
            .find(|l| l.starts_with("model name"))
            .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
    });
    json!({
        "paddock_version": env!("CARGO_PKG_VERSION"),
        "commit": commit,
        "config": config,
        "seed": seed,
        "jobs": jobs,
        "wall_seconds": seconds,
        "machine": {
            "cores": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0),
            "cpu": cpu,
            "os": std::env::consts::OS,
            "arch": std::env::consts::ARCH,
        },
        "unix_time": std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0),
    })
}

/// Writes results.json, results.md and index.html to `out`.
pub fn write(c: &TournamentConfig, summary: &Value, out: &Path) -> Result<()> {
    std::fs::write(
        out.join("results.json"),
        serde_json::to_string_pretty(summary)?,
    )?;
    let (h, rows) = standings_table(summary);
    let entrants = summary["entrants"].as_array().cloned().unwrap_or_default();
    let names: Vec<String> = entrants
        .iter()
        .map(|e| e["name"].as_str().unwrap_or("?").to_string())
        .collect();
    let col = |f: &dyn Fn(&Value) -> f64| -> Vec<f64> { entrants.iter().map(f).collect() };
    let mut plots: Vec<(String, String)> = Vec::new();
    // Lap time per entrant and track, with spread.
    let per_track: Vec<(String, Vec<f64>, Option<Vec<f64>>)> = c
        .tracks
        .iter()
        .map(|t| {
            (
                t.clone(),
                col(&|e| num(&e["time_trial_per_track"][t]["lap_time_mean_s"])),
                Some(col(&|e| {
                    num(&e["time_trial_per_track"][t]["lap_time_std_s"])
                })),
            )
        })
        .collect();
    let short: Vec<(String, Vec<f64>, Option<Vec<f64>>)> = per_track
        .into_iter()
        .map(|(t, v, e)| {
            (
                Path::new(&t)
                    .file_stem()
                    .and_then(|s| s.to_str())
                    .unwrap_or(&t)
                    .to_string(),
                v,
                e,
            )
        })
        .collect();
    let series: Vec<Bars> = short
        .iter()
        .map(|(t, v, e)| (t.as_str(), v.clone(), e.clone()))
        .collect();
    plots.push((
        "Lap time (time trials, mean ± std)".into(),
        bars_svg("lap time per entrant and track", "s", &names, &series)?,
    ));
    plots.push((
        "Collisions per run".into(),
        bars_svg(
            "collisions per run",
            "collisions",
            &names,
            &[(
                "all runs",
                col(&|e| num(&e["overall"]["collisions_per_run"])),
                None,
            )],
        )?,
    ));
    plots.push((
        "Steering rate".into(),
        bars_svg(
            "steering rate",
            "rad/s",
            &names,
            &[
                (
                    "abs(mean dδ/dt) (paper's)",
                    col(&|e| num(&e["overall"]["steer_rate_abs_of_mean_rad_s"])),
                    None,
                ),
                (
                    "mean abs(dδ/dt)",
                    col(&|e| num(&e["overall"]["steer_rate_mean_of_abs_rad_s"])),
                    None,
                ),
            ],
        )?,
    ));
    plots.push((
        "Compute per tick".into(),
        bars_svg(
            "policy compute per tick",
            "µs",
            &names,
            &[
                ("p50", col(&|e| num(&e["overall"]["compute_us_p50"])), None),
                ("p99", col(&|e| num(&e["overall"]["compute_us_p99"])), None),
            ],
        )?,
    ));
    // Driven lines: each entrant's first time trial on each track.
    let races = summary["races"].as_array().cloned().unwrap_or_default();
    for t in &c.tracks {
        let mut lines = Vec::new();
        for (ei, en) in c.entrants.iter().enumerate() {
            // The entrant's time trial on this track, as the schedule named it.
            let Some(race) = races.iter().find(|r| {
                r["event"] == "time_trial" && r["track"] == t.as_str() && r["grid"][0] == ei
            }) else {
                continue;
            };
            let p = out
                .join("races")
                .join(race["name"].as_str().unwrap_or_default())
                .join("race.mcap");
            match driven_line(&p, &car_name(&en.name)) {
                Ok((line, hits)) => lines.push((en.name.clone(), line, hits)),
                Err(e) => tracing::warn!("driven line of {}: {e:#}", en.name),
            }
        }
        if !lines.is_empty() {
            match track_svg(t, &lines) {
                Ok(svg) => plots.push((format!("Driven lines: {t}"), svg)),
                Err(e) => tracing::warn!("track plot of {t}: {e:#}"),
            }
        }
    }
    // Lap times lap by lap in the head-to-head races.
    let rows_all = summary["rows"].as_array().cloned().unwrap_or_default();
    let h2h_names: Vec<String> = races
        .iter()
        .filter(|r| r["event"] == "head_to_head")
        .filter_map(|r| r["name"].as_str().map(String::from))
        .collect();
    if !h2h_names.is_empty() {
        let mut series = Vec::new();
        for n in &names {
            let mut per_lap: Vec<Vec<f64>> = Vec::new();
            for r in rows_all
                .iter()
                .filter(|r| r["entrant"] == n.as_str() && r["event"] == "head_to_head")
            {
                for (k, t) in r["lap_times"].as_array().into_iter().flatten().enumerate() {
                    if per_lap.len() <= k {
                        per_lap.push(Vec::new());
                    }
                    per_lap[k].push(num(t));
                }
            }
            let pts: Vec<(f64, f64)> = per_lap
                .iter()
                .enumerate()
                .map(|(k, v)| {
                    (
                        k as f64 + 1.0,
                        v.iter().sum::<f64>() / v.len().max(1) as f64,
                    )
                })
                .collect();
            series.push((n.clone(), pts));
        }
        plots.push((
            "Head-to-head lap times".into(),
            lines_svg(
                &format!(
                    "lap times in {} head-to-head races (mean per lap)",
                    h2h_names.len()
                ),
                "lap",
                "s",
                &series,
            )?,
        ));
    }
    // Training curves of every trained entrant.
    let mut mae = Vec::new();
    let mut nll = Vec::new();
    for en in &c.entrants {
        if let Some(curve) = en.training.as_ref().and_then(|p| training_curve(p)) {
            mae.push(trainer::plot::Curve {
                label: en.name.clone(),
                points: curve.iter().map(|&(s, m, _)| (s, m)).collect(),
            });
            nll.push(trainer::plot::Curve {
                label: en.name.clone(),
                points: curve.iter().map(|&(s, _, n)| (s, n)).collect(),
            });
        }
    }
    if !mae.is_empty() {
        plots.push((
            "Training curves".into(),
            trainer::plot::curves_svg("training", &mae, &nll)?,
        ));
    }
    let paper = paper_tables(summary);
    // results.md
    let mut md = format!(
        "# Tournament {}\n\n## Standings\n\n{}\n",
        c.name,
        md_table(&h, &rows)
    );
    for (title, hh, rr) in &paper {
        let _ = write!(
            md,
            "## {title} (paper beside ours)\n\n{}\n",
            md_table(hh, rr)
        );
    }
    let races_n = races.len();
    let dnf: Vec<String> = rows_all
        .iter()
        .filter(|r| r["dnf"] == true)
        .map(|r| {
            format!(
                "- {} in {}: {}",
                r["entrant"].as_str().unwrap_or("?"),
                r["race"].as_str().unwrap_or("?"),
                r["dnf_reason"].as_str().unwrap_or("")
            )
        })
        .collect();
    let _ = write!(
        md,
        "## Runs\n\n{races_n} races. DNF rows: {}\n\n{}\n",
        dnf.len(),
        dnf.join("\n")
    );
    let _ = write!(
        md,
        "\n## Provenance\n\n```json\n{}\n```\n",
        serde_json::to_string_pretty(&summary["provenance"]).unwrap_or_default()
    );
    std::fs::write(out.join("results.md"), md)?;
    // index.html
    let mut html = String::new();
    let _ = write!(
        html,
        "<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>Paddock tournament {0}</title>\
<style>body{{font-family:sans-serif;margin:2em;max-width:1200px}}table{{border-collapse:collapse;margin:1em 0;font-size:13px}}\
th,td{{border:1px solid #bbb;padding:3px 7px;text-align:right}}th{{background:#eee}}td:nth-child(2){{text-align:left}}\
figure{{margin:1em 0}}pre{{background:#f6f6f6;padding:1em;overflow:auto;font-size:12px}}</style></head><body>\
<h1>Paddock tournament <span id=\"name\">{0}</span></h1><p>{1} entrants, {2} races on {3}.</p><h2>Standings</h2>{4}",
        html_escape(&c.name),
        names.len(),
        races_n,
        html_escape(&c.tracks.join(", ")),
        html_table(&h, &rows)
    );
    for (title, hh, rr) in &paper {
        let _ = write!(
            html,
            "<h2>{} (paper beside ours)</h2>{}",
            html_escape(title),
            html_table(hh, rr)
        );
    }
    html.push_str("<h2>Plots</h2>");
    for (title, svg) in &plots {
        let _ = write!(
            html,
            "<figure class=\"plot\"><figcaption>{}</figcaption>{}</figure>",
            html_escape(title),
            svg
        );
    }
    let _ = write!(
        html,
        "<h2>DNF</h2><p>{} rows</p><pre>{}</pre><h2>Provenance</h2><pre>{}</pre></body></html>",
        dnf.len(),
        html_escape(&dnf.join("\n")),
        html_escape(&serde_json::to_string_pretty(&summary["provenance"]).unwrap_or_default())
    );
    std::fs::write(out.join("index.html"), html)?;
    Ok(())
}
