//! What several commands share: the Zenoh flags, Ctrl-C, run folders, and
//! enum flags parsed by their names.

use anyhow::{Context, Result};
use clap::builder::{PossibleValuesParser, TypedValueParser};
use clap::Args;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use wire::session::Endpoints;

/// Zenoh endpoints, flattened into every command that opens a session.
#[derive(Args, Clone, Debug, Default)]
pub struct ZenohArgs {
    /// Zenoh endpoints to listen on (e.g. tcp/0.0.0.0:7447).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to (a router, an arena, a trainer).
    #[arg(long)]
    pub connect: Vec<String>,
}

impl From<&ZenohArgs> for Endpoints {
    fn from(z: &ZenohArgs) -> Self {
        Endpoints::new(z.listen.clone(), z.connect.clone())
    }
}

/// A flag that Ctrl-C sets: the command then ends cleanly (a race keeps its
/// results and log, a trainer its dataset and checkpoint).
pub fn stop_flag() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::Relaxed))
        .context("installing the Ctrl-C handler")?;
    Ok(stop)
}

/// `runs/<UTC timestamp><suffix>/`.
pub fn run_dir(suffix: &str) -> PathBuf {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let (days, rem) = (secs / 86400, secs % 86400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    PathBuf::from(format!(
        "runs/{y:04}{m:02}{d:02}-{:02}{:02}{:02}{suffix}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    ))
}

/// A flag whose values are an enum's names (help and errors list them).
pub fn choice<T>() -> impl TypedValueParser<Value = T>
where
    T: std::str::FromStr + strum::VariantNames + Clone + Send + Sync + 'static,
{
    PossibleValuesParser::new(T::VARIANTS).map(|s| {
        s.parse::<T>()
            .unwrap_or_else(|_| unreachable!("{s} is one of the possible values"))
    })
}

/// The default worker count: the cores.
pub fn cores() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

/// The `paddock` binary running now (agents and races are started as it).
pub fn exe() -> Result<PathBuf> {
    std::env::current_exe().context("finding the paddock binary")
}

/// A pose `X,Y,YAW` (metres, metres, radians), as `--start` and `--pose`
/// take it.
pub fn pose(s: &str) -> std::result::Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| {
            x.trim()
                .parse::<f64>()
                .map_err(|_| format!("{x:?} is not a number (expected X,Y,YAW)"))
        })
        .collect::<std::result::Result<_, _>>()?;
    match v.as_slice() {
        [x, y, yaw] if v.iter().all(|a| a.is_finite()) => Ok([*x, *y, *yaw]),
        _ => Err(format!("{s:?}: expected X,Y,YAW, three finite numbers")),
    }
}
