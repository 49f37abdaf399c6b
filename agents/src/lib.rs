//! Paddock's agents: policies and the runtime that connects them to an arena.
//!
//! - [`ftg`]: the paper's Follow-the-Gap expert;
//! - [`preprocess`]: scans to distance bins, phi*, d* (reference and paper);
//! - [`models`]: AttNP, PI-AttNP, Res-MLP and the prior MLP in candle;
//! - [`cbf`]: the control-barrier-function steering filter;
//! - [`footprint`]: the footprint barrier filter (`cbf = "footprint"`);
//! - [`filtered`]: what either filter did to a steering command;
//! - [`headway`]: a speed cap that keeps a time gap to what is ahead;
//! - [`learned`]: the learned controllers as policies, the CBF as a wrapper;
//! - [`build`]: a policy from its kind and parameters;
//! - [`record`]: driving samples to a trainer, batched, resent until acknowledged;
//! - [`follow`]: new weights from a trainer, swapped in between two ticks;
//! - [`runtime`]: subscribe scan and odom, call a [`Policy`], publish the drive
//!   (its doc shows how to write a policy);
//! - [`launch`]: a whole agent process (policy, recorder, follower, runtime).

pub mod build;
pub mod cbf;
pub mod filtered;
pub mod follow;
pub mod footprint;
pub mod ftg;
pub mod headway;
pub mod launch;
pub mod learned;
pub mod models;
pub mod preprocess;
pub mod record;
pub mod runtime;

pub use build::{build_policy, Kind, PolicyParams};
pub use runtime::{decide, Drive, Observation, Policy};

impl Policy for ftg::Ftg {
    fn act(&mut self, obs: &Observation) -> Drive {
        self.compute(&obs.scan.ranges).drive()
    }
}
