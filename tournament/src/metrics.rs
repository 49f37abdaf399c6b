//! An entrant's figures over a set of its rows (one track's time trials,
//! its head-to-head races, everything): the paper's lap time, collisions
//! and both steering-rate figures, completion, DNFs, deadlines, CBF changes
//! and compute.

use crate::runner::Row;
use serde::{Deserialize, Serialize};
use wire::json::nan_as_null;
use wire::stats::{mean, std_dev};

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct Metrics {
    pub runs: usize,
    /// Over every lap driven (NaN with none).
    #[serde(with = "nan_as_null")]
    pub lap_time_mean_s: f64,
    pub lap_time_std_s: f64,
    #[serde(with = "nan_as_null")]
    pub lap_time_best_s: f64,
    /// Laps driven.
    pub laps: usize,
    pub collisions_per_run: f64,
    /// The paper's figure: |mean(dδ/dt)| of the signed rate, mean over runs.
    #[serde(with = "nan_as_null")]
    pub steer_rate_abs_of_mean_rad_s: f64,
    /// mean |dδ/dt|, mean over runs.
    #[serde(with = "nan_as_null")]
    pub steer_rate_mean_of_abs_rad_s: f64,
    /// Laps done over laps scheduled.
    pub completion_rate: f64,
    pub dnf: usize,
    pub missed_deadlines: u64,
    /// Commands the CBF changed (entrants with the CBF only).
    pub cbf_changed: Option<u64>,
    /// Mean of the runs' policy compute p50 (µs).
    pub compute_us_p50: Option<f64>,
    /// Worst of the runs' policy compute p99 (µs).
    pub compute_us_p99: Option<f64>,
}

/// The metrics of `rows`.
pub fn metrics(rows: &[&Row]) -> Metrics {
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
    let per_run = |f: fn(&Row) -> f64| mean(&rows.iter().map(|r| f(r)).collect::<Vec<_>>());
    Metrics {
        runs: rows.len(),
        lap_time_mean_s: mean(&laps),
        lap_time_std_s: std_dev(&laps),
        lap_time_best_s: laps.iter().copied().fold(f64::NAN, f64::min),
        laps: laps.len(),
        collisions_per_run: rows.iter().map(|r| r.collisions as f64).sum::<f64>() / runs,
        steer_rate_abs_of_mean_rad_s: per_run(|r| r.abs_mean_steer_rate),
        steer_rate_mean_of_abs_rad_s: per_run(|r| r.mean_abs_steer_rate),
        completion_rate: if scheduled == 0 {
            0.0
        } else {
            done as f64 / scheduled as f64
        },
        dnf: rows.iter().filter(|r| r.dnf).count(),
        missed_deadlines: rows.iter().map(|r| r.missed_deadlines).sum(),
        cbf_changed: (!cbf.is_empty()).then(|| cbf.iter().sum()),
        compute_us_p50: (!p50.is_empty()).then(|| mean(&p50)),
        compute_us_p99: (!p99.is_empty()).then(|| p99.iter().copied().fold(0.0, f64::max)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(laps: u32, lap_times: &[f64], collisions: u32, cbf: Option<u64>) -> Row {
        Row {
            laps,
            laps_completed: lap_times.len() as u32,
            lap_times: lap_times.to_vec(),
            finished: lap_times.len() as u32 == laps,
            dnf: (lap_times.len() as u32) < laps,
            collisions,
            abs_mean_steer_rate: 0.01,
            mean_abs_steer_rate: 0.2,
            cbf_changed: cbf,
            compute_us_p50: Some(10.0),
            compute_us_p99: Some(collisions as f64 * 10.0),
            ..Default::default()
        }
    }

    #[test]
    fn laps_collisions_completion_and_compute_over_runs() {
        let (a, b) = (row(2, &[10.0, 12.0], 1, Some(3)), row(2, &[11.0], 3, None));
        let m = metrics(&[&a, &b]);
        assert_eq!(m.runs, 2);
        assert_eq!(m.laps, 3);
        assert!((m.lap_time_mean_s - 11.0).abs() < 1e-12);
        assert!((m.lap_time_std_s - 1.0).abs() < 1e-12);
        assert_eq!(m.lap_time_best_s, 10.0);
        assert_eq!(m.collisions_per_run, 2.0);
        assert_eq!(m.completion_rate, 0.75);
        assert_eq!(m.dnf, 1);
        assert_eq!(m.cbf_changed, Some(3));
        assert_eq!(m.compute_us_p99, Some(30.0));
        assert!((m.steer_rate_abs_of_mean_rad_s - 0.01).abs() < 1e-12);
        let none = metrics(&[]);
        assert!(none.lap_time_mean_s.is_nan() && none.cbf_changed.is_none());
        assert_eq!(none.completion_rate, 0.0);
        let json = serde_json::to_string(&none).unwrap();
        assert!(json.contains("\"lap_time_mean_s\":null"), "{json}");
        let back: Metrics = serde_json::from_str(&json).unwrap();
        assert!(back.lap_time_mean_s.is_nan());
    }
}
