//! Paddock's agents: policies and the runtime that connects them to an arena.
//!
//! - [`ftg`]: the paper's Follow-the-Gap expert;
//! - [`preprocess`]: scans to distance bins, phi*, d* (reference and paper);
//! - [`models`]: AttNP, PI-AttNP, Res-MLP and the prior MLP in candle;
//! - [`cbf`]: the control-barrier-function steering filter;
//! - [`learned`]: the learned controllers as policies;
//! - [`record`]: driving samples to a trainer, batched, resent until acknowledged;
//! - [`follow`]: new weights from a trainer, swapped in between two ticks;
//! - [`runtime`]: subscribe scan and odom, call a [`runtime::Policy`], publish the drive;
//! - [`session`]: Zenoh sessions as Paddock opens them.

pub mod cbf;
pub mod follow;
pub mod ftg;
pub mod learned;
pub mod models;
pub mod preprocess;
pub mod record;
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
