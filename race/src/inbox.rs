//! The arena's inbox of drive commands: one bounded queue per car, filled
//! by the drive subscriber's callback in the thread Zenoh delivers on, each
//! command timed as it arrives there.
//!
//! ```text
//! on a sample on paddock/<race>/<car>/drive (Zenoh's thread):
//!     i = the car's index, or ignore it
//!     lock; push (now, sample) on queue i
//!     if queue i holds more than CAPACITY: drop its oldest, dropped[i] += 1
//!     unlock; if the arena waits: wake it
//! the arena's loop:
//!     lockstep:  pop(deadline): the oldest command of the next non-empty
//!                queue in turn after the last one popped (so that a car
//!                flooding its queue cannot keep another's waiting);
//!                none yet: spin (yielding the CPU) until one is pushed,
//!                for at most SPIN (300 us), then sleep (woken by the
//!                callback) until the deadline; or sleep at once, as the
//!                waits choose ([`wire::spin`])
//!     real time: sleep until the tick is due, then drain(): every queue
//! ```
//!
//! Why spin: a thread put to sleep and woken for each command is a
//! wake-up on every lockstep tick, and on a virtual machine waking a
//! sleeping vCPU costs tens of microseconds. Spinning through the first
//! 300 us of the wait (a lockstep round trip on loopback is about 100 us)
//! keeps the arena's core awake, so the command is taken as the callback
//! pushes it: `paddock bench loop`'s round trip p50 162-177 -> 88-100 us on
//! this 2-core VM (docs/protocol.md), while the host gives the VM its
//! CPUs; while it is oversubscribed spinning can triple it, and beside
//! more agents than CPUs it can take theirs, so the waits themselves
//! choose whether to spin ([`wire::spin`], which says how;
//! [`wire::spin::arena_spin`]). `std::thread::yield_now` in the spin gives
//! the core to any other thread that can run on it (an agent's).
//! `PADDOCK_ARENA_SPIN_US` fixes the spin of every race (0 turns it off).
//!
//! Why not Zenoh's FIFO channel (what the arena had before): a full one
//! blocks the thread that delivers to it until there is room (Zenoh's own
//! documentation of `FifoChannel`). With the arena on the router's session
//! (`paddock serve`'s default) that thread is the router's: a team flooding
//! its own drive key at 20 kHz filled the arena's channel and stalled the
//! router's delivery to everyone, so the other team's answers arrived in
//! bunches (a third of the real-time ticks late in one league test). The
//! callback here never blocks: a car's queue that is full drops its own
//! oldest command (counted as rejected), so a flood displaces only the
//! flooding car's own commands. In real time the arena is no longer woken
//! for each command: it sleeps to the tick and takes what came, with the
//! times the callback gave them.

use anyhow::Result;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::Instant;
use wire::keys;
use wire::session::zerr;
use wire::spin::Spin;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::Wait;

/// Commands a car's queue holds; an older one is dropped (counted as
/// rejected). At 100 Hz a car's agent answers once a tick; a lockstep
/// arena takes one a tick.
pub const CAPACITY: usize = 64;

/// A command as it arrived: the car's index, when, and the sample.
pub type Arrival = (usize, Instant, Sample);

/// The drive commands of a race's cars, as they arrive.
pub struct Inbox {
    shared: Arc<Shared>,
    _subscriber: Subscriber<()>,
}

struct Shared {
    state: Mutex<State>,
    arrived: Condvar,
    /// Commands pushed so far: what a spinning [`Inbox::pop`] watches,
    /// without the lock.
    pushed: AtomicU64,
}

struct State {
    queues: Vec<VecDeque<(Instant, Sample)>>,
    /// Commands dropped from a full queue, per car, since last taken.
    dropped: Vec<u64>,
    /// The arena waits in [`Inbox::pop`]: the callback wakes it.
    waiting: bool,
    /// The queue [`Inbox::pop`] looks at first.
    next: usize,
    /// Whether [`Inbox::pop`] spins before it sleeps (its own: the
    /// callback never looks at it).
    spin: Spin,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl Inbox {
    /// Subscribes to the drive keys of race `race`'s cars `names`;
    /// [`Inbox::pop`] spins before it sleeps as `spin` says.
    pub fn declare(
        session: &zenoh::Session,
        race: &str,
        names: &[String],
        spin: Spin,
    ) -> Result<Self> {
        let shared = Arc::new(Shared {
            state: Mutex::new(State {
                queues: vec![VecDeque::new(); names.len()],
                dropped: vec![0; names.len()],
                waiting: false,
                next: 0,
                spin,
            }),
            arrived: Condvar::new(),
            pushed: AtomicU64::new(0),
        });
        let (s, names) = (shared.clone(), names.to_vec());
        let subscriber = session
            .declare_subscriber(keys::drives(race))
            .callback(move |sample: Sample| {
                let at = Instant::now();
                let Some(i) = keys::car_of(sample.key_expr().as_str())
                    .and_then(|c| names.iter().position(|n| n == c))
                else {
                    return;
                };
                let mut st = s.lock();
                let queue = &mut st.queues[i];
                queue.push_back((at, sample));
                if queue.len() > CAPACITY {
                    queue.pop_front();
                    st.dropped[i] += 1;
                }
                // Woken after the lock is let go, so that the arena does
                // not wake to wait for it.
                let wake = st.waiting;
                drop(st);
                s.pushed.fetch_add(1, Ordering::Release);
                if wake {
                    s.arrived.notify_one();
                }
            })
            .wait()
            .map_err(zerr)?;
        Ok(Self {
            shared,
            _subscriber: subscriber,
        })
    }

    /// The oldest command of the next car in turn that has one, waiting
    /// for one until `deadline`; None once it has passed.
    pub fn pop(&self, deadline: Instant) -> Option<Arrival> {
        let mut st = self.shared.lock();
        let n = st.queues.len();
        // When the queues were first found empty: the wait the spin's
        // choice is made from.
        let mut began: Option<Instant> = None;
        let mut spun = false;
        loop {
            let first = st.next;
            if let Some(i) = (0..n)
                .map(|k| (first + k) % n)
                .find(|&i| !st.queues[i].is_empty())
            {
                st.next = (i + 1) % n;
                let (at, sample) = st.queues[i].pop_front()?;
                if let Some(t) = began {
                    st.spin.record(t.elapsed());
                }
                return Some((i, at, sample));
            }
            let now = Instant::now();
            let since = *began.get_or_insert(now);
            let left = deadline.saturating_duration_since(now);
            if left.is_zero() {
                st.spin.record(now - since);
                return None;
            }
            let budget = st.spin.budget();
            if !spun && !budget.is_zero() {
                spun = true;
                let seen = self.shared.pushed.load(Ordering::Acquire);
                drop(st);
                wire::spin::spin_while(budget.min(left), || {
                    self.shared.pushed.load(Ordering::Acquire) == seen
                });
                st = self.shared.lock();
                continue;
            }
            st.waiting = true;
            st = self
                .shared
                .arrived
                .wait_timeout(st, left)
                .unwrap_or_else(|e| e.into_inner())
                .0;
            st.waiting = false;
        }
    }

    /// The blocks of waits [`Inbox::pop`] has chosen spinning or sleeping
    /// for, and how many of them spun ([`Spin::blocks`]).
    pub fn spin_blocks(&self) -> (u64, u64) {
        self.shared.lock().spin.blocks()
    }

    /// Every command that has arrived, each car's in order, into `out`.
    pub fn drain(&self, out: &mut Vec<Arrival>) {
        let mut st = self.shared.lock();
        for (i, q) in st.queues.iter_mut().enumerate() {
            out.extend(q.drain(..).map(|(at, s)| (i, at, s)));
        }
    }

    /// `f(car, n)` for each car whose full queue dropped `n` commands
    /// since the last call.
    pub fn take_dropped(&self, mut f: impl FnMut(usize, u64)) {
        let mut st = self.shared.lock();
        for (i, n) in st.dropped.iter_mut().enumerate() {
            if *n > 0 {
                f(i, std::mem::take(n));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;
    use wire::session::{open, Endpoints};

    /// A session listening on loopback, and the cars red and blue.
    fn session_and_cars() -> (zenoh::Session, [String; 2]) {
        let port = wire::session::free_port().unwrap();
        let session = open(&Endpoints::new(
            vec![format!("tcp/127.0.0.1:{port}")],
            vec![],
        ))
        .unwrap();
        (session, ["red".to_string(), "blue".to_string()])
    }

    #[test]
    fn a_flood_fills_only_its_own_cars_queue_and_never_blocks_the_sender() {
        let (session, names) = session_and_cars();
        let inbox =
            Inbox::declare(&session, "r1", &names, Spin::choosing(wire::spin::SPIN)).unwrap();
        let put = |session: &zenoh::Session, car: &str, n: u8| {
            session.put(keys::drive("r1", car), vec![n]).wait().unwrap()
        };
        // Nobody takes anything while blue floods: Zenoh's FIFO channel
        // (256) would block the putting thread for good at the 257th put.
        let flood = 10_000;
        let (done, finished) = std::sync::mpsc::channel();
        let s = session.clone();
        std::thread::spawn(move || {
            put(&s, "red", 1);
            for n in 0..flood {
                put(&s, "blue", (n % 251) as u8);
            }
            put(&s, "red", 2);
            put(&s, "green", 9); // not a car of the race: ignored
            done.send(()).unwrap();
        });
        assert!(
            finished.recv_timeout(Duration::from_secs(60)).is_ok(),
            "the puts blocked"
        );
        let put = |car: &str, n: u8| put(&session, car, n);
        let mut dropped = vec![0; 2];
        inbox.take_dropped(|i, n| dropped[i] += n);
        assert_eq!(dropped, vec![0, flood as u64 - CAPACITY as u64]);
        let mut came = Vec::new();
        inbox.drain(&mut came);
        let first = |i: usize| came.iter().filter(move |a| a.0 == i);
        let bytes = |a: &Arrival| a.2.payload().to_bytes()[0];
        // Red's two, in order; blue's newest CAPACITY, in order.
        assert_eq!(first(0).map(bytes).collect::<Vec<_>>(), vec![1, 2]);
        let blue: Vec<u8> = first(1).map(bytes).collect();
        let newest: Vec<u8> = (flood - CAPACITY..flood).map(|n| (n % 251) as u8).collect();
        assert_eq!(blue, newest);
        assert_eq!(came.len(), 2 + CAPACITY);
        assert!(came
            .windows(2)
            .all(|w| w[0].0 != w[1].0 || w[0].1 <= w[1].1));
        // Nothing left: the drops were counted once.
        inbox.take_dropped(|i, n| panic!("car {i}: {n} more"));
        // An empty inbox waits until the deadline, and a put wakes a wait.
        // Taken in turn: with red's queue (the first) full and one of
        // blue's, blue's comes first or second, not after red's 64.
        for n in 0..CAPACITY {
            put("red", n as u8);
        }
        put("blue", 3);
        let soon = || Instant::now() + Duration::from_secs(5);
        let turns: Vec<usize> = (0..3).map(|_| inbox.pop(soon()).unwrap().0).collect();
        assert!(turns[..2].contains(&1), "{turns:?}");
        came.clear();
        inbox.drain(&mut came);
        assert_eq!(came.len(), CAPACITY - 2);
        assert!(came.iter().all(|a| a.0 == 0), "blue's one was taken once");
        let t = Instant::now();
        assert!(inbox.pop(t + Duration::from_millis(50)).is_none());
        assert!(t.elapsed() >= Duration::from_millis(50));
        std::thread::scope(|s| {
            s.spawn(|| {
                std::thread::sleep(Duration::from_millis(100));
                put("blue", 7);
            });
            let a = inbox.pop(Instant::now() + Duration::from_secs(20)).unwrap();
            assert_eq!((a.0, bytes(&a)), (1, 7));
        });
    }

    #[test]
    fn a_spinning_pop_takes_a_command_that_comes_while_it_spins_and_keeps_its_deadline() {
        let (session, names) = session_and_cars();
        // A spin longer than any wait here: every pop below spins.
        let inbox =
            Inbox::declare(&session, "r2", &names, Spin::fixed(Duration::from_secs(5))).unwrap();
        let t = Instant::now();
        assert!(inbox.pop(t + Duration::from_millis(20)).is_none());
        assert!(t.elapsed() >= Duration::from_millis(20));
        std::thread::scope(|s| {
            s.spawn(|| {
                std::thread::sleep(Duration::from_millis(5));
                session
                    .put(keys::drive("r2", "blue"), vec![4])
                    .wait()
                    .unwrap();
            });
            let a = inbox.pop(Instant::now() + Duration::from_secs(20)).unwrap();
            assert_eq!((a.0, a.2.payload().to_bytes()[0]), (1, 4));
        });
        // A key of no car pushes nothing: the spin goes on to the deadline.
        session
            .put(keys::drive("r2", "green"), vec![1])
            .wait()
            .unwrap();
        assert!(inbox
            .pop(Instant::now() + Duration::from_millis(20))
            .is_none());
        assert_eq!(inbox.spin_blocks(), (0, 0), "a fixed spin does not choose");
    }

    #[test]
    fn a_choosing_pop_gives_each_arm_a_block_of_its_waits() {
        let (session, names) = session_and_cars();
        let inbox =
            Inbox::declare(&session, "r3", &names, Spin::choosing(wire::spin::SPIN)).unwrap();
        // Waits that end at their deadline count as waits too.
        for _ in 0..2 * wire::spin::BLOCK {
            assert!(inbox
                .pop(Instant::now() + Duration::from_micros(200))
                .is_none());
        }
        assert_eq!(
            inbox.spin_blocks(),
            (2, 1),
            "the first block slept, the next (its waits short) spun"
        );
        // A pop that finds a command waiting has not waited: no count.
        for n in 0..wire::spin::BLOCK {
            session
                .put(keys::drive("r3", "red"), vec![n as u8])
                .wait()
                .unwrap();
        }
        std::thread::sleep(Duration::from_millis(300));
        for _ in 0..wire::spin::BLOCK {
            assert!(inbox.pop(Instant::now() + Duration::from_secs(5)).is_some());
        }
        assert_eq!(inbox.spin_blocks(), (2, 1));
    }
}
