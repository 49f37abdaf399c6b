//! Paddock's trainer: learned controllers from driving data.
//!
//! - [`dataset`]: samples from MCAP files (race logs, `paddock collect`
//!   output, rosbag2 recordings, a trainer's shards);
//! - [`train`]: the losses and Adam steps (ELBO, NLL);
//! - [`np_gradient`], [`resmlp_gradient`]: the NPs' and the Res-MLP's step
//!   written out by hand (what [`train`] runs), over `dense` (private: dense
//!   layers over one flat parameter vector);
//! - [`offline`]: `paddock train`, a whole training run and its files;
//! - [`metrics`]: a batch's loss, MAE and NLL, and `metrics.csv`, written and read by column name;
//! - [`plot`]: training curves as SVG;
//! - [`ingest`]: recorded sample batches into a dataset, exactly once;
//! - [`server`]: `paddock trainer`, collecting over Zenoh and serving weights;
//! - [`online`]: its replay buffer and training thread.

pub mod dataset;
pub(crate) mod dense;
pub mod ingest;
pub mod metrics;
pub mod np_gradient;
pub mod offline;
pub mod online;
pub mod plot;
pub mod resmlp_gradient;
pub mod server;
pub mod train;

/// Flushes denormal floats to zero on this thread (x86 MXCSR FTZ and DAZ).
///
/// Adam's moment estimates of units that stop receiving gradient (dead
/// ReLUs) decay geometrically into the denormal range after about 800
/// steps, and arithmetic on denormals is some 100 times slower: without
/// this, the second thousand steps of a run took 18 s instead of 11 s.
/// Values below 1.2e-38 do not matter to training.
pub fn flush_denormals() {
    #[cfg(target_arch = "x86_64")]
    {
        let mut csr: u32 = 0;
        // SAFETY: reads and writes this thread's MXCSR register only; FTZ
        // (bit 15) and DAZ (bit 6) change only how denormals round.
        unsafe {
            std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack));
            csr |= 0x8040;
            std::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack));
        }
    }
}
