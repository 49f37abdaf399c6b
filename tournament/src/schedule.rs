//! The races of a tournament, in the order they are listed: per track, the
//! time trials (each entrant alone), then the head-to-head races
//! (round-robin: every pair from both grid orders; field: everyone, the
//! grid rotated by one each round).

use crate::config::{Format, TournamentConfig};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Event {
    #[default]
    TimeTrial,
    HeadToHead,
}

/// One scheduled race.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scheduled {
    /// Unique within the tournament: the folder `races/<name>/`.
    pub name: String,
    pub event: Event,
    pub track: String,
    pub laps: u32,
    /// Entrant indices in grid order.
    pub grid: Vec<usize>,
}

pub fn schedule(c: &TournamentConfig) -> Vec<Scheduled> {
    let mut out = Vec::new();
    let n = c.entrants.len();
    for (ti, track) in c.tracks.iter().enumerate() {
        let race = |name: String, event, laps, grid| Scheduled {
            name,
            event,
            track: track.clone(),
            laps,
            grid,
        };
        if let Some(tt) = &c.time_trial {
            for e in 0..n {
                out.push(race(
                    format!("tt-t{ti}-e{e}"),
                    Event::TimeTrial,
                    tt.laps,
                    vec![e],
                ));
            }
        }
        let Some(h) = c.head_to_head.as_ref().filter(|_| n >= 2) else {
            continue;
        };
        match h.format {
            Format::RoundRobin => {
                for a in 0..n {
                    for b in a + 1..n {
                        for (k, grid) in [vec![a, b], vec![b, a]].into_iter().enumerate() {
                            let name = format!("h2h-t{ti}-e{a}v{b}-g{k}");
                            out.push(race(name, Event::HeadToHead, h.laps, grid));
                        }
                    }
                }
            }
            Format::Field => {
                let rounds = if h.rounds == 0 { n } else { h.rounds };
                for r in 0..rounds {
                    let grid = (0..n).map(|k| (k + r) % n).collect();
                    let name = format!("h2h-t{ti}-field-r{r}");
                    out.push(race(name, Event::HeadToHead, h.laps, grid));
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Entrant, EntrantAgent, HeadToHead, TimeTrial};

    fn config(n: usize, format: Format, rounds: usize) -> TournamentConfig {
        TournamentConfig {
            mode: None,
            deadline_ms: None,
            workers: None,
            name: "t".into(),
            seed: 0,
            tracks: vec!["a".into(), "b".into()],
            entrants: (0..n)
                .map(|i| Entrant::new(&format!("e{i}"), EntrantAgent::Ftg, Default::default()))
                .collect(),
            time_trial: Some(TimeTrial { laps: 2 }),
            head_to_head: Some(HeadToHead {
                laps: 3,
                format,
                rounds,
            }),
            time_limit: 100.0,
            noise_std: None,
            lidar_model: None,
            start_timeout_s: 5.0,
            collision: Default::default(),
            log: Default::default(),
            starts: Default::default(),
        }
    }

    #[test]
    fn round_robin_has_every_pair_from_both_sides_and_names_are_unique() {
        let s = schedule(&config(3, Format::RoundRobin, 0));
        // Per track: 3 time trials + 3 pairs x 2 orders.
        assert_eq!(s.len(), 2 * (3 + 6));
        let names: std::collections::HashSet<_> = s.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(names.len(), s.len());
        let h2h: Vec<_> = s
            .iter()
            .filter(|r| r.event == Event::HeadToHead && r.track == "a")
            .map(|r| r.grid.clone())
            .collect();
        for (a, b) in [(0, 1), (0, 2), (1, 2)] {
            assert!(h2h.contains(&vec![a, b]) && h2h.contains(&vec![b, a]));
        }
        assert!(s
            .iter()
            .filter(|r| r.event == Event::TimeTrial)
            .all(|r| r.laps == 2 && r.grid.len() == 1));
    }

    #[test]
    fn a_field_rotates_the_grid_and_one_entrant_has_no_head_to_head() {
        let s = schedule(&config(3, Format::Field, 0));
        let grids: Vec<_> = s
            .iter()
            .filter(|r| r.event == Event::HeadToHead && r.track == "b")
            .map(|r| r.grid.clone())
            .collect();
        assert_eq!(grids, vec![vec![0, 1, 2], vec![1, 2, 0], vec![2, 0, 1]]);
        assert_eq!(schedule(&config(3, Format::Field, 5)).len(), 2 * (3 + 5));
        let alone = schedule(&config(1, Format::RoundRobin, 0));
        assert!(alone.iter().all(|r| r.event == Event::TimeTrial));
    }
}
