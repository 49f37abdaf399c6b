//! Elo ratings from the head-to-head races, in schedule order: every pair
//! of entrants in a race is one game (the better finishing position wins;
//! a DNF finishes behind every finisher). K = 32, start 1500; within a race
//! every game uses the ratings from before the race.

use crate::runner::Row;
use crate::schedule::{Event, Scheduled};
use std::collections::BTreeMap;

pub const START: f64 = 1500.0;
pub const K: f64 = 32.0;

/// The expected score of a player rated `ra` against one rated `rb`.
pub fn expected(ra: f64, rb: f64) -> f64 {
    1.0 / (1.0 + 10f64.powf((rb - ra) / 400.0))
}

pub fn elo(entrants: &[String], races: &[Scheduled], rows: &[Row]) -> BTreeMap<String, f64> {
    let mut r: BTreeMap<String, f64> = entrants.iter().map(|e| (e.clone(), START)).collect();
    for s in races.iter().filter(|s| s.event == Event::HeadToHead) {
        let rr: Vec<&Row> = rows.iter().filter(|x| x.race == s.name).collect();
        let before = r.clone();
        for a in &rr {
            for b in rr.iter().filter(|b| b.entrant != a.entrant) {
                let key = |x: &Row| (x.dnf, x.position);
                let score = match key(a).cmp(&key(b)) {
                    std::cmp::Ordering::Less => 1.0,
                    std::cmp::Ordering::Equal => 0.5,
                    std::cmp::Ordering::Greater => 0.0,
                };
                let e = expected(before[&a.entrant], before[&b.entrant]);
                // Each pair is seen from both sides: half the update each time.
                *r.get_mut(&a.entrant).expect("an entrant") += K * (score - e) / 2.0;
            }
        }
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    fn race(name: &str, finish: &[(&str, usize, bool)]) -> (Scheduled, Vec<Row>) {
        let s = Scheduled {
            name: name.into(),
            event: Event::HeadToHead,
            track: "t".into(),
            laps: 1,
            grid: (0..finish.len()).collect(),
        };
        let rows = finish
            .iter()
            .map(|&(e, position, dnf)| Row {
                race: name.into(),
                event: Event::HeadToHead,
                entrant: e.into(),
                position,
                dnf,
                ..Default::default()
            })
            .collect();
        (s, rows)
    }

    #[test]
    fn winners_gain_what_losers_lose_and_a_dnf_loses_to_a_finisher() {
        let names: Vec<String> = ["a", "b", "c"].iter().map(|s| s.to_string()).collect();
        let (s1, r1) = race("r1", &[("a", 1, false), ("b", 2, false)]);
        let r = elo(&names, std::slice::from_ref(&s1), &r1);
        assert!((r["a"] - 1508.0).abs() < 1e-9, "{r:?}");
        assert!((r["b"] - 1492.0).abs() < 1e-9);
        assert_eq!(r["c"], START);
        // A DNF in position 1 still loses to a finisher in position 2.
        let (s2, r2) = race("r2", &[("c", 1, true), ("a", 2, false)]);
        let r = elo(&names, &[s2], &r2);
        assert!(r["a"] > START && r["c"] < START);
        // Total rating is conserved.
        let total: f64 = r.values().sum();
        assert!((total - 3.0 * START).abs() < 1e-9);
        // Time trials do not count.
        let (mut s3, r3) = race("r3", &[("a", 1, false), ("b", 2, false)]);
        s3.event = Event::TimeTrial;
        assert!(elo(&names, &[s3], &r3).values().all(|&v| v == START));
        assert!((expected(1600.0, 1400.0) - 0.7597).abs() < 1e-4);
    }
}
