//! What a steering filter did to one raw steering command: the paper's CBF
//! ([`crate::cbf`]) and the footprint barrier ([`crate::footprint`]) both
//! answer with it.

/// What the filter did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Filtered {
    pub steer: f64,
    /// The returned steering differs from the (clipped) raw one.
    pub changed: bool,
    /// Some steering in the box satisfies every constraint.
    pub feasible: bool,
}
