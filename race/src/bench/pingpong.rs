//! The floor under `paddock bench loop`: a bare Zenoh ping-pong between two
//! processes with the loop's own traffic and session settings, and nothing
//! else. Each round the ping side (this process, listening on loopback as
//! the arena does) puts a car's odometry and a 1080-beam LaserScan, encoded
//! as the arena encodes them, on the car's keys with the arena's publisher
//! settings (CDR, congestion control Drop, not express), the odometry also
//! on the scan as its attachment, and waits on a FIFO
//! subscriber for the answer, as the arena's loop does. The pong side
//! (`paddock bench pong`, its own process, connecting as an agent does)
//! subscribes the scan key alone, as the agent runtime does, and
//! answers each scan from its subscriber's callback with a pre-encoded
//! AckermannDriveStamped on the car's drive key (Block, express), as the
//! agent runtime does, without decoding or computing anything.
//!
//! `round_trip = t(drive arrives) - t(scan put)`, the loop's own definition,
//! so `loop / (ping-pong + policy)` is what the arena and the agent runtime
//! add over Zenoh.
//!
//! With a `spin` the ping side waits as the arena's inbox does
//! ([`crate::inbox`], [`wire::spin`]): it polls the subscriber, yielding
//! the CPU, for up to the spin's budget before it sleeps on it, as its
//! waits choose; with [`Spin::fixed`] of zero it sleeps at once (Zenoh's
//! own way to wait, the floor the issue names). With `keep_awake` the pong
//! side keeps its CPU awake between its answer and the next scan as an
//! agent process does ([`wire::spin::KeepAwake`]); without, it does not.

use anyhow::{Context, Result};
use serde::Serialize;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use wire::keys;
use wire::session::{loopback_endpoint, zerr, Endpoints};
use wire::spin::{KeepAwake, Spin};
use wire::{AckermannDriveStamped, Header, LaserScan, Odometry};
use zenoh::sample::{Locality, SampleKind};
use zenoh::Wait;

const RACE: &str = "benchpingpong";
const CAR: &str = "car1";

#[derive(Debug, Clone, Serialize)]
pub struct PingPong {
    pub rounds: usize,
    pub round_trip_us_p50: f64,
    pub round_trip_us_p99: f64,
    /// Bytes out (odometry + scan) and back (drive) a round.
    pub bytes_out: usize,
    pub bytes_back: usize,
    /// Rounds whose answer did not come within 1 s.
    pub lost: usize,
    /// Blocks of waits the ping side chose spinning or sleeping for
    /// ([`wire::spin`]), and how many of them spun; 0 for a fixed wait.
    pub wait_blocks: u64,
    pub wait_blocks_spun: u64,
}

fn scan_bytes(beams: usize) -> Vec<u8> {
    LaserScan {
        header: Header {
            frame_id: format!("{CAR}/laser"),
            ..Default::default()
        },
        angle_min: -2.35,
        angle_max: 2.35,
        angle_increment: 4.7 / (beams - 1) as f32,
        scan_time: 0.01,
        range_max: 30.0,
        ranges: (0..beams).map(|i| 1.0 + (i % 97) as f32 * 0.1).collect(),
        ..Default::default()
    }
    .encode()
}

fn odom_bytes() -> Vec<u8> {
    Odometry {
        header: Header {
            frame_id: "map".into(),
            ..Default::default()
        },
        child_frame_id: CAR.into(),
        position: [1.0, 2.0, 0.0],
        orientation: Odometry::quaternion_from_yaw(0.3),
        linear: [3.0, 0.1, 0.0],
        ..Default::default()
    }
    .encode()
}

fn drive_bytes() -> Vec<u8> {
    AckermannDriveStamped {
        header: Header {
            frame_id: CAR.into(),
            ..Default::default()
        },
        ..Default::default()
    }
    .encode()
}

/// `rounds` ping-pongs with a `paddock bench pong` child (`exe`), the
/// ping side spinning before it sleeps as `spin` says, the pong side
/// keeping awake as an agent does if `keep_awake`.
pub fn run(exe: &Path, rounds: usize, mut spin: Spin, keep_awake: bool) -> Result<PingPong> {
    bounds::Fields::new("").int("rounds", rounds, 1, 10_000_000)?;
    let endpoint = loopback_endpoint()?;
    let session = wire::session::open(&Endpoints::new(vec![endpoint.clone()], vec![]))?;
    let publisher = |key: String, ty: &str| crate::arena::observation_publisher(&session, key, ty);
    let scan_pub = publisher(keys::scan(RACE, CAR), wire::msgs::LASER_SCAN)?;
    let odom_pub = publisher(keys::odom(RACE, CAR), wire::msgs::ODOMETRY)?;
    let drives = session
        .declare_subscriber(keys::drives(RACE))
        .wait()
        .map_err(zerr)?;
    // As the arena and the agent do (the same session settings).
    let _keys = wire::session::declare_receiving_keys(&session, [keys::drive(RACE, CAR)])?;
    let mut pong = Command::new(exe);
    crate::local::die_with_parent(&mut pong);
    let mut children = crate::local::Children::new();
    children.push(
        "pong",
        pong.args(["bench", "pong", "--connect", &endpoint])
            .args(keep_awake.then_some("--keep-awake"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .context("starting paddock bench pong")?,
    );
    let (scan, odom) = (scan_bytes(1080), odom_bytes());
    // Until the pong side answers (its session connected, its subscriber
    // declared): the first rounds are not timed.
    let ready = Instant::now() + Duration::from_secs(20);
    loop {
        odom_pub.put(odom.clone()).wait().map_err(zerr)?;
        scan_pub
            .put(scan.clone())
            .attachment(odom.clone())
            .wait()
            .map_err(zerr)?;
        if drives
            .recv_timeout(Duration::from_millis(100))
            .map_err(zerr)?
            .is_some()
        {
            break;
        }
        anyhow::ensure!(Instant::now() < ready, "paddock bench pong never answered");
    }
    while drives.try_recv().map_err(zerr)?.is_some() {}
    let mut times = Vec::with_capacity(rounds);
    let mut lost = 0;
    for _ in 0..100 + rounds {
        odom_pub.put(odom.clone()).wait().map_err(zerr)?;
        let t0 = Instant::now();
        // The arena's messages: the odometry on its own key (no subscriber
        // here) and on the scan as its attachment.
        scan_pub
            .put(scan.clone())
            .attachment(odom.clone())
            .wait()
            .map_err(zerr)?;
        let mut answer = None;
        let budget = spin.budget();
        if !budget.is_zero() {
            // A channel that failed fails the recv below too, and says so.
            wire::spin::spin_while(budget, || {
                answer = drives.try_recv().ok().flatten();
                answer.is_none()
            });
        }
        if answer.is_none() {
            answer = drives.recv_timeout(Duration::from_secs(1)).map_err(zerr)?;
        }
        spin.record(t0.elapsed());
        match answer {
            Some(_) => times.push(t0.elapsed().as_secs_f64() * 1e6),
            None => lost += 1,
        }
    }
    drop(children);
    // The first 100 warm the links and caches.
    let mut timed = times.split_off(times.len().min(100));
    anyhow::ensure!(!timed.is_empty(), "no ping-pong round came back");
    Ok(PingPong {
        rounds: timed.len(),
        round_trip_us_p50: wire::stats::percentile(&mut timed, 0.5),
        round_trip_us_p99: wire::stats::percentile(&mut timed, 0.99),
        bytes_out: scan.len() + odom.len(),
        bytes_back: drive_bytes().len(),
        lost,
        wait_blocks: spin.blocks().0,
        wait_blocks_spun: spin.blocks().1,
    })
}

/// The pong side: answers every scan on the bench's car with a drive, from
/// the subscriber's callback, until `stop`; keeping its CPU awake between
/// an answer and the next scan as an agent does if `keep_awake`.
pub fn pong(
    connect: Vec<String>,
    keep_awake: bool,
    stop: &std::sync::atomic::AtomicBool,
) -> Result<()> {
    // Asked to stop while still connecting: `wire::session::Stopped`.
    let session = wire::session::open_unless(&Endpoints::connecting(connect), stop)?;
    let publisher = agents::runtime::drive_publisher(&session, RACE, CAR)?;
    let _keys = wire::session::declare_receiving_keys(&session, [keys::scan(RACE, CAR)])?;
    let drive = drive_bytes();
    let awake = KeepAwake::start(if keep_awake {
        wire::spin::agent_spin()?
    } else {
        Spin::fixed(Duration::ZERO)
    })?;
    let _sub = session
        .declare_subscriber(keys::scan(RACE, CAR))
        .allowed_origin(Locality::Remote)
        .callback(move |sample| {
            if sample.kind() == SampleKind::Put {
                awake.input();
                let _ = publisher.put(drive.clone()).wait();
                awake.answered();
            }
        })
        .wait()
        .map_err(zerr)?;
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(())
}
