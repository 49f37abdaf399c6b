//! The paper's measurement-based control barrier function (CBF) steering
//! filter, and a multi-beam variant.
//!
//! From the closest beam (range d, angle phi) of the clipped, smoothed scan:
//!
//! ```text
//! h     = d_phi - d_safe          (d_phi: d minus the body offset at phi)
//! L_f h = -v cos(phi)
//! L_g h = (v / L) d_phi sin(phi)
//! delta* = argmin 1/2 (delta - delta_raw)^2
//!          s.t. L_f h + L_g h delta + alpha h >= 0,  |delta| <= delta_max
//! ```
//!
//! Written `a delta + b >= 0` with `a = L_g h`, `b = L_f h + alpha h`, the
//! one-variable QP has a closed form ([`solve_closed_form`]): the projection
//! of delta_raw onto the half-line `{a delta + b >= 0}` clipped to the box.
//! When the half-line misses the box the constraint is infeasible and the box
//! end that violates it least is returned. When |a| <= `eps` (v = 0, or the
//! closest beam straight ahead or behind) steering cannot change h-dot: the
//! constraint is treated as `b >= 0` (feasible or not, independent of
//! delta) and delta_raw clipped to the box is returned. [`solve_clarabel`]
//! solves the same QP with clarabel, falling back to the closed form's
//! answer when clarabel reports it infeasible.
//!
//! Angle convention: with phi the true beam angle (left positive), the
//! paper's L_g h pushes the steering *towards* the closest obstacle. The
//! published node therefore feeds the filter mirrored angles (`linspace(+fov/2,
//! -fov/2)` over ROS-ordered beams) so that it steers away; `mirror_angles`
//! (default true) does the same. Body offsets as the published node: beams
//! with |phi| in [90, 135] deg lose half the car's width (0.16 m), the rest
//! the lidar-to-bumper distance (0.055 m); d_phi is kept >= 0.
//!
//! The scan is clipped to [0, max_range] (NaN -> 0) and smoothed by a
//! moving average of 3 that averages only the beams that exist at the two
//! ends (the published node pads with zeros, which makes the two end beams
//! look 1/3 closer than they are and turns an empty scan into an obstacle
//! behind the car). When even the closest beam is at max_range there is no
//! obstacle in range and the command passes unchanged.
//!
//! The multi-beam variant cuts the scan into `sectors` angular sectors and
//! adds one constraint per sector's closest beam that some steering in the
//! box can satisfy (the others, typically beams straight ahead, cannot be
//! helped by steering and are counted infeasible); clarabel solves it. When
//! those are infeasible together, the single closest-beam filter's answer is
//! used.
//!
//! `filter = "footprint"` replaces both by [`crate::footprint`]'s filter: the
//! barrier over the car's whole body and a short rollout, which never
//! changes a command that keeps the body clear.

use crate::filtered::Filtered;
use crate::footprint::{FootprintConfig, FootprintFilter};
use crate::ftg::SpeedConfig;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CbfSolver {
    #[default]
    ClosedForm,
    Clarabel,
}

/// Which filter runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CbfFilter {
    /// The paper's closest-beam CBF-QP (or its sectors variant).
    #[default]
    Paper,
    /// The footprint barrier over a rollout ([`crate::footprint`]).
    Footprint,
}

impl CbfFilter {
    pub fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Footprint => "footprint",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CbfConfig {
    pub filter: CbfFilter,
    pub d_safe: f64,
    pub alpha: f64,
    /// L = lf + lr of the F1TENTH car.
    pub wheelbase: f64,
    pub max_steer: f64,
    pub max_range: f32,
    pub mirror_angles: bool,
    pub front_offset: f64,
    pub side_offset: f64,
    /// |L_g h| at or below this: steering does not change h-dot.
    pub eps: f64,
    pub solver: CbfSolver,
    /// 1: the paper's closest-beam filter; k > 1: one constraint per sector.
    pub sectors: usize,
    /// The footprint filter's parameters (`filter = "footprint"`).
    pub footprint: FootprintConfig,
}

impl Default for CbfConfig {
    fn default() -> Self {
        Self {
            d_safe: 0.1,
            alpha: 2.0,
            wheelbase: 0.15875 + 0.17145,
            max_steer: 0.6981,
            max_range: 6.0,
            mirror_angles: true,
            front_offset: 0.055,
            side_offset: 0.16,
            eps: 1e-9,
            solver: CbfSolver::ClosedForm,
            sectors: 1,
            filter: CbfFilter::Paper,
            footprint: FootprintConfig::default(),
        }
    }
}

impl CbfConfig {
    /// | field | range |
    /// |---|---|
    /// | d_safe | [0, 5] m |
    /// | alpha | (0, 1000] |
    /// | wheelbase | (0, 2] m |
    /// | max_steer | (0, 1.57] rad |
    /// | max_range | (0, 200] m |
    /// | front_offset, side_offset | [0, 2] m |
    /// | eps | [0, 1] |
    /// | sectors | [1, 360] |
    /// | footprint | see [`FootprintConfig::validate`] |
    pub fn validate(&self, f: &bounds::Fields) -> Result<(), bounds::Invalid> {
        self.footprint.validate(&f.nested("footprint"))?;
        f.float("d_safe", self.d_safe, 0.0, 5.0)?;
        f.positive("alpha", self.alpha, 1000.0)?;
        f.positive("wheelbase", self.wheelbase, 2.0)?;
        f.positive("max_steer", self.max_steer, 1.57)?;
        f.positive("max_range", self.max_range as f64, 200.0)?;
        f.float("front_offset", self.front_offset, 0.0, 2.0)?;
        f.float("side_offset", self.side_offset, 0.0, 2.0)?;
        f.float("eps", self.eps, 0.0, 1.0)?;
        f.int("sectors", self.sectors, 1, 360)
    }
}

/// One constraint `a delta + b >= 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Constraint {
    pub a: f64,
    pub b: f64,
    /// The beam's smoothed range (m).
    pub range: f64,
}

/// The closed-form solution of the one-constraint QP.
pub fn solve_closed_form(raw: f64, c: Constraint, max_steer: f64, eps: f64) -> Filtered {
    let clipped = raw.clamp(-max_steer, max_steer);
    if c.a.abs() <= eps {
        return Filtered {
            steer: clipped,
            changed: false,
            feasible: c.b >= 0.0,
        };
    }
    let bound = -c.b / c.a;
    // a > 0: delta >= bound; a < 0: delta <= bound.
    let (steer, feasible) = if c.a > 0.0 {
        (
            raw.max(bound).clamp(-max_steer, max_steer),
            bound <= max_steer,
        )
    } else {
        (
            raw.min(bound).clamp(-max_steer, max_steer),
            bound >= -max_steer,
        )
    };
    Filtered {
        steer,
        changed: steer != clipped,
        feasible,
    }
}

/// The same QP (any number of constraints) solved by clarabel. None when
/// clarabel finds it infeasible or fails.
pub fn solve_clarabel(raw: f64, cs: &[Constraint], max_steer: f64) -> Option<f64> {
    let p = CscMatrix::new(1, 1, vec![0, 1], vec![0], vec![1.0]);
    let q = [-raw];
    // Rows: -a_i delta + s = b_i (s >= 0 <=> a_i delta + b_i >= 0), then the box.
    let m = cs.len() + 2;
    let mut vals: Vec<f64> = cs.iter().map(|c| -c.a).collect();
    vals.extend([1.0, -1.0]);
    let a = CscMatrix::new(m, 1, vec![0, m], (0..m).collect(), vals);
    let mut b: Vec<f64> = cs.iter().map(|c| c.b).collect();
    b.extend([max_steer, max_steer]);
    let cones = [NonnegativeConeT(m)];
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_abs(1e-14)
        .tol_gap_rel(1e-14)
        .tol_feas(1e-12)
        .tol_ktratio(1e-12)
        .max_iter(100)
        .presolve_enable(false)
        .build()
        .ok()?;
    let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings).ok()?;
    solver.solve();
    match solver.solution.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => Some(solver.solution.x[0]),
        _ => None,
    }
}

/// The CBF filter with its buffers.
#[derive(Debug, Clone, Default)]
pub struct Cbf {
    pub config: CbfConfig,
    clipped: Vec<f32>,
    smoothed: Vec<f32>,
    buffer: Vec<Constraint>,
    footprint: FootprintFilter,
    /// The footprint filter's inputs: the last steering sent, the speed rule.
    last_steer: f64,
    pub speed: SpeedConfig,
    /// Ticks the filter changed the command, and ticks it ran.
    pub changed: u64,
    pub ticks: u64,
    pub infeasible: u64,
}

impl Cbf {
    pub fn new(config: CbfConfig) -> Self {
        Self {
            config,
            footprint: FootprintFilter::new(config.footprint),
            ..Self::default()
        }
    }

    /// The steering the car was last sent (the footprint filter's start).
    pub fn sent(&mut self, steer: f64) {
        self.last_steer = steer;
    }

    fn constraint(&self, d: f32, angle: f64, v: f64) -> Constraint {
        let c = &self.config;
        let phi = if c.mirror_angles { -angle } else { angle };
        let abs_deg = phi.abs().to_degrees();
        let offset = if (90.0..=135.0).contains(&abs_deg) {
            c.side_offset
        } else {
            c.front_offset
        };
        let d_phi = (d as f64 - offset).max(0.0);
        let h = d_phi - c.d_safe;
        Constraint {
            a: v / c.wheelbase * d_phi * phi.sin(),
            b: -v * phi.cos() + c.alpha * h,
            range: d as f64,
        }
    }

    /// The constraints for one scan: the closest beam of each sector.
    pub fn constraints(
        &mut self,
        ranges: &[f32],
        angle_min: f32,
        increment: f32,
        v: f64,
        out: &mut Vec<Constraint>,
    ) {
        out.clear();
        let max = self.config.max_range;
        let n = ranges.len();
        if n == 0 {
            return;
        }
        // Clip (NaN -> 0: f32::max ignores NaN), then the 3-beam average of
        // the beams that exist, in two vectorisable passes.
        self.clipped.clear();
        self.clipped
            .extend(ranges.iter().map(|&r| r.max(0.0).min(max)));
        let r = &self.clipped;
        self.smoothed.clear();
        self.smoothed.resize(n, 0.0);
        if n == 1 {
            self.smoothed[0] = r[0];
        } else {
            self.smoothed[0] = (r[0] + r[1]) * 0.5;
            self.smoothed[n - 1] = (r[n - 2] + r[n - 1]) * 0.5;
            for (o, w) in self.smoothed[1..n - 1].iter_mut().zip(r.windows(3)) {
                *o = (w[0] + w[1] + w[2]) * (1.0 / 3.0);
            }
        }
        let sm = &self.smoothed;
        let at = |i: usize| sm[i];
        let k = self.config.sectors.clamp(1, n);
        for s in 0..k {
            let (lo, hi) = (s * n / k, (s + 1) * n / k);
            if lo == hi {
                continue;
            }
            // The first minimum, as np.argmin.
            let (mut best, mut d) = (lo, at(lo));
            for i in lo + 1..hi {
                let v = at(i);
                if v < d {
                    (best, d) = (i, v);
                }
            }
            if d >= max {
                continue; // nothing in range in this sector
            }
            let angle = angle_min as f64 + best as f64 * increment as f64;
            out.push(self.constraint(d, angle, v));
        }
    }

    /// Filters `raw` for one scan at forward speed `v`; counts what it did.
    pub fn filter(
        &mut self,
        ranges: &[f32],
        angle_min: f32,
        increment: f32,
        v: f64,
        raw: f64,
    ) -> Filtered {
        // The constraint buffer is reused from tick to tick.
        let mut cs = std::mem::take(&mut self.buffer);
        let out = self.decide(ranges, angle_min, increment, v, raw, &mut cs);
        self.buffer = cs;
        self.count(out)
    }

    fn decide(
        &mut self,
        ranges: &[f32],
        angle_min: f32,
        increment: f32,
        v: f64,
        raw: f64,
        cs: &mut Vec<Constraint>,
    ) -> Filtered {
        let c = self.config;
        let clipped = raw.clamp(-c.max_steer, c.max_steer);
        if ranges.is_empty() || !raw.is_finite() || !v.is_finite() {
            Filtered {
                steer: if raw.is_finite() { clipped } else { 0.0 },
                changed: !raw.is_finite(),
                feasible: false,
            }
        } else if c.filter == CbfFilter::Footprint {
            let speed = self.speed;
            self.footprint.filter(
                ranges,
                angle_min,
                increment,
                c.max_range,
                v,
                self.last_steer,
                raw,
                &speed,
            )
        } else if c.sectors <= 1 {
            self.constraints(ranges, angle_min, increment, v, cs);
            let Some(&closest) = cs.first() else {
                return Filtered {
                    steer: clipped,
                    changed: false,
                    feasible: true,
                };
            };
            let cf = solve_closed_form(raw, closest, c.max_steer, c.eps);
            match c.solver {
                CbfSolver::ClosedForm => cf,
                CbfSolver::Clarabel => {
                    let steer = if cf.feasible {
                        solve_clarabel(raw, cs, c.max_steer).unwrap_or(cf.steer)
                    } else {
                        cf.steer
                    };
                    Filtered {
                        steer,
                        changed: (steer - clipped).abs() > 1e-9,
                        feasible: cf.feasible,
                    }
                }
            }
        } else {
            self.constraints(ranges, angle_min, increment, v, cs);
            let all = cs.len();
            let in_box =
                |k: &Constraint| k.a * c.max_steer + k.b >= 0.0 || -k.a * c.max_steer + k.b >= 0.0;
            let closest = cs
                .iter()
                .copied()
                .reduce(|m, x| if x.range < m.range { x } else { m });
            cs.retain(in_box);
            let helpable = cs.len() == all;
            match (cs.is_empty(), closest) {
                (_, None) => Filtered {
                    steer: clipped,
                    changed: false,
                    feasible: true,
                },
                (true, Some(k)) => solve_closed_form(raw, k, c.max_steer, c.eps),
                (false, Some(k)) => match solve_clarabel(raw, cs, c.max_steer) {
                    Some(steer) => Filtered {
                        steer,
                        changed: (steer - clipped).abs() > 1e-9,
                        feasible: helpable,
                    },
                    None => {
                        // Infeasible together: the closest beam alone decides.
                        let mut f = solve_closed_form(raw, k, c.max_steer, c.eps);
                        f.feasible = false;
                        f
                    }
                },
            }
        }
    }

    fn count(&mut self, out: Filtered) -> Filtered {
        self.ticks += 1;
        self.changed += u64::from(out.changed);
        self.infeasible += u64::from(!out.feasible);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    const MAX: f64 = 0.6981;

    fn satisfies(c: Constraint, d: f64) -> bool {
        c.a * d + c.b >= -1e-9
    }

    #[test]
    fn closed_form_and_clarabel_agree_on_random_cases() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (mut feasible, mut infeasible) = (0, 0);
        for _ in 0..10_000 {
            let raw = rng.random_range(-1.0..1.0);
            let c = Constraint {
                a: rng.random_range(-20.0..20.0),
                b: rng.random_range(-6.0..6.0),
                range: 1.0,
            };
            let cf = solve_closed_form(raw, c, MAX, 1e-9);
            match solve_clarabel(raw, &[c], MAX) {
                Some(x) => {
                    assert!(cf.feasible, "clarabel solved an infeasible case {c:?}");
                    assert!(
                        (x - cf.steer).abs() < 1e-6,
                        "raw {raw} {c:?}: {x} vs {}",
                        cf.steer
                    );
                    assert!(satisfies(c, cf.steer));
                    feasible += 1;
                }
                None => {
                    assert!(
                        !cf.feasible,
                        "clarabel failed a feasible case {c:?} raw {raw}"
                    );
                    infeasible += 1;
                }
            }
        }
        assert!(
            feasible > 8_000,
            "{feasible} feasible, {infeasible} infeasible"
        );
    }

    #[test]
    fn feasible_means_the_constraint_holds() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        for _ in 0..10_000 {
            let raw = rng.random_range(-2.0..2.0);
            let c = Constraint {
                a: rng.random_range(-5.0..5.0),
                b: rng.random_range(-3.0..3.0),
                range: 1.0,
            };
            let f = solve_closed_form(raw, c, MAX, 1e-9);
            assert!(f.steer.abs() <= MAX);
            // Feasible iff some box point satisfies it; then ours does.
            let exists = satisfies(c, MAX) || satisfies(c, -MAX);
            assert_eq!(f.feasible, exists, "{c:?}");
            if exists {
                assert!(satisfies(c, f.steer), "{c:?} raw {raw} -> {}", f.steer);
            }
        }
    }

    fn scan_with(n: usize, f: impl Fn(usize) -> f32) -> Vec<f32> {
        (0..n).map(f).collect()
    }
    const A0: f32 = -2.35;
    const INC: f32 = 4.7 / 1079.0;

    #[test]
    fn zero_speed_changes_nothing() {
        let mut cbf = Cbf::new(CbfConfig::default());
        let scan = scan_with(1080, |i| if i == 900 { 0.12 } else { 3.0 });
        let f = cbf.filter(&scan, A0, INC, 0.0, 0.3);
        assert_eq!(f.steer, 0.3);
        assert!(!f.changed);
    }

    #[test]
    fn no_obstacle_in_range_changes_nothing() {
        let mut cbf = Cbf::new(CbfConfig::default());
        let scan = vec![f32::INFINITY; 1080];
        let f = cbf.filter(&scan, A0, INC, 5.0, -0.4);
        assert_eq!((f.steer, f.changed, f.feasible), (-0.4, false, true));
        assert_eq!(cbf.changed, 0);
    }

    #[test]
    fn a_close_wall_on_the_left_steers_right() {
        let mut cbf = Cbf::new(CbfConfig::default());
        // Closest beam 60 degrees to the left, 0.3 m away, at 5 m/s.
        let i = ((60f32.to_radians() - A0) / INC).round() as usize;
        let scan = scan_with(1080, |j| if j.abs_diff(i) <= 2 { 0.3 } else { 4.0 });
        let f = cbf.filter(&scan, A0, INC, 5.0, 0.4);
        assert!(f.changed && f.feasible, "{f:?}");
        assert!(f.steer < 0.0, "{f:?}");
        assert_eq!(cbf.changed, 1);
    }

    #[test]
    fn infeasible_constraint_returns_the_least_violating_steer() {
        // a > 0 but the bound lies beyond +max: +max violates least.
        let f = solve_closed_form(
            -0.2,
            Constraint {
                a: 1.0,
                b: -5.0,
                range: 1.0,
            },
            MAX,
            1e-9,
        );
        assert_eq!((f.steer, f.feasible, f.changed), (MAX, false, true));
        // |a| ~ 0 and b < 0: no steering helps; raw (clipped) is kept.
        let f = solve_closed_form(
            0.9,
            Constraint {
                a: 1e-12,
                b: -1.0,
                range: 1.0,
            },
            MAX,
            1e-9,
        );
        assert_eq!((f.steer, f.feasible, f.changed), (MAX, false, false));
        assert!(solve_clarabel(
            -0.2,
            &[Constraint {
                a: 1.0,
                b: -5.0,
                range: 1.0
            }],
            MAX
        )
        .is_none());
    }

    #[test]
    fn multi_beam_satisfies_every_sector() {
        let mut cbf = Cbf::new(CbfConfig {
            sectors: 8,
            ..Default::default()
        });
        let beam = |deg: f32| ((deg.to_radians() - A0) / INC).round() as usize;
        let (left, right) = (beam(70.0), beam(-100.0));
        let scan = scan_with(1080, |j| {
            if j.abs_diff(left) <= 2 {
                0.5
            } else if j.abs_diff(right) <= 2 {
                0.6
            } else {
                9.0
            }
        });
        let f = cbf.filter(&scan, A0, INC, 4.0, 0.5);
        let mut cs = Vec::new();
        cbf.constraints(&scan, A0, INC, 4.0, &mut cs);
        // Only the two sectors with something in range constrain.
        assert_eq!(cs.len(), 2);
        assert!(f.feasible && f.changed && f.steer < 0.5, "{f:?}");
        for c in cs {
            assert!(satisfies(c, f.steer), "{c:?} at {}", f.steer);
        }
    }

    #[test]
    fn nan_commands_become_straight() {
        let mut cbf = Cbf::new(CbfConfig::default());
        let f = cbf.filter(&[1.0; 1080], A0, INC, 3.0, f64::NAN);
        assert_eq!(f.steer, 0.0);
    }
}
