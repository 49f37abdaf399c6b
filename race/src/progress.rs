//! The live race display: a progress bar on laps, positions, sim time and
//! real-time factor, and a line per lap, finish and retirement.

use arena::{Event, Race};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

pub struct RaceProgress {
    bar: Option<ProgressBar>,
}

impl RaceProgress {
    pub fn new(show: bool, cars: &[String], laps: u32) -> Self {
        if !show {
            return Self { bar: None };
        }
        let bar = ProgressBar::with_draw_target(
            Some((cars.len() as u32 * laps) as u64),
            ProgressDrawTarget::stderr(),
        );
        bar.set_style(
            ProgressStyle::with_template("{bar:30} {pos}/{len} laps  {msg}")
                .expect("valid template"),
        );
        Self { bar: Some(bar) }
    }

    pub fn message(&self, m: &str) {
        if let Some(b) = &self.bar {
            b.set_message(m.to_string());
        }
    }

    pub fn event(&self, ev: &Event, names: &[String]) {
        let Some(b) = &self.bar else { return };
        match ev {
            Event::Lap {
                car,
                lap,
                lap_time,
                time,
            } => {
                b.inc(1);
                b.println(format!(
                    "{time:>8.2} s  {} lap {lap}: {lap_time:.2} s",
                    names[*car]
                ));
            }
            Event::Finish {
                car,
                position,
                total_time,
                ..
            } => b.println(format!(
                "           {} finished P{position} in {total_time:.2} s",
                names[*car]
            )),
            Event::Retire { car, reason, time } => {
                b.println(format!("{time:>8.2} s  {} retired: {reason}", names[*car]))
            }
            Event::WrongWay {
                car,
                distance,
                time,
            } => b.println(format!(
                "{time:>8.2} s  {} is going the wrong way ({distance:.0} m backwards)",
                names[*car]
            )),
            Event::Collision { .. } => {}
        }
    }

    pub fn status(&self, race: &Race, names: &[String], wall: f64) {
        let Some(b) = &self.bar else { return };
        let order: Vec<&str> = race
            .standings()
            .iter()
            .map(|&i| names[i].as_str())
            .collect();
        let rtf = if wall > 0.0 { race.time() / wall } else { 0.0 };
        b.set_message(format!(
            "sim {:.1} s  {rtf:.1}x real time  order {}",
            race.time(),
            order.join(" ")
        ));
    }

    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// A plain counting bar on stderr (hidden when `quiet`).
pub fn bar(len: u64, quiet: bool, prefix: &str) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let b = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
    b.set_style(
        ProgressStyle::with_template("{prefix} {bar:30} {pos}/{len} {elapsed} {msg}")
            .expect("valid template"),
    );
    b.set_prefix(prefix.to_string());
    b
}
