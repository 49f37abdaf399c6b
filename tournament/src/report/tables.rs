//! The report's tables: the standings and the paper's tables beside ours,
//! as rows of text for Markdown, HTML and the terminal.

use crate::summary::{EntrantSummary, PaperTables, Summary};
use std::fmt::Write as _;

/// A titled table: title, header, rows.
pub struct Table {
    pub title: String,
    pub header: Vec<&'static str>,
    pub rows: Vec<Vec<String>>,
    /// Sentences printed under the table.
    pub notes: Vec<String>,
}

/// A number with `digits` decimals, `-` when undefined.
pub fn fmt(v: f64, digits: usize) -> String {
    if v.is_finite() {
        format!("{v:.digits$}")
    } else {
        "-".into()
    }
}

fn opt(v: Option<f64>, digits: usize) -> String {
    fmt(v.unwrap_or(f64::NAN), digits)
}

const STANDINGS: [&str; 17] = [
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

/// Mean ± std lap time; per track when there are several (their laps
/// differ far more than the entrants' do).
fn lap_cell(e: &EntrantSummary) -> String {
    let one = |m: &crate::metrics::Metrics| {
        format!(
            "{} ± {}",
            fmt(m.lap_time_mean_s, 2),
            fmt(m.lap_time_std_s, 2)
        )
    };
    if e.time_trial_per_track.len() <= 1 {
        return one(&e.time_trial);
    }
    e.time_trial_per_track
        .iter()
        .map(|(t, m)| {
            let name = std::path::Path::new(t)
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or(t);
            format!("{name}: {}", one(m))
        })
        .collect::<Vec<_>>()
        .join("; ")
}

fn standings_row(rank: usize, e: &EntrantSummary) -> Vec<String> {
    let (o, h) = (&e.overall, &e.head_to_head);
    vec![
        rank.to_string(),
        e.name.clone(),
        e.agent.clone(),
        lap_cell(e),
        fmt(o.collisions_per_run, 2),
        fmt(o.steer_rate_abs_of_mean_rad_s, 6),
        fmt(o.steer_rate_mean_of_abs_rad_s, 4),
        format!("{}%", fmt(o.completion_rate * 100.0, 0)),
        o.dnf.to_string(),
        o.missed_deadlines.to_string(),
        o.cbf_changed.map_or("-".into(), |c| c.to_string()),
        format!(
            "{} / {}",
            opt(o.compute_us_p50, 1),
            opt(o.compute_us_p99, 1)
        ),
        h.wins.to_string(),
        fmt(h.mean_position, 2),
        h.overtakes.to_string(),
        h.car_contacts.to_string(),
        fmt(h.elo, 0),
    ]
}

pub fn standings(summary: &Summary) -> Table {
    Table {
        notes: Vec::new(),
        title: "Standings".into(),
        header: STANDINGS.to_vec(),
        rows: summary
            .ranked()
            .into_iter()
            .map(|(rank, e)| standings_row(rank, e))
            .collect(),
    }
}

/// The paper's three tables with our figures beside them.
pub fn paper(p: &PaperTables) -> Vec<Table> {
    vec![
        Table {
            notes: Vec::new(),
            title: "Control-loop compute time".into(),
            header: vec!["controller", "paper (ms)", "ours p50 (µs)", "ours p99 (µs)"],
            rows: p
                .compute
                .iter()
                .map(|r| {
                    vec![
                        r.name.clone(),
                        fmt(r.paper_ms, 3),
                        opt(r.ours_us_p50, 1),
                        opt(r.ours_us_p99, 1),
                    ]
                })
                .collect(),
        },
        Table {
            notes: TRAINING_NOTES.iter().map(|s| s.to_string()).collect(),
            title: "Lowest training MAE and NLL".into(),
            header: vec![
                "model",
                "paper MAE",
                "ours MAE",
                "paper NLL",
                "ours NLL",
                "ours held-out MAE",
            ],
            rows: p
                .training
                .iter()
                .map(|r| {
                    vec![
                        r.name.clone(),
                        fmt(r.paper_mae, 5),
                        opt(r.ours_mae, 5),
                        fmt(r.paper_nll, 5),
                        opt(r.ours_nll, 5),
                        opt(r.ours_val_mae, 5),
                    ]
                })
                .collect(),
        },
        Table {
            notes: p.notes.clone(),
            title: "Racing on an unseen track".into(),
            header: vec![
                "controller",
                "track",
                "paper TTF s",
                "ours lap s",
                "paper collisions",
                "ours collisions/run",
                "paper abs(mean dδ/dt)",
                "ours abs(mean dδ/dt)",
                "ours mean abs(dδ/dt)",
            ],
            rows: p
                .racing
                .iter()
                .map(|r| {
                    vec![
                        r.name.clone(),
                        r.track.clone(),
                        fmt(r.paper_ttf, 1),
                        fmt(r.ours_lap, 2),
                        fmt(r.paper_collisions, 1),
                        fmt(r.ours_collisions, 2),
                        fmt(r.paper_steer_rate, 6),
                        fmt(r.ours_steer_rate, 6),
                        fmt(r.ours_steer_rate_abs, 4),
                    ]
                })
                .collect(),
        },
    ]
}

/// What the training figures are, ours and the paper's (docs/learned.md,
/// "Data and training").
const TRAINING_NOTES: [&str; 3] = [
    "MAE, both columns: the mean absolute steering error (rad) at the last target of a training minibatch, the lowest over the run (the published training code's figure). The PI-AttNP trains with the ftg control prior (the published code's compute_control_prior: the expert's own steering goes into the decoder), which is why its MAE is far below the others' in both columns; the paper's tracks and laps are not published, so the rest of the gap to its figure cannot be attributed.",
    "NLL, ours: the Gaussian negative log-likelihood -log N(y; mu, sigma^2) at the last target. An NP's sigma is at least 0.1 (0.1 + 0.9 softplus), which bounds its NLL below by log(0.1 sqrt(2 pi)) = -1.38: the paper's -2.66 for the PI-AttNP is not reachable by this quantity.",
    "NLL, the paper's: the published code divides the squared error by sigma, not sigma^2, and rescales sigma by a conformal quantile first; it is a different number from ours, and the two NLL columns cannot be compared (held-out MAE is ours alone: the deployed forward, z at the latent prior's mean, on the last 10 % of each driving stream).",
];

pub fn markdown(t: &Table) -> String {
    let mut s = format!(
        "| {} |\n|{}\n",
        t.header.join(" | "),
        "---|".repeat(t.header.len())
    );
    for r in &t.rows {
        let _ = writeln!(s, "| {} |", r.join(" | "));
    }
    if !t.notes.is_empty() {
        s.push('\n');
        for n in &t.notes {
            let _ = writeln!(s, "- {n}");
        }
    }
    s
}

pub fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

pub fn html(t: &Table) -> String {
    let mut s = String::from("<div class=\"table\"><table><thead><tr>");
    for h in &t.header {
        let _ = write!(s, "<th>{}</th>", escape(h));
    }
    s.push_str("</tr></thead><tbody>");
    for r in &t.rows {
        s.push_str("<tr>");
        for c in r {
            let _ = write!(s, "<td>{}</td>", escape(c));
        }
        s.push_str("</tr>");
    }
    s.push_str("</tbody></table></div>");
    if !t.notes.is_empty() {
        s.push_str("<ul class=\"notes\">");
        for n in &t.notes {
            let _ = write!(s, "<li>{}</li>", escape(n));
        }
        s.push_str("</ul>");
    }
    s
}

/// The standings in the terminal: the columns a person reads first.
pub fn print_standings(summary: &Summary) {
    let t = standings(summary);
    let keep = [0usize, 1, 3, 4, 5, 7, 12, 16];
    let h: Vec<&str> = keep.iter().map(|&i| t.header[i]).collect();
    println!("{}", h.join(" | "));
    for r in &t.rows {
        let cells: Vec<&str> = keep.iter().map(|&i| r[i].as_str()).collect();
        println!("{}", cells.join(" | "));
    }
}
