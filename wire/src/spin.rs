//! How a process waiting for a lockstep message waits: whether it spins
//! (keeps its CPU awake) before it sleeps, chosen by the waits themselves;
//! the arena spins in its own wait for a drive ([`Spin`], used by the
//! race's inbox), an agent process in a thread of its own between its
//! drive and the next scan ([`KeepAwake`]).
//!
//! ```text
//! a wait: spin (yielding the CPU) for up to `budget`, then sleep; or sleep at once
//! waits go in blocks of BLOCK (64); every wait of a block takes the block's arm
//! at a block's end, m = the median of its waits:
//!     e[arm] = m                     the arm's first block
//!     e[arm] = (e[arm] + m) / 2      after
//! the next block's arm:
//!     sleep  while e[sleep] is unknown (the first block sleeps), or
//!            e[sleep] >= 2 budget (a spin cannot catch such waits:
//!            real time, a slow policy)
//!     spin   while e[spin] is unknown (its first try)
//!     else   every EXPLORE-th (8th) block the arm with the larger e,
//!            the others the arm with the smaller e (spin on a tie)
//! ```
//!
//! Why spin: a thread put to sleep and woken for each message is a wake-up
//! on every lockstep tick, and on a virtual machine waking a halted vCPU
//! costs tens of microseconds (docs/protocol.md: with the guest's
//! halt-polling on, the 1-agent round trip went 87-91 -> 47-57 us). The
//! arena spinning in its wait took `paddock bench loop`'s round trip p50
//! from 162-177 to 88-100 us; an agent keeping its CPU awake too (a first
//! build, always spinning) from 87-101 to 65-92 us, and 4 agent processes
//! on two cores from 1,933-2,098 to 2,126-2,671 ticks/s (2026-12-20,
//! alternated in pairs; in a later, busier window this build against the
//! one before: 91-100 against 97-104 us, 4 agents 2,013 against 1,837
//! ticks/s, medians of 4 rounds).
//!
//! Why choose, rather than always spin: while the host is oversubscribed
//! (steal time in `/proc/stat`) spinning is the other way round: a spinning
//! vCPU takes host time the other vCPU needs. Measured on this 2-core VM in
//! such a window (2026-12-20, the arena spinning and sleeping alternated,
//! 5 pairs): round trip p50 458 to 1,205 us spinning against 182 to 223
//! sleeping; spinning on `std::hint::spin_loop` instead of `yield_now`
//! (the hypervisor's pause-loop exits) did no better (582 and 667 us). In
//! another such window it was the other way (medians of 8 rounds: 111 to
//! 119 us spinning, 210 sleeping). Neither window can be told from inside the VM beforehand, so the waits
//! choose. A block is long enough (64 ticks, a few milliseconds to a few
//! tens) for an arm's effect on the host to show in it, and its median is
//! not moved by a stray long wait. One block in eight tries the other arm,
//! so a change of window is followed within a few of those; the cost is
//! the slower arm's wait in one block of eight. Sleeping first, and
//! spinning only where the waits are short, keeps a real-time race (waits
//! of a tick, 10 ms) from ever spinning.

use anyhow::Result;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How long a wait spins before it sleeps (on the spin arm), unless the
/// environment says otherwise.
pub const SPIN: Duration = Duration::from_micros(300);

/// The environment variable that fixes the arena's spin in every race
/// (microseconds, 0 to 10,000; 0: never spin): no choosing.
pub const ARENA_SPIN_ENV: &str = "PADDOCK_ARENA_SPIN_US";

/// The same for an agent process's [`KeepAwake`].
pub const AGENT_SPIN_ENV: &str = "PADDOCK_AGENT_SPIN_US";

/// Waits a block holds.
pub const BLOCK: usize = 64;

/// One block in this many tries the arm that is not taken.
pub const EXPLORE: u64 = 8;

/// How a lockstep arena waits for its cars' drives: what
/// `PADDOCK_ARENA_SPIN_US` says, if set (every wait, no choosing); else as
/// its waits choose ([`Spin::choosing`]), whatever its cars and the
/// machine's CPUs. (Before the choice, a rule spun only where the machine
/// had a CPU for the arena beside one per car: an arena always spinning
/// beside 4 agent processes on two cores ran 1,877 and 1,929 ticks/s
/// against 2,035 and 2,127. Choosing, with the agents keeping awake,
/// 4 agents ran 2,333 ticks/s, median of 4 rounds, against 2,013 with the
/// arena never spinning and 1,837 for the build before, alternated,
/// 2026-12-20.)
pub fn arena_spin() -> Result<Spin> {
    from_env(ARENA_SPIN_ENV, || Spin::choosing(SPIN))
}

/// How an agent process keeps its CPU awake between its drive and the next
/// scan ([`KeepAwake`]): what `PADDOCK_AGENT_SPIN_US` says, if set; else
/// chosen by its waits. Whatever the agents on the host: with 4 agent
/// processes on two cores, each keeping awake, the loop ran faster, not
/// slower (a first build, always spinning: 2,126 to 2,671 ticks/s against
/// 1,933 to 2,098), and an arm
/// that costs more than it gives loses the choice.
pub fn agent_spin() -> Result<Spin> {
    from_env(AGENT_SPIN_ENV, || Spin::choosing(SPIN))
}

/// Whether `PADDOCK_ARENA_SPIN_US` and `PADDOCK_AGENT_SPIN_US`, where set,
/// can be read: a bad one is refused before anything starts.
pub fn check_env() -> Result<()> {
    arena_spin()?;
    agent_spin()?;
    Ok(())
}

fn from_env(name: &str, otherwise: impl FnOnce() -> Spin) -> Result<Spin> {
    match std::env::var(name) {
        Ok(v) => Ok(Spin::fixed(parse_spin(name, &v)?)),
        Err(std::env::VarError::NotPresent) => Ok(otherwise()),
        Err(e) => anyhow::bail!("{name}: {e}"),
    }
}

/// A spin variable's value (`name`'s): whole microseconds, 0 to 10,000.
pub fn parse_spin(name: &str, v: &str) -> Result<Duration> {
    match v.trim().parse::<u64>() {
        Ok(us) if us <= 10_000 => Ok(Duration::from_micros(us)),
        _ => anyhow::bail!("{name}={v:?}: not a whole number of microseconds from 0 to 10000"),
    }
}

/// Spins (yielding the CPU each turn) while `waiting()` holds, for at most
/// `budget`; whether it stopped holding (rather than the budget running
/// out). Every spin of Paddock's lockstep waits is this one.
pub fn spin_while(budget: Duration, mut waiting: impl FnMut() -> bool) -> bool {
    let until = Instant::now() + budget;
    loop {
        if !waiting() {
            return true;
        }
        if Instant::now() >= until {
            return false;
        }
        std::thread::yield_now();
    }
}

/// One waiting thread's choice of spinning (the algorithm: this module's
/// top).
#[derive(Debug, Clone)]
pub struct Spin {
    budget: Duration,
    choose: bool,
    /// The arm of the block under way: true = spin.
    spinning: bool,
    /// The block's waits so far, microseconds.
    waits: Vec<f64>,
    /// Each arm's estimate of its median wait, microseconds: [sleep, spin].
    estimate: [Option<f64>; 2],
    /// Blocks ended, and of them how many spun.
    blocks: u64,
    spun: u64,
}

impl Spin {
    /// Every wait spins for `budget` (none: sleeps at once).
    pub fn fixed(budget: Duration) -> Self {
        Self::new(budget, false)
    }

    /// Waits spin for `budget` or sleep at once, as their waits choose.
    pub fn choosing(budget: Duration) -> Self {
        Self::new(budget, !budget.is_zero())
    }

    fn new(budget: Duration, choose: bool) -> Self {
        Self {
            budget,
            choose,
            // A choosing wait sleeps first.
            spinning: !choose && !budget.is_zero(),
            waits: Vec::with_capacity(BLOCK),
            estimate: [None; 2],
            blocks: 0,
            spun: 0,
        }
    }

    /// How long the next wait spins before it sleeps.
    pub fn budget(&self) -> Duration {
        if self.spinning {
            self.budget
        } else {
            Duration::ZERO
        }
    }

    /// A wait ended (it waited `wait`, spinning or sleeping as
    /// [`Spin::budget`] said); a block's last chooses the next one's arm.
    pub fn record(&mut self, wait: Duration) {
        if !self.choose {
            return;
        }
        self.waits.push(wait.as_secs_f64() * 1e6);
        if self.waits.len() < BLOCK {
            return;
        }
        let mid = self.waits.len() / 2;
        let (_, m, _) = self.waits.select_nth_unstable_by(mid, f64::total_cmp);
        let m = *m;
        self.waits.clear();
        let arm = usize::from(self.spinning);
        self.estimate[arm] = Some(self.estimate[arm].map_or(m, |e| (e + m) / 2.0));
        self.blocks += 1;
        self.spun += u64::from(self.spinning);
        let catchable = 2.0 * self.budget.as_secs_f64() * 1e6;
        self.spinning = match self.estimate {
            [None, _] => false,
            [Some(sleep), _] if sleep >= catchable => false,
            [_, None] => true,
            [Some(sleep), Some(spin)] => {
                let better_spin = spin <= sleep;
                if self.blocks % EXPLORE == EXPLORE - 1 {
                    !better_spin
                } else {
                    better_spin
                }
            }
        };
    }

    /// The blocks of waits ended so far, and how many of them spun.
    pub fn blocks(&self) -> (u64, u64) {
        (self.blocks, self.spun)
    }
}

/// An agent process's CPU kept awake between its answer and the next
/// input: after [`KeepAwake::answered`] a thread of its own spins
/// (yielding the CPU) until [`KeepAwake::input`] or the spin's budget, as
/// the waits choose ([`Spin`]; each wait: from an answer to the next
/// input). Zenoh delivers the input on its own thread, which cannot spin
/// (it is the one that reads the socket); this keeps a vCPU busy for it to
/// be woken onto. No thread for a fixed spin of zero.
pub struct KeepAwake {
    shared: Arc<Awake>,
    thread: Option<std::thread::JoinHandle<()>>,
}

struct Awake {
    /// Inputs so far; the spinner spins while it equals `spin_while`.
    inputs: AtomicU64,
    spin_while: AtomicU64,
    /// The spin's budget for the spin asked for, microseconds.
    budget_us: AtomicU64,
    done: AtomicBool,
    /// Spins begun, and of them those an input ended.
    begun: AtomicU64,
    caught: AtomicU64,
    /// The choice, and when the last answer went out (the caller's only).
    choice: Mutex<(Spin, Option<Instant>)>,
}

impl KeepAwake {
    pub fn start(spin: Spin) -> Result<Self> {
        let never = !spin.choose && spin.budget.is_zero();
        let shared = Arc::new(Awake {
            inputs: AtomicU64::new(0),
            spin_while: AtomicU64::new(0),
            budget_us: AtomicU64::new(0),
            done: AtomicBool::new(false),
            begun: AtomicU64::new(0),
            caught: AtomicU64::new(0),
            choice: Mutex::new((spin, None)),
        });
        let thread = if never {
            None
        } else {
            let s = shared.clone();
            Some(
                std::thread::Builder::new()
                    .name("paddock-awake".into())
                    .spawn(move || s.run())?,
            )
        };
        Ok(Self { shared, thread })
    }

    /// An input arrived (the next answer is due): ends a spin, and times
    /// the wait since the last answer.
    pub fn input(&self) {
        self.shared.inputs.fetch_add(1, Ordering::Release);
        let mut c = self.shared.choice.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(t) = c.1.take() {
            c.0.record(t.elapsed());
        }
    }

    /// The answer went out: keep the CPU awake until the next input, if
    /// the waits choose to.
    pub fn answered(&self) {
        let mut c = self.shared.choice.lock().unwrap_or_else(|e| e.into_inner());
        c.1 = Some(Instant::now());
        let budget = c.0.budget();
        drop(c);
        if budget.is_zero() {
            return;
        }
        let s = &self.shared;
        s.budget_us
            .store(budget.as_micros() as u64, Ordering::Relaxed);
        s.spin_while
            .store(s.inputs.load(Ordering::Acquire), Ordering::Release);
        if let Some(t) = &self.thread {
            t.thread().unpark();
        }
    }

    /// Spins begun, and of them those an input ended (rather than the
    /// budget).
    pub fn spins(&self) -> (u64, u64) {
        let s = &self.shared;
        (
            s.begun.load(Ordering::Relaxed),
            s.caught.load(Ordering::Relaxed),
        )
    }

    /// The blocks of waits chosen for, and how many of them spun.
    pub fn blocks(&self) -> (u64, u64) {
        let c = self.shared.choice.lock().unwrap_or_else(|e| e.into_inner());
        c.0.blocks()
    }
}

impl Awake {
    fn run(&self) {
        while !self.done.load(Ordering::Acquire) {
            std::thread::park();
            let from = self.spin_while.load(Ordering::Acquire);
            if self.inputs.load(Ordering::Acquire) != from || self.done.load(Ordering::Acquire) {
                continue;
            }
            self.begun.fetch_add(1, Ordering::Relaxed);
            let budget = Duration::from_micros(self.budget_us.load(Ordering::Relaxed));
            spin_while(budget, || {
                self.inputs.load(Ordering::Acquire) == from && !self.done.load(Ordering::Relaxed)
            });
            if self.inputs.load(Ordering::Acquire) != from {
                self.caught.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

impl Drop for KeepAwake {
    fn drop(&mut self) {
        self.shared.done.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn block(s: &mut Spin, us_if_spinning: u64, us_if_sleeping: u64) -> bool {
        let spun = !s.budget().is_zero();
        let us = if spun { us_if_spinning } else { us_if_sleeping };
        for _ in 0..BLOCK {
            s.record(Duration::from_micros(us));
        }
        spun
    }

    #[test]
    fn the_arm_whose_waits_are_shorter_is_taken_and_the_other_tried_one_block_in_eight() {
        // A quiet host: spinning answers in 90 us, sleeping in 160.
        let mut s = Spin::choosing(SPIN);
        let arms: Vec<bool> = (0..34).map(|_| block(&mut s, 90, 160)).collect();
        assert_eq!(&arms[..2], &[false, true], "sleep first, then try spinning");
        let slept: Vec<usize> = (2..34).filter(|&b| !arms[b]).collect();
        assert_eq!(slept, vec![7, 15, 23, 31], "{arms:?}");
        // The host turns busy: spinning now takes 600 us, sleeping 200.
        let arms: Vec<bool> = (0..40).map(|_| block(&mut s, 600, 200)).collect();
        let first_sleep = arms.iter().position(|a| !a).unwrap();
        assert!(first_sleep <= 1, "{arms:?}");
        let spun_after = arms[first_sleep..].iter().filter(|a| **a).count();
        assert!(spun_after <= 40 / EXPLORE as usize + 1, "{arms:?}");
        // And quiet again: spinning is taken back within a few tries.
        let arms: Vec<bool> = (0..64).map(|_| block(&mut s, 90, 160)).collect();
        assert!(arms[32..].iter().filter(|a| **a).count() >= 26, "{arms:?}");
        assert_eq!(s.blocks().0, 138);
    }

    #[test]
    fn waits_longer_than_a_spin_could_catch_never_spin() {
        // Real time: a tick's 10 ms between an answer and the next scan.
        let mut s = Spin::choosing(SPIN);
        let arms: Vec<bool> = (0..40).map(|_| block(&mut s, 10_000, 10_000)).collect();
        assert!(arms.iter().all(|a| !a), "{arms:?}");
        assert_eq!(s.blocks(), (40, 0));
    }

    #[test]
    fn a_stray_long_wait_does_not_move_a_block() {
        let mut s = Spin::choosing(SPIN);
        block(&mut s, 90, 160);
        block(&mut s, 90, 160);
        // A spinning block whose waits are short but for a few 5 ms ones.
        assert!(!s.budget().is_zero());
        for i in 0..BLOCK {
            s.record(Duration::from_micros(if i % 16 == 0 { 5_000 } else { 90 }));
        }
        assert!(!s.budget().is_zero(), "one slow wait in 16 made it sleep");
    }

    #[test]
    fn a_fixed_spin_never_changes() {
        for us in [0, 300] {
            let mut s = Spin::fixed(Duration::from_micros(us));
            for _ in 0..10 {
                block(&mut s, 10_000, 1);
            }
            assert_eq!(s.budget(), Duration::from_micros(us));
            assert_eq!(s.blocks(), (0, 0));
        }
        assert!(Spin::choosing(Duration::ZERO).budget().is_zero());
    }

    #[test]
    fn the_spin_is_whole_microseconds_up_to_ten_thousand() {
        let p = |v| parse_spin(ARENA_SPIN_ENV, v);
        assert_eq!(p("0").unwrap(), Duration::ZERO);
        assert_eq!(p(" 300 ").unwrap(), Duration::from_micros(300));
        assert_eq!(p("10000").unwrap(), Duration::from_millis(10));
        for bad in ["", "-1", "10001", "1.5", "abc"] {
            let e = p(bad).unwrap_err().to_string();
            assert!(
                e.starts_with("PADDOCK_ARENA_SPIN_US=") && e.contains("0 to 10000"),
                "{bad:?}: {e}"
            );
        }
    }

    #[test]
    fn keeping_awake_spins_from_an_answer_until_the_next_input_and_stops_when_dropped() {
        // A spin longer than the test: each spin ends at an input.
        let awake = KeepAwake::start(Spin::fixed(Duration::from_secs(10))).unwrap();
        for n in 1..=3 {
            awake.answered();
            std::thread::sleep(Duration::from_millis(30));
            awake.input();
            std::thread::sleep(Duration::from_millis(30));
            assert_eq!(awake.spins(), (n, n), "the input ended spin {n}");
        }
        // An input before the spinner looks: it does not spin for it.
        awake.answered();
        awake.input();
        std::thread::sleep(Duration::from_millis(30));
        assert!(awake.spins().0 <= 4);
        // Dropped mid-spin, its thread ends (the test would hang otherwise).
        awake.answered();
        std::thread::sleep(Duration::from_millis(30));
        let t = Instant::now();
        drop(awake);
        assert!(t.elapsed() < Duration::from_secs(5));
        // A short budget ends a spin with no input.
        let awake = KeepAwake::start(Spin::fixed(Duration::from_millis(1))).unwrap();
        awake.answered();
        std::thread::sleep(Duration::from_millis(50));
        assert_eq!(awake.spins(), (1, 0));
        // No spin: no thread, nothing spun.
        let awake = KeepAwake::start(Spin::fixed(Duration::ZERO)).unwrap();
        assert!(awake.thread.is_none());
        awake.answered();
        awake.input();
        assert_eq!(awake.spins(), (0, 0));
    }

    #[test]
    fn keeping_awake_chooses_from_the_waits_between_answer_and_input() {
        let awake = KeepAwake::start(Spin::choosing(SPIN)).unwrap();
        for _ in 0..2 * BLOCK {
            awake.answered();
            awake.input();
        }
        // The first block slept; its waits were short: the second spun.
        assert_eq!(awake.blocks(), (2, 1));
    }
}
