//! Hosts for end-to-end tests: Linux network namespaces joined to a hub
//! by veth pairs (`ip netns`, root):
//!
//! ```text
//!  host A 10.77.1.2 ──veth── 10.77.1.1 ┐
//!                                      host C (the hub)
//!  host B 10.77.2.2 ──veth── 10.77.2.1 ┘
//! ```

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn ip(args: &[&str]) -> bool {
    Command::new("ip")
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

fn ipx(args: &[&str]) {
    let out = Command::new("ip").args(args).output().expect("ip");
    assert!(
        out.status.success(),
        "ip {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Three namespaces; removed (with every process in them) on drop.
pub struct Hosts {
    pub names: [String; 3],
    pub children: Vec<Child>,
    tag: String,
}

impl Hosts {
    /// Three hosts named after `tag` (a letter or two, distinct for hosts
    /// that exist at once); None where `ip netns add` is not permitted.
    /// [`Hosts::new`], or the test's skip message (a failure under CI)
    /// where `ip netns add` is not permitted.
    pub fn or_skip(tag: &str) -> Option<Self> {
        Self::new(tag).or_else(|| {
            crate::missing("`ip netns add` is not permitted here (needs root and CAP_SYS_ADMIN)")
        })
    }

    pub fn new(tag: &str) -> Option<Self> {
        let id = std::process::id() % 100_000;
        let names = [
            format!("pdk{tag}A{id}"),
            format!("pdk{tag}B{id}"),
            format!("pdk{tag}C{id}"),
        ];
        if !ip(&["netns", "add", &names[0]]) {
            return None;
        }
        let h = Self {
            names,
            children: Vec::new(),
            tag: tag.to_string(),
        };
        let [a, b, c] = &h.names;
        ipx(&["netns", "add", b]);
        ipx(&["netns", "add", c]);
        for (host, i, peer) in [(a, 1, "a"), (b, 2, "b")] {
            let (vh, vc) = (format!("v{tag}{peer}{id}"), format!("v{tag}{peer}c{id}"));
            ipx(&["link", "add", &vh, "type", "veth", "peer", "name", &vc]);
            ipx(&["link", "set", &vh, "netns", host]);
            ipx(&["link", "set", &vc, "netns", c]);
            let addr_h = format!("10.77.{i}.2/24");
            let addr_c = format!("10.77.{i}.1/24");
            ipx(&["-n", host, "addr", "add", &addr_h, "dev", &vh]);
            ipx(&["-n", c, "addr", "add", &addr_c, "dev", &vc]);
            ipx(&["-n", host, "link", "set", &vh, "up"]);
            ipx(&["-n", c, "link", "set", &vc, "up"]);
        }
        for n in &h.names {
            ipx(&["-n", n, "link", "set", "lo", "up"]);
        }
        Some(h)
    }

    /// Starts `paddock ARGS` inside host `i` (0 A, 1 B, 2 C); its stdout and
    /// stderr go to `log` with extensions out and err. Returns its index.
    pub fn spawn(&mut self, i: usize, args: &[&str], log: &Path) -> usize {
        let paddock = crate::paddock();
        self.spawn_program(i, paddock.to_str().unwrap(), args, log)
    }

    /// Starts `program ARGS` inside host `i`.
    pub fn spawn_program(&mut self, i: usize, program: &str, args: &[&str], log: &Path) -> usize {
        let err = std::fs::File::create(log.with_extension("err")).unwrap();
        let out = std::fs::File::create(log.with_extension("out")).unwrap();
        let child = Command::new("ip")
            .args(["netns", "exec", &self.names[i]])
            .arg(program)
            .args(args)
            .stdout(out)
            .stderr(err)
            .spawn()
            .expect("spawn");
        self.children.push(child);
        self.children.len() - 1
    }

    /// Takes host `host`'s (0 A, 1 B) link down or up.
    pub fn link(&self, host: usize, up: bool) {
        let id = std::process::id() % 100_000;
        let dev = format!("v{}{}{id}", self.tag, ["a", "b"][host]);
        ipx(&[
            "-n",
            &self.names[host],
            "link",
            "set",
            &dev,
            if up { "up" } else { "down" },
        ]);
    }

    /// Waits for child `k` to end.
    pub fn wait(&mut self, k: usize, limit: Duration) -> bool {
        let start = Instant::now();
        while start.elapsed() < limit {
            if self.children[k].try_wait().unwrap().is_some() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        false
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for c in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
        for n in &self.names {
            // Processes still inside (the spawned paddock) die with `ip netns pids`.
            if let Ok(o) = Command::new("ip").args(["netns", "pids", n]).output() {
                for pid in String::from_utf8_lossy(&o.stdout).split_whitespace() {
                    let _ = Command::new("kill").args(["-9", pid]).status();
                }
            }
            ip(&["netns", "del", n]);
        }
    }
}

impl Hosts {
    /// A delaying TCP proxy inside host `i` (this kernel has no `netem`):
    /// listens on 127.0.0.1:`port` there and forwards each connection to
    /// `target`, every chunk held `delay` (± `jitter`, a fraction, uniform)
    /// in each direction, in order. Its threads live as long as the test.
    pub fn delay_proxy(&self, i: usize, port: u16, target: &str, delay: Duration, jitter: f64) {
        use std::os::fd::AsRawFd;
        let ns = format!("/var/run/netns/{}", self.names[i]);
        let target = target.to_string();
        let (ready, up) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            // A network namespace is a thread's: this thread (and the threads
            // it starts) make their sockets inside host i.
            let f = std::fs::File::open(&ns).expect("netns");
            // SAFETY: setns on this thread with a namespace file descriptor.
            let r = unsafe { libc::setns(f.as_raw_fd(), libc::CLONE_NEWNET) };
            assert_eq!(r, 0, "setns {ns}");
            let l = std::net::TcpListener::bind(("127.0.0.1", port)).expect("proxy bind");
            ready.send(()).unwrap();
            let mut seed = 0x9e37_79b9_7f4a_7c15u64 ^ u64::from(port);
            for c in l.incoming() {
                let Ok(down) = c else { continue };
                let Ok(upstream) = std::net::TcpStream::connect(&target) else {
                    continue;
                };
                let _ = (down.set_nodelay(true), upstream.set_nodelay(true));
                for (from, to) in [
                    (down.try_clone().unwrap(), upstream.try_clone().unwrap()),
                    (upstream, down),
                ] {
                    seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
                    pump(from, to, delay, jitter, seed);
                }
            }
        });
        up.recv().expect("the proxy did not start");
    }
}

/// When each chunk (or datagram) read now is due at the far end: `delay`
/// ± `jitter` (uniform), never before the one read before it.
struct Delay {
    delay: Duration,
    jitter: f64,
    seed: u64,
    last: Instant,
}

impl Delay {
    fn new(delay: Duration, jitter: f64, seed: u64) -> Self {
        Self {
            delay,
            jitter,
            seed: seed | 1,
            last: Instant::now(),
        }
    }
    fn due(&mut self) -> Instant {
        // xorshift64: a uniform factor in [1 - jitter, 1 + jitter].
        self.seed ^= self.seed << 13;
        self.seed ^= self.seed >> 7;
        self.seed ^= self.seed << 17;
        let u = (self.seed >> 11) as f64 / (1u64 << 53) as f64;
        let d = self.delay.mul_f64(1.0 + self.jitter * (2.0 * u - 1.0));
        self.last = (Instant::now() + d).max(self.last);
        self.last
    }
}

/// A thread that hands each `(due, bytes)` to `send` at its time, in order.
fn deliver(
    mut send: impl FnMut(&[u8]) -> bool + Send + 'static,
) -> std::sync::mpsc::Sender<(Instant, Vec<u8>)> {
    let (tx, rx) = std::sync::mpsc::channel::<(Instant, Vec<u8>)>();
    std::thread::spawn(move || {
        for (due, bytes) in rx {
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            if !send(&bytes) {
                break;
            }
        }
    });
    tx
}

/// Forwards `from` to `to`, each chunk `delay` (± `jitter`) after it was read.
fn pump(
    mut from: std::net::TcpStream,
    mut to: std::net::TcpStream,
    delay: Duration,
    jitter: f64,
    seed: u64,
) {
    use std::io::{Read, Write};
    let closer = to.try_clone().unwrap();
    let tx = deliver(move |b| to.write_all(b).is_ok());
    std::thread::spawn(move || {
        let mut d = Delay::new(delay, jitter, seed);
        let mut buf = vec![0u8; 1 << 16];
        while let Ok(n) = from.read(&mut buf) {
            if n == 0 || tx.send((d.due(), buf[..n].to_vec())).is_err() {
                break;
            }
        }
        drop(tx);
        // The far end sees the close once what was read has gone out.
        std::thread::sleep(delay.mul_f64(1.0 + jitter));
        let _ = closer.shutdown(std::net::Shutdown::Write);
    });
}

impl Hosts {
    /// The same as [`Hosts::delay_proxy`] for UDP (a QUIC link): datagrams
    /// to 127.0.0.1:`port` in host `i` go to `target` and the replies back,
    /// each `delay` (± `jitter`) late, in order, one upstream socket per
    /// client address.
    pub fn udp_delay_proxy(&self, i: usize, port: u16, target: &str, delay: Duration, jitter: f64) {
        use std::net::UdpSocket;
        use std::os::fd::AsRawFd;
        let ns = format!("/var/run/netns/{}", self.names[i]);
        let target = target.to_string();
        let (ready, up) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let f = std::fs::File::open(&ns).expect("netns");
            // SAFETY: setns on this thread with a namespace file descriptor.
            let r = unsafe { libc::setns(f.as_raw_fd(), libc::CLONE_NEWNET) };
            assert_eq!(r, 0, "setns {ns}");
            let down = std::sync::Arc::new(UdpSocket::bind(("127.0.0.1", port)).expect("udp bind"));
            ready.send(()).unwrap();
            let mut clients = std::collections::HashMap::new();
            let mut d = Delay::new(delay, jitter, u64::from(port));
            let mut buf = vec![0u8; 1 << 16];
            while let Ok((n, from)) = down.recv_from(&mut buf) {
                let tx = clients.entry(from).or_insert_with(|| {
                    let upstream = UdpSocket::bind("0.0.0.0:0").expect("udp");
                    upstream.connect(&target).expect("udp connect");
                    let (reader, writer) = (upstream.try_clone().unwrap(), upstream);
                    let back = down.clone();
                    let reply = deliver(move |b| back.send_to(b, from).is_ok());
                    std::thread::spawn(move || {
                        let mut d = Delay::new(delay, jitter, from.port().into());
                        let mut buf = vec![0u8; 1 << 16];
                        while let Ok(n) = reader.recv(&mut buf) {
                            if reply.send((d.due(), buf[..n].to_vec())).is_err() {
                                break;
                            }
                        }
                    });
                    deliver(move |b| writer.send(b).is_ok())
                });
                let _ = tx.send((d.due(), buf[..n].to_vec()));
            }
        });
        up.recv().expect("the proxy did not start");
    }
}
