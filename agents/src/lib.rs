//! Paddock's agents: policies and the runtime that connects them to an arena.
//!
//! - [`ftg`]: the paper's Follow-the-Gap expert;
//! - [`runtime`]: subscribe scan and odom, call a [`runtime::Policy`], publish the drive;
//! - [`session`]: Zenoh sessions as Paddock opens them.

pub mod ftg;
pub mod runtime;
pub mod session;

pub use runtime::{Drive, Observation, Policy};

impl Policy for ftg::Ftg {
    fn act(&mut self, obs: &Observation) -> Drive {
        let out = self.compute(&obs.scan.ranges);
        Drive {
            steer: out.steer,
            speed: out.speed,
        }
    }
}
