//! The F1TENTH vehicle: the single-track dynamic model exactly as f1tenth_gym
//! (v0.2.1) steps it.
//!
//! One [`Vehicle::step`] does, in order:
//! 1. the steering delay buffer (a FIFO of `steer_delay_steps` commands; while
//!    it holds fewer, the applied steer target is 0);
//! 2. the f1tenth "pid" turning (target steer, target speed) into
//!    (steering velocity, acceleration);
//! 3. the CommonRoad single-track model (steering-velocity and acceleration
//!    constraints, kinematic single-track below |v| < 0.5 m/s, and by default
//!    in reverse too: see [`VehicleParams::kinematic_reverse`]) integrated
//!    with RK4 or Euler over `dt`;
//! 4. yaw wrapped once into [0, 2 pi).

use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::f64::consts::PI;

const GRAVITY: f64 = 9.81;

/// Vehicle parameters; defaults are f1tenth_gym's F1TENTH car.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VehicleParams {
    pub mu: f64,
    pub c_sf: f64,
    pub c_sr: f64,
    pub lf: f64,
    pub lr: f64,
    pub h: f64,
    pub m: f64,
    pub i: f64,
    pub s_min: f64,
    pub s_max: f64,
    pub sv_min: f64,
    pub sv_max: f64,
    pub v_switch: f64,
    pub a_max: f64,
    pub v_min: f64,
    pub v_max: f64,
    pub width: f64,
    pub length: f64,
    /// Number of commands the steering target lags behind (f1tenth_gym: 2).
    pub steer_delay_steps: usize,
    /// Use the kinematic model whenever v < 0.5 m/s, reversing included.
    /// f1tenth_gym switches only for |v| < 0.5 and so integrates the dynamic
    /// model in reverse, where its 1/v terms are unstable (at -1.5 m/s the
    /// yaw rate diverges within a second). `false` is f1tenth_gym exactly.
    pub kinematic_reverse: bool,
}

impl Default for VehicleParams {
    fn default() -> Self {
        Self {
            mu: 1.0489,
            c_sf: 4.718,
            c_sr: 5.4562,
            lf: 0.15875,
            lr: 0.17145,
            h: 0.074,
            m: 3.74,
            i: 0.04712,
            s_min: -0.4189,
            s_max: 0.4189,
            sv_min: -3.2,
            sv_max: 3.2,
            v_switch: 7.319,
            a_max: 9.51,
            v_min: -5.0,
            v_max: 20.0,
            width: 0.31,
            length: 0.58,
            steer_delay_steps: 2,
            kinematic_reverse: true,
        }
    }
}

impl VehicleParams {
    /// Wheelbase lf + lr.
    pub fn wheelbase(&self) -> f64 {
        self.lf + self.lr
    }

    /// Every field in its range (a 1:10 car's: masses of grams to 100 kg,
    /// lengths to a few metres, speeds to 100 m/s).
    ///
    /// | field | range |
    /// |---|---|
    /// | mu | (0, 10] |
    /// | c_sf, c_sr | (0, 100] |
    /// | lf, lr, h | lf, lr (0, 2]; h [0, 2] m |
    /// | m | (0, 100] kg |
    /// | i | (0, 100] kg m^2, and i >= 0.001 m^2 x m |
    /// | s_min < s_max | [-1.57, 1.57] rad |
    /// | sv_min < sv_max | [-100, 100] rad/s |
    /// | v_switch, a_max | (0, 100] |
    /// | v_min < v_max | [-100, 100] m/s |
    /// | width | (0, 2] m; length (0, 4] m |
    /// | steer_delay_steps | [0, 100] |
    pub fn validate(&self, f: &bounds::Fields) -> Result<(), bounds::Invalid> {
        f.positive("mu", self.mu, 10.0)?;
        f.positive("c_sf", self.c_sf, 100.0)?;
        f.positive("c_sr", self.c_sr, 100.0)?;
        f.positive("lf", self.lf, 2.0)?;
        f.positive("lr", self.lr, 2.0)?;
        f.float("h", self.h, 0.0, 2.0)?;
        f.positive("m", self.m, 100.0)?;
        f.positive("i", self.i, 100.0)?;
        // A yaw radius of gyration sqrt(i / m) under about 2.3 cm makes the
        // single-track model diverge at dt = 0.01 (found by the property
        // test: m = 87 kg with the default i); 3.2 cm keeps a 2x margin.
        if self.i < MIN_GYRATION_SQ * self.m {
            return Err(f.invalid(
                "i",
                self.i,
                format!(
                    "at least {MIN_GYRATION_SQ} m^2 times m = {} kg, {} (a yaw radius of gyration under 3.2 cm makes the model diverge)",
                    self.m,
                    MIN_GYRATION_SQ * self.m
                ),
            ));
        }
        f.float("s_min", self.s_min, -1.57, 1.57)?;
        f.float("s_max", self.s_max, -1.57, 1.57)?;
        f.ordered("s_min", self.s_min, "s_max", self.s_max)?;
        f.float("sv_min", self.sv_min, -100.0, 100.0)?;
        f.float("sv_max", self.sv_max, -100.0, 100.0)?;
        f.ordered("sv_min", self.sv_min, "sv_max", self.sv_max)?;
        f.positive("v_switch", self.v_switch, 100.0)?;
        f.positive("a_max", self.a_max, 100.0)?;
        f.float("v_min", self.v_min, -100.0, 100.0)?;
        f.float("v_max", self.v_max, -100.0, 100.0)?;
        f.ordered("v_min", self.v_min, "v_max", self.v_max)?;
        f.positive("width", self.width, 2.0)?;
        f.positive("length", self.length, 4.0)?;
        f.int("steer_delay_steps", self.steer_delay_steps, 0, 100)
    }
}

/// The least `i / m` (m^2) a vehicle may have (see [`VehicleParams::validate`]).
pub const MIN_GYRATION_SQ: f64 = 1e-3;

/// Numerical integrator of one physics step.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    Serialize,
    Deserialize,
    strum::EnumString,
    strum::Display,
    strum::VariantNames,
)]
#[serde(rename_all = "lowercase")]
#[strum(serialize_all = "lowercase")]
pub enum Integrator {
    #[default]
    Rk4,
    Euler,
}

/// The single-track state `[x, y, steer, v, yaw, yaw_rate, slip]`, as f1tenth_gym orders it.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct State {
    pub x: f64,
    pub y: f64,
    pub steer: f64,
    pub v: f64,
    pub yaw: f64,
    pub yaw_rate: f64,
    pub slip: f64,
}

impl State {
    fn to_array(self) -> [f64; 7] {
        [
            self.x,
            self.y,
            self.steer,
            self.v,
            self.yaw,
            self.yaw_rate,
            self.slip,
        ]
    }
    fn from_array(a: [f64; 7]) -> Self {
        Self {
            x: a[0],
            y: a[1],
            steer: a[2],
            v: a[3],
            yaw: a[4],
            yaw_rate: a[5],
            slip: a[6],
        }
    }
    /// A car at rest at a pose.
    pub fn at_pose(x: f64, y: f64, yaw: f64) -> Self {
        Self {
            x,
            y,
            yaw,
            ..Self::default()
        }
    }
}

/// One car's physics: its parameters, state and steering delay buffer.
#[derive(Debug, Clone)]
pub struct Vehicle {
    pub params: VehicleParams,
    pub state: State,
    steer_buffer: VecDeque<f64>,
}

impl Vehicle {
    pub fn new(params: VehicleParams, state: State) -> Self {
        Self {
            params,
            state,
            steer_buffer: VecDeque::with_capacity(params.steer_delay_steps + 1),
        }
    }

    /// Puts the car at rest at `state` and empties the steering delay buffer.
    pub fn reset(&mut self, state: State) {
        self.state = state;
        self.steer_buffer.clear();
    }

    /// f1tenth_gym's response to a collision (`state[3:] = 0`): speed, yaw,
    /// yaw rate and slip become 0; position, steering angle and the
    /// steering delay buffer stay. The yaw too is f1tenth_gym's own quirk,
    /// kept for parity (see [`crate::ttc`]).
    pub fn stop_as_f1tenth_gym(&mut self) {
        let s = &mut self.state;
        s.v = 0.0;
        s.yaw = 0.0;
        s.yaw_rate = 0.0;
        s.slip = 0.0;
    }

    /// Advances the car by `dt` seconds under the command (target steering angle,
    /// target speed).
    pub fn step(&mut self, steer_cmd: f64, speed_cmd: f64, dt: f64, integrator: Integrator) {
        let p = &self.params;
        // 1. steering delay.
        let steer_target = if self.steer_buffer.len() < p.steer_delay_steps {
            0.0
        } else {
            self.steer_buffer.pop_back().unwrap_or(0.0)
        };
        if p.steer_delay_steps == 0 {
            // No delay: the command is applied at once.
            self.step_with_target(steer_cmd, speed_cmd, dt, integrator);
            return;
        }
        self.steer_buffer.push_front(steer_cmd);
        self.step_with_target(steer_target, speed_cmd, dt, integrator);
    }

    fn step_with_target(&mut self, steer: f64, speed: f64, dt: f64, integrator: Integrator) {
        let p = self.params;
        // 2. the "pid".
        let (accl, sv) = pid(speed, steer, self.state.v, self.state.steer, &p);
        let u = [sv, accl];
        // 3. integrate.
        let x = self.state.to_array();
        let next = match integrator {
            Integrator::Rk4 => {
                let k1 = dynamics_st(&x, u, &p);
                let k2 = dynamics_st(&axpy(&x, dt / 2.0, &k1), u, &p);
                let k3 = dynamics_st(&axpy(&x, dt / 2.0, &k2), u, &p);
                let k4 = dynamics_st(&axpy(&x, dt, &k3), u, &p);
                let mut out = x;
                for i in 0..7 {
                    out[i] = x[i] + dt * (1.0 / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
                }
                out
            }
            Integrator::Euler => axpy(&x, dt, &dynamics_st(&x, u, &p)),
        };
        let mut s = State::from_array(next);
        // 4. yaw wrapped once, as f1tenth_gym does.
        if s.yaw > 2.0 * PI {
            s.yaw -= 2.0 * PI;
        } else if s.yaw < 0.0 {
            s.yaw += 2.0 * PI;
        }
        self.state = s;
    }
}

fn axpy(x: &[f64; 7], a: f64, k: &[f64; 7]) -> [f64; 7] {
    let mut out = *x;
    for i in 0..7 {
        out[i] = x[i] + a * k[i];
    }
    out
}

/// f1tenth_gym's `pid`: returns (acceleration, steering velocity).
fn pid(
    speed: f64,
    steer: f64,
    current_speed: f64,
    current_steer: f64,
    p: &VehicleParams,
) -> (f64, f64) {
    let steer_diff = steer - current_steer;
    let sv = if steer_diff.abs() > 1e-4 {
        steer_diff.signum() * p.sv_max
    } else {
        0.0
    };
    let vel_diff = speed - current_speed;
    let kp = if current_speed > 0.0 {
        if vel_diff > 0.0 {
            10.0 * p.a_max / p.v_max
        } else {
            10.0 * p.a_max / -p.v_min
        }
    } else if vel_diff > 0.0 {
        2.0 * p.a_max / p.v_max
    } else {
        2.0 * p.a_max / -p.v_min
    };
    (kp * vel_diff, sv)
}

fn accl_constraints(vel: f64, accl: f64, p: &VehicleParams) -> f64 {
    let pos_limit = if vel > p.v_switch {
        p.a_max * p.v_switch / vel
    } else {
        p.a_max
    };
    if (vel <= p.v_min && accl <= 0.0) || (vel >= p.v_max && accl >= 0.0) {
        0.0
    } else if accl <= -p.a_max {
        -p.a_max
    } else if accl >= pos_limit {
        pos_limit
    } else {
        accl
    }
}

fn steering_constraint(steer: f64, sv: f64, p: &VehicleParams) -> f64 {
    if (steer <= p.s_min && sv <= 0.0) || (steer >= p.s_max && sv >= 0.0) {
        0.0
    } else if sv <= p.sv_min {
        p.sv_min
    } else if sv >= p.sv_max {
        p.sv_max
    } else {
        sv
    }
}

/// CommonRoad single-track dynamics with f1tenth_gym's kinematic switch.
fn dynamics_st(x: &[f64; 7], u_init: [f64; 2], p: &VehicleParams) -> [f64; 7] {
    let u0 = steering_constraint(x[2], u_init[0], p);
    let u1 = accl_constraints(x[3], u_init[1], p);
    let (lf, lr, h, m, i, mu) = (p.lf, p.lr, p.h, p.m, p.i, p.mu);
    let (c_sf, c_sr) = (p.c_sf, p.c_sr);
    if x[3].abs() < 0.5 || (p.kinematic_reverse && x[3] < 0.0) {
        let lwb = lf + lr;
        [
            x[3] * x[4].cos(),
            x[3] * x[4].sin(),
            u0,
            u1,
            x[3] / lwb * x[2].tan(),
            u1 / lwb * x[2].tan() + x[3] / (lwb * x[2].cos().powi(2)) * u0,
            0.0,
        ]
    } else {
        let g = GRAVITY;
        let front = g * lr - u1 * h;
        let rear = g * lf + u1 * h;
        [
            x[3] * (x[6] + x[4]).cos(),
            x[3] * (x[6] + x[4]).sin(),
            u0,
            u1,
            x[5],
            -mu * m / (x[3] * i * (lr + lf))
                * (lf * lf * c_sf * front + lr * lr * c_sr * rear)
                * x[5]
                + mu * m / (i * (lr + lf)) * (lr * c_sr * rear - lf * c_sf * front) * x[6]
                + mu * m / (i * (lr + lf)) * lf * c_sf * front * x[2],
            (mu / (x[3] * x[3] * (lr + lf)) * (c_sr * rear * lr - c_sf * front * lf) - 1.0) * x[5]
                - mu / (x[3] * (lr + lf)) * (c_sr * rear + c_sf * front) * x[6]
                + mu / (x[3] * (lr + lf)) * (c_sf * front) * x[2],
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_input_keeps_the_car_still() {
        let mut car = Vehicle::new(VehicleParams::default(), State::default());
        for _ in 0..1000 {
            car.step(0.0, 0.0, 0.01, Integrator::Rk4);
        }
        assert_eq!(car.state, State::default());
    }

    #[test]
    fn braking_from_5_mps_stops_the_car() {
        let mut car = Vehicle::new(VehicleParams::default(), State::default());
        for _ in 0..300 {
            car.step(0.0, 5.0, 0.01, Integrator::Rk4);
        }
        assert!(
            (car.state.v - 5.0).abs() < 0.05,
            "reached {} m/s",
            car.state.v
        );
        let x_at_brake = car.state.x;
        for _ in 0..300 {
            car.step(0.0, 0.0, 0.01, Integrator::Rk4);
        }
        assert!(car.state.v.abs() < 1e-3, "still at {} m/s", car.state.v);
        assert!(car.state.x > x_at_brake);
        // Stopping distance under a_max deceleration is at least v^2 / (2 a_max).
        assert!(car.state.x - x_at_brake > 25.0 / (2.0 * 9.51) - 1e-6);
    }

    #[test]
    fn reversing_is_stable() {
        let mut car = Vehicle::new(VehicleParams::default(), State::default());
        for _ in 0..1000 {
            car.step(0.1, -2.0, 0.01, Integrator::Rk4);
        }
        let s = car.state;
        assert!(
            (s.v + 2.0).abs() < 1e-3 && s.yaw_rate.abs() < 1.0 && s.x.is_finite(),
            "{s:?}"
        );
    }

    #[test]
    fn steering_is_delayed_two_commands() {
        let mut car = Vehicle::new(VehicleParams::default(), State::default());
        car.step(0.3, 0.0, 0.01, Integrator::Euler);
        car.step(0.3, 0.0, 0.01, Integrator::Euler);
        assert_eq!(car.state.steer, 0.0);
        car.step(0.3, 0.0, 0.01, Integrator::Euler);
        assert!(car.state.steer > 0.0);
    }
}
